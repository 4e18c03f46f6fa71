"""One run of a sweep (or a search) inside a Ray Tune trial.

A trial is the run's learner: a Tune function trainable on the driver's node (its placement
group's first bundle holds that node's resource and no CPU, so LOGDIR is written where the sweep
runs), whose rollout workers are Ray actors that land in the trial's other bundles, one CPU each
(Tune captures the actors a trial creates into its placement group). The run is trained exactly
as `meps-dist train` trains it (engine/run.py), so a seed gives the same numbers.

`train_run` is the trial's body as a plain function: it looks at the run directory again when the
trial starts (another process may hold it or have finished it since the sweep looked), trains or
resumes, logs to LOGDIR/train.log, and stops between iterations once the sweep's stop file exists.
"""

from __future__ import annotations

import os
import time
import traceback
from pathlib import Path
from typing import Any, Callable

from meps_dist_cli.sweep.spec import RunSpec
from meps_dist_cli.sweep.status import run_status, run_summary
from meps_dist.errors import LogdirError, MepsError

# The outcomes a trial reports (its last result's "outcome").
DONE, STOPPED, BUSY, FINISHED_ELSEWHERE, NOT_STARTED = "done", "stopped", "busy", "finished elsewhere", "not started"


def _log_to(path: Path) -> Callable[[str], None]:
    def say(message: str) -> None:
        with open(path, "a") as fh:
            fh.write(message.rstrip("\n") + "\n")

    return say


def train_run(
    run: RunSpec,
    workers: int,
    stop_file: str,
    on_row: Callable[[dict], None] | None = None,
    executor: str = "ray",
    command_note: str = "sweep",
) -> dict[str, Any]:
    """Train `run` (new, resumed or extended, as its directory says now) on `workers` Ray workers
    of the current cluster; returns {"outcome": ..., "status": ..., ...}."""
    from meps_dist.engine import run as engine
    from meps_dist.engine.run_dir import lock_holder

    if os.path.exists(stop_file):
        return {"outcome": NOT_STARTED}
    holder = lock_holder(run.logdir)
    if holder:  # another sweep or train has it (an included run, say): leave it be
        return {"outcome": BUSY, "holder": holder}
    status = run_status(run)
    if status == "finished":  # another process finished it since the sweep looked: keep it
        return {"outcome": FINISHED_ELSEWHERE}
    run.logdir.mkdir(parents=True, exist_ok=True)
    say = _log_to(run.logdir / "train.log")
    where = dict(executor=executor, workers=workers)
    start_steps = 0
    if status in ("resume", "extend"):
        args = ["train", "--resume", str(run.logdir), "--timesteps", str(run.timesteps)]
        start_steps = run_summary(run)["timesteps"]
    else:
        args = ["train", *run.train_args(), "--overwrite"]
    args += ["--executor", executor, "--workers", str(workers)]
    say(f"\n# {time.strftime('%Y-%m-%d %H:%M:%S')} {command_note}: meps-dist {' '.join(args)}")
    started = time.monotonic()
    try:
        if status in ("resume", "extend"):
            session = engine.resume(run.logdir, timesteps=run.timesteps, **where)
        else:
            session = engine.create(
                run.algo,
                run.env_id,
                run.preset,
                list(run.overrides),
                logdir=run.logdir,
                overwrite=True,
                command=["meps-dist", *args],
                seed=run.seed,
                timesteps=run.timesteps,
                **where,
            )
        for note in session.skipped:
            say(f"meps-dist: skipped a checkpoint that does not load: {note}")
        if session.resumed_from:
            say(session.resumed_from)
        result = engine.train(session, on_row=on_row, say=say, should_stop=lambda: os.path.exists(stop_file))
    except LogdirError as exc:
        holder = lock_holder(run.logdir)
        if holder:  # another process took the run directory between the look above and the lock
            return {"outcome": BUSY, "holder": holder}
        say(f"meps-dist: error: {exc}")
        raise
    except MepsError as exc:
        say(f"meps-dist: error: {exc}")
        raise
    except SystemExit:  # Tune ended the trial (a search's ASHA cut it); the run's stop checkpoint is written
        say("meps-dist: stopped by the search's scheduler (ASHA); the run's last whole iteration is checkpointed")
        raise
    except BaseException:
        say(traceback.format_exc().rstrip())
        raise
    if result.finished:
        say(result.summary())
    else:
        say(
            f"meps-dist: stopped by the sweep after iteration {result.iterations} ({result.timesteps:,} steps); "
            f"continue with: meps-dist train --resume {result.logdir}"
        )
    return {
        "outcome": DONE if result.finished else STOPPED,
        "status": status,
        "start_steps": start_steps,
        "timesteps": result.timesteps,
        "wall_s": time.monotonic() - started,
    }


def sweep_trial(config: dict, runs: list[RunSpec], workers: int, stop_file: str) -> dict[str, Any]:
    """The sweep's Tune trainable (`tune.with_parameters` passes the runs): run number config["run"]."""
    return train_run(runs[config["run"]], workers, stop_file)
