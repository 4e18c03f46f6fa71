"""A run's state on disk, as the sweep and its tables read it, and the text that reports it.

Resumable: a finished run with at least the spec's budget is skipped, a run with a checkpoint
resumes from it (and a finished one with a smaller budget is extended), anything else starts
afresh. Whether a run finished, has a checkpoint or a readable config.json is RunDir's to say.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Sequence

from meps_dist_cli.sweep.spec import RunSpec, Spec
from meps_dist.errors import LogdirError, MepsError


def run_status(run: RunSpec) -> str:
    """'finished', 'extend' (finished with a smaller budget), 'resume' (has a checkpoint) or 'new'."""
    from meps_dist.engine.run_dir import RunDir

    rundir = RunDir(run.logdir)
    try:
        saved = rundir.read_config()["run"]
    except LogdirError:  # none, or corrupt
        return "new"
    if not isinstance(saved, dict):
        return "new"
    budget = saved.get("timesteps")
    if rundir.finished():
        if budget is not None and budget >= run.timesteps:
            return "finished"
        return "extend" if rundir.has_checkpoint() else "new"
    return "resume" if rundir.has_checkpoint() else "new"


def config_drift(run: RunSpec) -> list[str]:
    """'key=saved (spec: planned)' for each algorithm setting in which the run's config.json
    differs from what its spec entry resolves to today (a preset whose values changed since the
    run started, say); [] where they agree or config.json cannot be read."""
    from meps_dist.algorithms import ALGORITHMS
    from meps_dist.config import saved_config
    from meps_dist.config.resolve import resolve
    from meps_dist.engine.run_dir import RunDir

    try:
        config = RunDir(run.logdir).read_config()
        saved = dataclasses.asdict(saved_config(ALGORITHMS[run.algo][0], config["algo"]))
    except (KeyError, TypeError, MepsError):  # (LogdirError is a MepsError)
        return []
    _, planned = resolve(run.algo, run.env_id, run.preset, run.overrides, timesteps=run.timesteps)
    planned = dataclasses.asdict(planned)
    return [f"{k}={saved[k]!r} (spec: {planned[k]!r})" for k in planned if saved.get(k) != planned[k]]


def run_summary(run: RunSpec) -> dict[str, Any]:
    """What the run's files say: iterations, steps, the last evaluation and the final one."""
    from meps_dist.engine.run_dir import RunDir

    rundir = RunDir(run.logdir)
    out: dict[str, Any] = {
        "iterations": 0,
        "timesteps": 0,
        "eval_return": None,
        "final_eval": None,
        "wall_time_s": None,
    }
    try:
        rows = rundir.metrics()
    except (OSError, ValueError):
        rows = []
    if rows:
        evals = [r["eval_return"] for r in rows if r.get("eval_return") is not None]
        out.update(
            iterations=rows[-1]["iteration"],
            timesteps=rows[-1]["timesteps"],
            wall_time_s=rows[-1].get("wall_time_s"),
            eval_return=evals[-1] if evals else None,
        )
    final = rundir.final_eval()
    if isinstance(final, dict):
        out["final_eval"] = final.get("eval_return")
    return out


def _duration(seconds: float) -> str:
    if seconds < 60:
        return "under a minute"
    if seconds < 5400:
        return f"about {seconds / 60:.0f} min"
    return f"about {seconds / 3600:.1f} h"


def time_left(
    left: Sequence[tuple[str, str, int]], timed: dict[tuple[str, str], Sequence[float]], concurrent: int
) -> str:
    """How long the runs in `left` (task, algorithm, steps still to run) take at the pace of the
    runs this sweep finished, `timed` ((task, algorithm) -> their total wall seconds and steps, with
    `concurrent` runs sharing the CPUs as they will): the total over `concurrent` slots, and at
    least the longest run, which no slot shares. A run's pace is its algorithm's on its task (CMA-ES
    steps Ant-v5 a third slower than ARS), else its task's over the algorithms timed. Tasks with no
    finished run yet are named, not guessed: a task's steps can cost several times another's
    (Ant-v5 about 6 times HalfCheetah-v5's)."""
    per_task: dict[str, list[float]] = {}
    for (task, _), (seconds, steps) in timed.items():
        total = per_task.setdefault(task, [0.0, 0.0])
        total[0] += seconds
        total[1] += steps
    pace = {key: seconds / steps for key, (seconds, steps) in [*timed.items(), *per_task.items()]}
    untimed = list(dict.fromkeys(task for task, _, steps in left if steps > 0 and task not in pace))
    each = [max(0, steps) * pace.get((task, algo), pace[task]) for task, algo, steps in left if task in pace]
    seconds = max(sum(each) / max(1, concurrent), max(each, default=0.0))
    if not untimed:
        return f"{_duration(seconds)} left at this sweep's pace"
    known = f"{_duration(seconds)} for the timed tasks, plus " if seconds > 0 else ""
    them = "it" if len(untimed) == 1 else "them"
    return f"{known}{', '.join(untimed)}, not timed yet (no run of {them} finished in this sweep)"


def format_row(run: RunSpec, status: str, info: dict[str, Any], seconds: float | None) -> str:
    """One run's line: its status, name, iterations, steps, evaluation and (when timed) wall seconds."""
    final = info["final_eval"] if info["final_eval"] is not None else info["eval_return"]
    final_text = f"{final:10.1f}" if final is not None else f"{'-':>10s}"
    took = f"{seconds:7.0f} s" if seconds is not None else f"{'':9s}"
    steps = f"{info['iterations']:6d} it. {info['timesteps']:11,d} steps"
    return f"{status:9s} {run.display:52s} {steps}  eval {final_text}  {took}"


def summary_table(spec: Spec, runs: Sequence[RunSpec]) -> str:
    lines = [
        f"sweep {spec.name}: {len(runs)} runs (eval: the final mean's evaluation, final_eval_episodes episodes, "
        "else the last iteration's, eval_episodes)"
    ]
    for run in runs:
        info = run_summary(run)
        status = run_status(run)
        status = {"new": "not run", "resume": "partial", "extend": "partial"}.get(status, status)
        lines.append(format_row(run, status, info, None))
    return "\n".join(lines)
