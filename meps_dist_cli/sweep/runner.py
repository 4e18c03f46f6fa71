"""The sweep runner: every selected run of a spec as a `meps-dist train` child process on one Ray
cluster, as many at once as its CPUs allow.

Each run is a child process `meps-dist train --executor ray --workers W --ray-address ADDR`,
logging to LOGDIR/train.log. A run whose logdir another process holds (its lock) is left alone; a
signal stops the running runs (they checkpoint) and starts no more; a rerun resumes.
"""

from __future__ import annotations

import fnmatch
import os
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Sequence

from meps_dist_cli.sweep.spec import RunSpec, Spec
from meps_dist_cli.sweep.status import config_drift, format_row, run_status, run_summary, summary_table, time_left
from meps_dist.errors import ConfigError, MepsError

CLI = [sys.executable, "-m", "meps_dist_cli.cli"]


def _cluster(address: str | None, say: Callable[[str], None]) -> tuple[str, int, bool]:
    """(address, CPUs, started here): join `address`/RAY_ADDRESS, else start a local cluster."""
    from workers.cluster import connect

    started = connect(address, os.cpu_count() or 1)
    import ray

    cpus = int(ray.cluster_resources().get("CPU", 0))
    gcs = ray.get_runtime_context().gcs_address
    say(f"sweep: Ray cluster at {gcs} with {cpus} CPUs ({'started here' if started else 'joined'})")
    return gcs, cpus, started


@dataclass
class _Running:
    run: RunSpec
    process: subprocess.Popen
    log: Any
    started: float
    status: str
    start_steps: int = 0
    signalled: bool = False


@dataclass
class _Sweep:
    """The runs still to do, the child processes training them and what became of the others."""

    spec: Spec
    todo: list[RunSpec]
    statuses: dict[Path, str]  # each run's state when the sweep started
    gcs: str
    workers_per_run: int
    concurrent: int
    say: Callable[[str], None]
    pending: list[RunSpec] = field(default_factory=list)
    running: dict[int, _Running] = field(default_factory=dict)
    done: list[str] = field(default_factory=list)
    failed: list[str] = field(default_factory=list)
    busy: list[str] = field(default_factory=list)
    stop: list[int] = field(default_factory=list)  # the signals received
    timed: dict[tuple[str, str], list[float]] = field(default_factory=dict)  # (task, algo) -> [wall s, steps] here
    env: dict[str, str] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.pending = list(self.todo)
        self.env = dict(os.environ)
        self.env.pop("RAY_ADDRESS", None)  # the children join through --ray-address

    def run(self) -> None:
        """Start runs as slots free up until none is left, or after a signal until the running ones end."""
        previous = {sig: signal.signal(sig, self.on_signal) for sig in (signal.SIGINT, signal.SIGTERM)}
        try:
            while (self.pending and not self.stop) or self.running:  # after a signal: wait for the running runs
                while self.pending and len(self.running) < self.concurrent and not self.stop:
                    self.start(self.pending.pop(0))
                time.sleep(0.5)
                self.reap()
        finally:
            for sig, handler in previous.items():
                signal.signal(sig, handler)
            for job in self.running.values():  # only on an exception here: end the children we started
                if job.process.poll() is None:
                    job.process.terminate()
                    job.process.wait(timeout=60)

    def start(self, run: RunSpec) -> None:
        """Start `run`'s training, unless another process trains it or finished it meanwhile."""
        from meps_dist.engine.run_dir import lock_holder

        holder = lock_holder(run.logdir)
        if holder:  # another sweep or train has it (an included run, say): leave it be
            self.busy.append(run.display)
            self.say(f"busy      {run.display} ({holder} is training it; left alone)")
            return
        status = run_status(run)
        if status == "finished":  # another process finished it since the sweep looked: keep it
            self.done.append(run.display)
            self.say(f"finished  {run.display} (by another process since this sweep started; left alone)")
            return
        run.logdir.mkdir(parents=True, exist_ok=True)
        start_steps = 0
        if status in ("resume", "extend"):
            args = ["train", "--resume", str(run.logdir), "--timesteps", str(run.timesteps)]
            start_steps = run_summary(run)["timesteps"]
        else:
            args = ["train", *run.train_args(), "--overwrite"]
        args += ["--executor", "ray", "--workers", str(self.workers_per_run), "--ray-address", self.gcs, "--quiet"]
        log = open(run.logdir / "train.log", "a")
        log.write(f"\n# {time.strftime('%Y-%m-%d %H:%M:%S')} sweep {self.spec.name}: meps-dist {' '.join(args)}\n")
        log.flush()
        process = subprocess.Popen(CLI + args, stdout=log, stderr=subprocess.STDOUT, env=self.env, start_new_session=True)
        self.running[process.pid] = _Running(run, process, log, time.monotonic(), status, start_steps)
        self.say(f"start     {run.display} ({status})")

    def reap(self) -> None:
        """Report the children that ended (and what is left after each); signal any started as a signal came."""
        for pid, job in list(self.running.items()):
            rc = job.process.poll()
            if rc is None:
                if self.stop and not job.signalled:  # started as the signal came
                    job.process.send_signal(signal.SIGTERM)
                    job.signalled = True
                continue
            job.log.close()
            del self.running[pid]
            self.ended(job, rc)
            if not self.stop and (self.pending or self.running):
                self.say(self.progress())

    def ended(self, job: _Running, rc: int) -> None:
        info = run_summary(job.run)
        seconds = time.monotonic() - job.started
        if rc == 0:
            self.done.append(job.run.display)
            self.say(format_row(job.run, "done", info, seconds))
            if info["timesteps"] > job.start_steps:  # the pace: total seconds over total steps
                total = self.timed.setdefault((job.run.env_id, job.run.algo), [0.0, 0])
                total[0] += seconds
                total[1] += info["timesteps"] - job.start_steps
        elif self.stop:
            self.say(format_row(job.run, "stopped", info, seconds))
        else:
            self.failed.append(job.run.display)
            log = job.run.logdir / "train.log"
            tail = log.read_text().strip().splitlines()[-3:]
            self.say(format_row(job.run, "failed", info, seconds) + f"  (exit {rc}; {log}: " + " / ".join(tail) + ")")

    def on_signal(self, signum, _frame) -> None:
        if not self.stop:
            self.say(f"sweep: {signal.Signals(signum).name}: stopping the running runs (they checkpoint); rerun the same "
                     f"command to resume")
        self.stop.append(signum)
        for job in self.running.values():
            if job.process.poll() is None and not job.signalled:
                job.process.send_signal(signal.SIGTERM)
                job.signalled = True

    def progress(self) -> str:
        left = [(j.run.env_id, j.run.algo, j.run.timesteps - run_summary(j.run)["timesteps"]) for j in self.running.values()]
        left += [(r.env_id, r.algo, r.timesteps - (run_summary(r)["timesteps"] if self.statuses[r.logdir] in ("resume", "extend")
                                                   else 0)) for r in self.pending]
        return (f"sweep: {len(self.done)} of {len(self.todo)} done{f', {len(self.failed)} failed' if self.failed else ''}"
                f"{f', {len(self.busy)} busy' if self.busy else ''}, {len(self.running)} running, {len(self.pending)} waiting; "
                f"{time_left(left, self.timed, self.concurrent)}")

    def result(self) -> int:
        if self.stop:
            return 128 + self.stop[0]
        if self.failed:
            self.say(f"sweep: {len(self.failed)} run(s) failed: {', '.join(self.failed)}; their train.log says why; "
                     f"rerun to retry them")
        if self.busy:
            self.say(f"sweep: {len(self.busy)} run(s) were being trained by another process: {', '.join(self.busy)}; "
                     f"rerun once it ends")
        return 1 if self.failed or self.busy else 0


def _announce(spec: Spec, root: Path, runs: list[RunSpec], statuses: dict[Path, str], say: Callable[[str], None]) -> None:
    """What the sweep found: runs selected, finished and to run; runs configured otherwise than the spec says."""
    todo = [r for r in runs if statuses[r.logdir] != "finished"]
    included = sum(r.included for r in runs)
    say(f"sweep {spec.name}: {len(runs)} runs selected{f' ({included} included from other specs)' if included else ''}, "
        f"{len(runs) - len(todo)} finished, {len(todo)} to run "
        f"({sum(statuses[r.logdir] in ('resume', 'extend') for r in todo)} resume from a checkpoint); logdirs under {root / spec.name}"
        + (f" (included runs: under {root}/<their spec>)" if included else ""))
    for r in runs:
        if statuses[r.logdir] != "new":
            drift = config_drift(r)
            if drift:
                say(f"sweep: note: {r.display} was configured with {', '.join(drift)}, not as the spec resolves it today; "
                    f"it {'stays' if statuses[r.logdir] == 'finished' else 'continues'} as configured (remove its logdir to run it anew)")


def _concurrency(cpus: int, workers_per_run: int, max_concurrent: int | None, say: Callable[[str], None]) -> int:
    if cpus < workers_per_run:
        raise MepsError(f"the cluster has {cpus} CPUs, fewer than --workers-per-run {workers_per_run}")
    limit = max(1, cpus // workers_per_run)
    concurrent = min(max_concurrent or limit, limit)
    if max_concurrent and max_concurrent > limit:
        say(f"sweep: --max-concurrent {max_concurrent} would oversubscribe {cpus} CPUs at {workers_per_run} worker(s) a run; using {limit}")
    say(f"sweep: {concurrent} run(s) at a time, {workers_per_run} Ray worker(s) each")
    return concurrent


def sweep(spec: Spec, root: Path, only: Sequence[str] = (), max_concurrent: int | None = None, workers_per_run: int = 1,
          address: str | None = None, dry_run: bool = False, say: Callable[[str], None] = print) -> int:
    """Run the spec's runs; returns 0 when every selected run finished, 1 if some failed or were
    being trained by another process (their logdir's lock), 128+n on a signal."""
    runs = [r for r in spec.runs(root) if not only or any(fnmatch.fnmatch(r.name, p) or fnmatch.fnmatch(r.display, p) for p in only)]
    if not runs:
        raise ConfigError(f"no run of {spec.name} matches --only {' '.join(only)}; names look like {spec.runs(root)[0].name}")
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
    gcs, cpus, started = _cluster(address, say)
    try:  # a cluster started here is shut down however the sweep ends
        concurrent = _concurrency(cpus, workers_per_run, max_concurrent, say)
        runner = _Sweep(spec, todo, statuses, gcs, workers_per_run, concurrent, say)
        runner.run()
    finally:
        if started:
            from workers.cluster import shutdown

            shutdown()
    say(summary_table(spec, runs))
    return runner.result()
