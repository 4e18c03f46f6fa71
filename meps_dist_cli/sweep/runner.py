"""The sweep runner: every selected run of a spec as a Ray Tune trial on one Ray cluster.

Tune schedules the trials: each asks for a placement group of the run's rollout workers (one CPU
each) and a CPU-less bundle on the driver's node for its learner (trials.py), so a cluster of any
size is packed with as many runs as fit, and at most --max-concurrent run at once. What to run is
still decided from the run directories (status.py): finished runs are skipped, interrupted ones
resume from their checkpoint, so a rerun continues a sweep and Tune keeps no state of its own.

A signal (Ctrl-C, SIGTERM) creates the sweep's stop file: each running trial stops after its
current iteration and checkpoints, and no other starts; a second signal stops at once (the last
checkpoint of each run stands).
"""

from __future__ import annotations

import dataclasses
import fnmatch
import os
import shutil
import signal
import tempfile
import time
from pathlib import Path
from typing import Any, Callable, Sequence

from meps_dist_cli.sweep import trials
from meps_dist_cli.sweep.spec import RunSpec, Spec
from meps_dist_cli.sweep.status import config_drift, format_row, run_status, run_summary, summary_table, time_left
from meps_dist.errors import ConfigError, MepsError

# Tune's own console output and result files are not the sweep's: the run directories are.
TUNE_ENV = {
    "TUNE_DISABLE_AUTO_CALLBACK_LOGGERS": "1",
    "TUNE_DISABLE_SIGINT_HANDLER": "1",
    "RAY_AIR_NEW_OUTPUT": "0",
    "TUNE_DISABLE_STRICT_METRIC_CHECKING": "1",
    "TUNE_WARN_EXCESSIVE_EXPERIMENT_CHECKPOINT_SYNC_THRESHOLD_S": "100000",
}


def _cluster(address: str | None, say: Callable[[str], None], what: str = "sweep") -> tuple[str, int, bool]:
    """(address, CPUs, started here): join `address`/RAY_ADDRESS, else start a local cluster."""
    from workers.cluster import connect

    os.environ.update(TUNE_ENV)  # before a local cluster starts, so that its processes inherit them
    started = connect(address, os.cpu_count() or 1)
    import ray

    cpus = int(ray.cluster_resources().get("CPU", 0))
    gcs = ray.get_runtime_context().gcs_address
    say(f"{what}: Ray cluster at {gcs} with {cpus} CPUs ({'started here' if started else 'joined'})")
    return gcs, cpus, started


def tune_error(trial) -> str:
    """The end of the error Tune recorded for a trial, or a placeholder."""
    try:
        return str(trial.get_pickled_error() or trial.get_error() or "none recorded").strip()[-300:]
    except Exception as exc:  # noqa: BLE001 - a message, not a reason to stop the sweep
        return f"unreadable ({type(exc).__name__})"


def trial_resources(workers: int):
    """A trial's placement group: its learner on this (the driver's) node without a CPU of its own,
    as `meps-dist train`'s learner takes none, and one CPU per rollout worker, anywhere."""
    import ray
    from ray import tune

    node = f"node:{ray.util.get_node_ip_address()}"
    return tune.PlacementGroupFactory([{node: 0.001}] + [{"CPU": 1}] * workers, strategy="PACK")


class StopFile:
    """The file whose existence tells a sweep's trials to stop between iterations (they may run
    in other processes; all on this node), and the signal handlers that create it."""

    def __init__(self, say: Callable[[str], None], what: str = "sweep"):
        self.dir = tempfile.mkdtemp(prefix="meps-dist-sweep-")
        self.path = os.path.join(self.dir, "stop")
        self.signals: list[int] = []
        self.say, self.what = say, what
        self._previous: dict = {}

    def __enter__(self) -> "StopFile":
        self._previous = {sig: signal.signal(sig, self.on_signal) for sig in (signal.SIGINT, signal.SIGTERM)}
        return self

    def __exit__(self, *exc) -> None:
        for sig, handler in self._previous.items():
            signal.signal(sig, handler)
        shutil.rmtree(self.dir, ignore_errors=True)

    def on_signal(self, signum, _frame) -> None:
        if self.signals:  # a second signal: stop now; each run's last checkpoint stands
            self.signals.append(signum)
            raise KeyboardInterrupt
        self.signals.append(signum)
        self.say(
            f"{self.what}: {signal.Signals(signum).name}: stopping the running runs (they checkpoint); rerun the "
            f"same command to resume"
        )
        open(self.path, "w").close()

    @property
    def set(self) -> bool:
        return bool(self.signals)


def tune_storage() -> str:
    """Where Tune keeps its experiment state: a scratch directory (the run directories are the record)."""
    return tempfile.mkdtemp(prefix="meps-dist-tune-")


class _Reporter:
    """The sweep's lines as trials start and end, its pace, and its stop rule: once a signal came
    and no trial trains any more, the pending trials are dropped, not started."""

    def __init__(
        self,
        todo: list[RunSpec],
        statuses: dict[Path, str],
        concurrent: int,
        stop: StopFile,
        say: Callable[[str], None],
    ):
        self.todo, self.statuses, self.concurrent, self.stop, self.say = todo, statuses, concurrent, stop, say
        self.started: dict[str, float] = {}
        self.ended: set[int] = set()
        self.done: list[str] = []
        self.failed: list[str] = []
        self.busy: list[str] = []
        self.timed: dict[tuple[str, str], list[float]] = {}  # (task, algo) -> [wall s, steps] here

    def run_of(self, trial) -> RunSpec:
        return self.todo[trial.config["run"]]

    def on_trial_start(self, trial) -> None:
        self.started[trial.trial_id] = time.monotonic()
        if not self.stop.set:
            run = self.run_of(trial)
            self.say(f"start     {run.display} ({run_status(run)})")

    def on_trial_complete(self, trial) -> None:
        run, result = self.run_of(trial), trial.last_result or {}
        self.ended.add(trial.config["run"])
        outcome = result.get("outcome")
        seconds = time.monotonic() - self.started.pop(trial.trial_id, time.monotonic())
        info = run_summary(run)
        if outcome == trials.BUSY:
            self.busy.append(run.display)
            self.say(f"busy      {run.display} ({result.get('holder')} is training it; left alone)")
        elif outcome == trials.FINISHED_ELSEWHERE:
            self.done.append(run.display)
            self.say(f"finished  {run.display} (by another process since this sweep started; left alone)")
        elif outcome == trials.DONE:
            self.done.append(run.display)
            self.say(format_row(run, "done", info, seconds))
            if result["timesteps"] > result["start_steps"]:  # the pace: total seconds over total steps
                total = self.timed.setdefault((run.env_id, run.algo), [0.0, 0])
                total[0] += result["wall_s"]
                total[1] += result["timesteps"] - result["start_steps"]
        elif outcome == trials.STOPPED:
            self.say(format_row(run, "stopped", info, seconds))
        if outcome in (trials.DONE, trials.BUSY, trials.FINISHED_ELSEWHERE) and not self.stop.set:
            if self.left():
                self.say(self.progress())

    def on_trial_error(self, trial) -> None:
        run = self.run_of(trial)
        self.ended.add(trial.config["run"])
        seconds = time.monotonic() - self.started.pop(trial.trial_id, time.monotonic())
        if self.stop.set and len(self.stop.signals) > 1:
            self.say(format_row(run, "stopped", run_summary(run), seconds))
            return
        self.failed.append(run.display)
        log = run.logdir / "train.log"
        try:
            tail = " / ".join(log.read_text().strip().splitlines()[-3:])
        except OSError:
            tail = f"no train.log; Tune's error: {tune_error(trial)}"
        self.say(format_row(run, "failed", run_summary(run), seconds) + f"  ({log}: {tail})")
        if self.left() and not self.stop.set:
            self.say(self.progress())

    def left(self) -> list[RunSpec]:
        return [r for i, r in enumerate(self.todo) if i not in self.ended]

    def progress(self) -> str:
        left = self.left()
        running = len(self.started)
        steps = [
            (
                r.env_id,
                r.algo,
                r.timesteps - (run_summary(r)["timesteps"] if run_status(r) in ("resume", "extend") else 0),
            )
            for r in left
        ]
        waiting = len(left) - running
        return (
            f"sweep: {len(self.done)} of {len(self.todo)} done{f', {len(self.failed)} failed' if self.failed else ''}"
            f"{f', {len(self.busy)} busy' if self.busy else ''}, {running} running, {waiting} waiting; "
            f"{time_left(steps, self.timed, self.concurrent)}"
        )

    def result(self) -> int:
        if self.stop.set:
            return 128 + self.stop.signals[0]
        if self.failed:
            self.say(
                f"sweep: {len(self.failed)} run(s) failed: {', '.join(self.failed)}; their train.log says why; "
                f"rerun to retry them"
            )
        if self.busy:
            self.say(
                f"sweep: {len(self.busy)} run(s) were being trained by another process: {', '.join(self.busy)}; "
                f"rerun once it ends"
            )
        return 1 if self.failed or self.busy else 0


def tune_callback(reporter):
    """A Tune callback that hands the trials' starts and ends to `reporter` (Ray Tune is imported
    only here: Ray reads its loopback setting when first imported, workers/cluster.py)."""
    from ray.tune import Callback

    class Hand(Callback):
        def on_trial_start(self, iteration, trials, trial, **info):
            reporter.on_trial_start(trial)

        def on_trial_complete(self, iteration, trials, trial, **info):
            reporter.on_trial_complete(trial)

        def on_trial_error(self, iteration, trials, trial, **info):
            reporter.on_trial_error(trial)

    return Hand()


def _stopper(reporter: _Reporter):
    from ray.tune import Stopper

    class AfterSignal(Stopper):
        """After a signal, once no trial trains: end the experiment, so no pending trial starts
        (Tune's own stop ends running trials at once, without their checkpoint)."""

        def __call__(self, trial_id, result) -> bool:
            return False

        def stop_all(self) -> bool:
            return reporter.stop.set and not reporter.started

    return AfterSignal()


def run_trials(
    trainable,
    resources,
    param_space: dict,
    concurrent: int,
    callbacks: list,
    stopper,
    name: str,
    reuse_actors: bool = True,
    **tune_config: Any,
):
    """Tune's fit of `trainable` over `param_space` with these resources per trial; Tune's state
    in a scratch directory, removed after."""
    from ray import tune

    from ray.tune.logger import JsonLoggerCallback

    storage = tune_storage()
    callbacks = [*callbacks, JsonLoggerCallback()]  # (Tune reads its results back from its result.json)
    try:
        tuner = tune.Tuner(
            tune.with_resources(trainable, resources),
            param_space=param_space,
            # (a search algorithm limits its own concurrency: Tune ignores max_concurrent_trials then)
            tune_config=tune.TuneConfig(
                max_concurrent_trials=None if "search_alg" in tune_config else concurrent,
                reuse_actors=reuse_actors,
                **tune_config,
            ),
            run_config=tune.RunConfig(
                name=name,
                storage_path=storage,
                verbose=0,
                callbacks=callbacks,
                stop=stopper,
                failure_config=tune.FailureConfig(max_failures=0),
                checkpoint_config=tune.CheckpointConfig(checkpoint_at_end=False),
            ),
        )
        return tuner.fit()
    finally:
        shutil.rmtree(storage, ignore_errors=True)


def _announce(
    spec: Spec, root: Path, runs: list[RunSpec], statuses: dict[Path, str], say: Callable[[str], None]
) -> None:
    """What the sweep found: runs selected, finished and to run; runs configured otherwise than the spec says."""
    todo = [r for r in runs if statuses[r.logdir] != "finished"]
    included = sum(r.included for r in runs)
    say(
        f"sweep {spec.name}: {len(runs)} runs "
        f"selected{f' ({included} included from other specs)' if included else ''}, "
        f"{len(runs) - len(todo)} finished, {len(todo)} to run "
        f"({sum(statuses[r.logdir] in ('resume', 'extend') for r in todo)} resume from a checkpoint); logdirs under "
        f"{root / spec.name}" + (f" (included runs: under {root}/<their spec>)" if included else "")
    )
    for r in runs:
        if statuses[r.logdir] != "new":
            drift = config_drift(r)
            if drift:
                say(
                    f"sweep: note: {r.display} was configured with {', '.join(drift)}, not as the spec resolves it "
                    "today; "
                    f"it {'stays' if statuses[r.logdir] == 'finished' else 'continues'} as configured (remove its "
                    "logdir to run it anew)"
                )


def _concurrency(
    cpus: int,
    workers_per_run: int,
    max_concurrent: int | None,
    say: Callable[[str], None],
    what: str = "sweep",
    unit: str = "run(s)",
) -> int:
    if cpus < workers_per_run:
        raise MepsError(f"the cluster has {cpus} CPUs, fewer than --workers-per-run {workers_per_run}")
    limit = max(1, cpus // workers_per_run)
    concurrent = min(max_concurrent or limit, limit)
    if max_concurrent and max_concurrent > limit:
        say(
            f"{what}: --max-concurrent {max_concurrent} would oversubscribe {cpus} CPUs at {workers_per_run} worker(s) "
            f"a run; using {limit}"
        )
    say(f"{what}: {concurrent} {unit} at a time, {workers_per_run} Ray worker(s) each")
    return concurrent


def sweep(
    spec: Spec,
    root: Path,
    only: Sequence[str] = (),
    max_concurrent: int | None = None,
    workers_per_run: int = 1,
    address: str | None = None,
    dry_run: bool = False,
    say: Callable[[str], None] = print,
) -> int:
    """Run the spec's runs; returns 0 when every selected run finished, 1 if some failed or were
    being trained by another process (their logdir's lock), 128+n on a signal."""
    runs = [
        r
        for r in spec.runs(root)
        if not only or any(fnmatch.fnmatch(r.name, p) or fnmatch.fnmatch(r.display, p) for p in only)
    ]
    if not runs:
        raise ConfigError(
            f"no run of {spec.name} matches --only {' '.join(only)}; names look like {spec.runs(root)[0].name}"
        )
    statuses = {r.logdir: run_status(r) for r in runs}
    todo = [r for r in runs if statuses[r.logdir] != "finished"]
    _announce(spec, root, runs, statuses, say)
    if dry_run:
        for r in runs:
            say(f"  {statuses[r.logdir]:9s} {r.display}   meps-dist train {' '.join(r.train_args())}")
        return 0
    if not todo:
        return 0
    if workers_per_run < 1:
        raise ConfigError(f"--workers-per-run must be >= 1, got {workers_per_run}")
    _, cpus, started = _cluster(address, say)
    try:  # a cluster started here is shut down however the sweep ends
        from ray import tune

        concurrent = _concurrency(cpus, workers_per_run, max_concurrent, say)
        with StopFile(say) as stop:
            reporter = _Reporter(todo, statuses, concurrent, stop, say)
            absolute = [dataclasses.replace(r, logdir=r.logdir.resolve()) for r in todo]  # a trial's cwd is Tune's
            trainable = tune.with_parameters(
                trials.sweep_trial, runs=absolute, workers=workers_per_run, stop_file=stop.path
            )
            try:
                run_trials(
                    trainable,
                    trial_resources(workers_per_run),
                    {"run": tune.grid_search(list(range(len(todo))))},
                    concurrent,
                    [tune_callback(reporter)],
                    _stopper(reporter),
                    f"sweep-{spec.name}",
                )
            except KeyboardInterrupt:  # a second signal
                say("sweep: stopped at once; each run's last checkpoint stands; rerun the same command to resume")
    finally:
        if started:
            from workers.cluster import shutdown

            shutdown()
    say(summary_table(spec, runs))
    return reporter.result()
