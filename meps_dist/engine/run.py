"""The composition root: create or resume a run, then train it.

Everything a run is made of is wired here and only here: the resolved config, the run
directory, the noise table, the executor (serial, or Ray's through its entry point), the
learner, checkpoints, the TensorBoard sink, policy files and the final evaluation. The command
line (`meps-dist train`), `meps_dist.train()`, bench, sweep and the tests all come through it.

    session = create("meps", "Hopper-v5", preset="paper", timesteps=300_000, logdir="runs/h")
    result = train(session, on_row=print)
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Sequence

from meps_dist.config import RunConfig
from meps_dist.core.envs import TaskInfo, task_info
from meps_dist.core.machine import cpu_info, mixed_cpus
from meps_dist.core.noise import NoiseTable
from meps_dist.engine.checkpoint import checkpoint_files, load_latest_checkpoint, restore, save_checkpoint
from meps_dist.config.resolve import resolve, resolved_config, run_json
from meps_dist.engine.executor import WorkerSpec, make_executor
from meps_dist.engine.learner import Learner
from meps_dist.engine.run_dir import METRICS, POLICY_FINAL, POLICY_LAST, RunDir, default_logdir, writing
from meps_dist.errors import LogdirError, MepsError
from meps_dist.observe.tensorboard import TensorBoardWriter

Say = Callable[[str], None]


def silent(_message: str) -> None:
    pass


@dataclass
class Session:
    """A run about to start (`create`) or continue (`resume`); nothing is written until `train`."""

    run: RunConfig
    algo_config: Any
    task: TaskInfo
    run_dir: RunDir
    config: dict
    state: dict | None = None  # the checkpoint a resumed run continues from
    skipped: list[str] = field(default_factory=list)  # checkpoints a resume could not load, and why
    resumed_from: str | None = None  # "resuming LOGDIR from ckpt_... (iteration, steps)"

    @property
    def start(self) -> dict[str, int]:
        """Iteration and timesteps the run starts from (0 for a new run)."""
        return self.state["counters"] if self.state else {"iteration": 0, "timesteps": 0}


@dataclass
class TrainResult:
    """What `train` leaves behind: the run directory and how the run ended."""

    logdir: Path
    finished: bool  # the budget is spent; policy_final.npz and final_eval.json are written
    iterations: int
    timesteps: int
    episodes: int
    wall_s: float
    final_eval: dict | None  # final_eval.json (None if unfinished or if the final evaluation failed)
    rows: list[dict] = field(default_factory=list)  # this call's metrics rows

    def summary(self) -> str:
        """The line `train` and a sweep trial end with: counters, wall time and the final mean's score."""
        scored = (
            f"; final mean: eval return {self.final_eval['eval_return']:.1f} over "
            f"{len(self.final_eval['eval_returns'])} episodes"
            if self.final_eval
            else ""
        )
        return (
            f"done: {self.iterations} iterations, {self.timesteps:,} steps, {self.episodes:,} episodes in "
            f"{self.wall_s:.0f} s{scored}"
        )


def create(
    algo: str,
    env_id: str,
    preset: str | None = None,
    overrides: Sequence[str] = (),
    logdir: str | Path | None = None,
    overwrite: bool = False,
    command: Sequence[str] | None = None,
    **run_fields: Any,
) -> Session:
    """A new run, every input checked before any work starts (ConfigError, TaskError, LogdirError)."""
    run, algo_config = resolve(algo, env_id, preset, overrides, **run_fields)
    task = task_info(run.env_id, run.max_episode_steps, run.env_kwargs)
    run_dir = RunDir.prepare(Path(logdir) if logdir else default_logdir(run.env_id, run.algo, run.seed), overwrite)
    config = resolved_config(run, algo_config, task)
    if command is not None:
        config["command"] = list(command)
    return Session(run, algo_config, task, run_dir, config)


def resume(
    logdir: str | Path,
    algo: str | None = None,
    env_id: str | None = None,
    overrides: Sequence[str] = (),
    **run_fields: Any,
) -> Session:
    """The run in `logdir`, to continue from its latest checkpoint with a budget and an executor
    given anew (see configure.resolve for what else may change)."""
    run_dir = RunDir.open_existing(logdir)
    config = run_dir.read_config()
    try:
        run, algo_config = resolve(algo, env_id, overrides=overrides, saved=config, **run_fields)
    except MepsError as exc:
        raise type(exc)(f"{str(run_dir.path)!r}: {exc}") from None
    state, path, skipped = load_latest_checkpoint(run_dir.path)
    if (state["algo"], state["env_id"]) != (run.algo, run.env_id):
        raise LogdirError(
            f"checkpoint {path.name} is of a {state['algo']} run on {state['env_id']}, but config.json is "
            f"{run.algo} on {run.env_id}; the run directory is inconsistent"
        )
    counters = state["counters"]
    if run.budget_spent(counters):
        what = "finished" if run_dir.finished() else "at its budget"
        raise MepsError(
            f"the run in {str(run_dir.path)!r} is {what} (iteration {counters['iteration']}, {counters['timesteps']:,} "
            "steps); "
            f"pass a larger --iterations or --timesteps to continue it"
        )
    task = task_info(run.env_id, run.max_episode_steps, run.env_kwargs)
    config["run"] = run_json(run)
    resumed_from = (
        f"meps-dist: resuming {run_dir.path} from {path.name} (iteration {counters['iteration']}, "
        f"{counters['timesteps']:,} steps)"
    )
    return Session(run, algo_config, task, run_dir, config, state, skipped, resumed_from)


def build_learner(run: RunConfig, algo_config: Any, task: TaskInfo, say: Say = silent) -> Learner:
    """The learner of a run on its executor (a cluster that cannot be reached fails here)."""
    table = NoiseTable(run.noise_seed, run.noise_table_size)
    spec = WorkerSpec(
        run.env_id, run.noise_seed, run.noise_table_size, run.max_episode_steps, run.rollout_backend, run.env_kwargs
    )
    say(
        spec.backend_note()
        if run.rollout_backend == "auto"
        else "meps-dist: rollouts step through gymnasium (rollout_backend=gymnasium)"
    )
    return Learner(run, algo_config, task, make_executor(run, spec, table, say), table)


def train(
    session: Session,
    on_row: Callable[[dict], None] | None = None,
    say: Say = silent,
    should_stop: Callable[[], bool] | None = None,
    on_ready: Callable[[], None] | None = None,
) -> TrainResult:
    """Train the session's run until its budget is spent or `should_stop()` says so (checked
    between iterations). Metrics rows go to metrics.jsonl, TensorBoard and `on_row`; a checkpoint
    every run.checkpoint_every iterations and at the end. If anything raises, the last whole
    iteration is checkpointed and saved as policy_last.npz before the error goes on.

    `on_ready()` is called once the executor is up and the run directory prepared, just before
    the first iteration: where the command line installs its signal handlers (ray.init installs
    its own, which would replace them if they came first)."""
    run_dir = session.run_dir
    run_dir.lock()  # one writer at a time, taken before anything is cleared or written
    try:
        learner = build_learner(session.run, session.algo_config, session.task, say)
        return _Training(session, learner, on_row, say).train(should_stop, on_ready)
    finally:
        run_dir.unlock()


class _Training:
    """One call of `train`: the learner, its run directory and its sinks."""

    def __init__(self, session: Session, learner: Learner, on_row, say: Say):
        self.session, self.learner, self.on_row, self.say = session, learner, on_row, say
        self.run, self.run_dir = session.run, session.run_dir
        self.rows: list[dict] = []
        if session.state:
            restore(learner, session.state)
            kept = self.run_dir.truncate_metrics(learner.counters.iteration)
            if kept < learner.counters.iteration:  # rows are fsynced before each checkpoint: edited, or another disk
                say(
                    f"meps-dist: warning: {METRICS} in {self.run_dir.path} has {kept} rows for the checkpoint's "
                    f"{learner.counters.iteration} iterations; the run goes on from the checkpoint, the missing rows "
                    "stay missing"
                )
            self.run_dir.unfinish()  # an extended run is not finished until it ends again
        else:
            self.run_dir.clear()  # --overwrite: the old run goes only now that the new one can start
        workers = learner.executor.worker_info()
        session.config["machine"] = {
            "learner": cpu_info(),
            "workers": [{k: w.get(k) for k in ("name", "cpu")} for w in workers],
        }
        warning = mixed_cpus([w.get("cpu") for w in workers])
        if warning:
            say(warning)
        self.run_dir.write_config(session.config)
        self.tensorboard = TensorBoardWriter(
            self.run_dir.path, purge_step=session.start["timesteps"] + 1 if session.state else None
        )
        if not session.state:
            self.tensorboard.config(session.config)
        run = self.run
        policy = self.learner.policy
        say(
            f"meps-dist: {run.algo} on {run.env_id}, seed {run.seed}, preset {run.preset or 'none'}"
            f"{'' if policy.linear else ', policy ' + policy.describe()}; "
            f"logdir {self.run_dir.path} (tensorboard --logdir {self.run_dir.path})"
        )

    def checkpoint(self) -> None:
        self.run_dir.sync_metrics()
        save_checkpoint(self.run_dir.path, self.learner, self.session.config, self.run.keep_checkpoints)

    def save_policy(self, name: str) -> None:
        obs_mean, obs_std = self.learner.normaliser()
        learner = self.learner
        self.run_dir.save_policy(
            name,
            learner.strategy.mean,
            obs_mean,
            obs_std,
            self.run.env_id,
            self.run.algo,
            policy=learner.policy.to_json(),
            act_bounds=(learner.task.act_low, learner.task.act_high),
        )

    def on_metrics(self, row: dict) -> None:
        self.run_dir.append_metrics(row)
        with writing(self.run_dir.path, "the TensorBoard events"):  # its writer thread's error comes back here
            self.tensorboard.scalars(row, row["timesteps"])
        self.rows.append(row)
        if self.on_row is not None:
            self.on_row(row)
        if row["iteration"] % self.run.checkpoint_every == 0:
            self.checkpoint()

    def train(self, should_stop, on_ready) -> TrainResult:
        learner, t0, final = self.learner, time.perf_counter(), None
        if on_ready is not None:
            on_ready()
        try:
            with learner.executor:
                try:
                    learner.train(self.on_metrics, should_stop=should_stop)
                    if learner.done():
                        final = self.final_evaluation()
                except BaseException:
                    # Learner.step undoes an iteration that raised: the learner holds the last whole one
                    self.save_stop_state()
                    raise
        finally:
            try:
                self.tensorboard.close()
            except OSError as exc:  # its writer thread's error (a full disk): the metrics and checkpoints matter
                self.say(f"meps-dist: warning: the TensorBoard events in {self.run_dir.path} are incomplete ({exc})")
            self.run_dir.close()
        self.checkpoint()
        finished = learner.done()
        if finished:
            self.save_policy(POLICY_FINAL)
            self.run_dir.write_final_eval(final)
            (self.run_dir.path / POLICY_LAST).unlink(missing_ok=True)
        else:  # stopped between iterations: policy_last.npz, and `--resume` continues it
            self.save_policy(POLICY_LAST)
        c = learner.counters
        return TrainResult(
            self.run_dir.path,
            finished,
            c.iteration,
            c.timesteps,
            c.episodes,
            time.perf_counter() - t0,
            final,
            self.rows,
        )

    def save_stop_state(self) -> None:
        """A checkpoint and policy_last.npz of the last whole iteration, when a run stops on an
        error or a signal; where they cannot be written (a full disk), the run's newest earlier
        checkpoint is named instead, and the stop's own error is the one raised."""
        iteration = self.learner.counters.iteration
        try:
            self.checkpoint()
            self.save_policy(POLICY_LAST)
        except LogdirError as exc:
            newest = checkpoint_files(self.run_dir.path)
            fallback = (
                f"the newest checkpoint is {newest[0].name}" if newest else "there is no checkpoint to resume from"
            )
            self.say(
                f"meps-dist: the run stopped after iteration {iteration}, and its stop checkpoint or {POLICY_LAST} "
                f"could not be written ({exc.__cause__ or exc}); {fallback}"
            )
            return
        self.say(
            f"meps-dist: the run stopped after iteration {iteration}; metrics, checkpoint and {POLICY_LAST} "
            f"are in {self.run_dir.path}"
        )

    def final_evaluation(self) -> dict | None:
        """The final mean's evaluation; a failure of it is reported, and the run still ends finished."""
        try:
            return self.learner.final_evaluation()
        except MepsError as exc:
            self.say(
                f"meps-dist: the final evaluation failed ({exc}); the run is finished and saved: "
                f"score its policy with `meps-dist eval {self.run_dir.path}`"
            )
            return None
