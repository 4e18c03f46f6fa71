"""Checkpoints: everything a run needs to continue, written atomically, the last few kept.

A checkpoint holds the strategy's state (mu; pycma's whole object for CMA-ES), the normaliser's
statistics, the counters and the resolved config. No random-generator state: every seed is
derived from (run seed, iteration, job), so the iteration is enough. Each file is written to a
temporary name, fsynced and renamed, so a kill mid-write leaves the previous checkpoint intact;
a file that does not load is skipped in favour of the one before.
"""

from __future__ import annotations

import os
import pickle
import re
from dataclasses import asdict
from pathlib import Path
from typing import Any

from meps_dist.engine.learner import Counters, Learner
from meps_dist.engine.run_dir import CHECKPOINT_DIR, writing
from meps_dist.errors import LogdirError

FORMAT = 1
_NAME = re.compile(r"^ckpt_(\d{8})\.pkl$")


def checkpoint_files(run_path: Path) -> list[Path]:
    """Checkpoint files of a run, newest first."""
    folder = Path(run_path) / CHECKPOINT_DIR
    if not folder.is_dir():
        return []
    found = [(int(m.group(1)), p) for p in folder.iterdir() if (m := _NAME.match(p.name))]
    return [p for _, p in sorted(found, reverse=True)]


def _fsync_dir(folder: Path) -> None:
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def save_checkpoint(run_path: Path, learner: Learner, config: dict[str, Any], keep: int) -> Path:
    folder = Path(run_path) / CHECKPOINT_DIR
    folder.mkdir(parents=True, exist_ok=True)
    state = {
        "format": FORMAT,
        "env_id": learner.run.env_id,
        "algo": learner.run.algo,
        "config": config,
        "counters": asdict(learner.counters),
        "obs_stats": learner.obs_stats,
        "strategy": learner.strategy.state_dict(),
        # what `meps-dist eval` needs, so that a run in progress can be looked at
        "policy": dict(
            zip(("obs_mean", "obs_std"), learner.normaliser()),
            mu=learner.strategy.mean.copy(),
            shape=learner.policy.to_json(),
            act_bounds=(learner.task.act_low, learner.task.act_high),
        ),
    }
    path = folder / f"ckpt_{learner.counters.iteration:08d}.pkl"
    tmp = path.with_name(path.name + ".tmp")
    with writing(run_path, f"{CHECKPOINT_DIR}/{path.name}", tmp):  # the previous checkpoints are untouched
        with open(tmp, "wb") as fh:
            pickle.dump(state, fh, protocol=pickle.HIGHEST_PROTOCOL)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
        _fsync_dir(folder)
        for old in checkpoint_files(run_path)[keep:]:
            old.unlink(missing_ok=True)
    return path


def read_checkpoint(path: Path) -> dict[str, Any]:
    """One checkpoint file's state; ValueError (or pickle's own error) if it is not one."""
    with open(path, "rb") as fh:
        state = pickle.load(fh)
    if not isinstance(state, dict) or state.get("format") != FORMAT:
        raise ValueError(f"not a meps-dist checkpoint of format {FORMAT}")
    return state


def load_latest_checkpoint(run_path: Path) -> tuple[dict[str, Any], Path, list[str]]:
    """(state, its path, what was skipped and why); LogdirError when no checkpoint loads."""
    skipped = []
    for path in checkpoint_files(run_path):
        try:
            return read_checkpoint(path), path, skipped
        except Exception as exc:  # noqa: BLE001 - a truncated or foreign file: try the previous one
            # NOTE: renamed aside, so that pruning never keeps it in place of a good checkpoint
            aside = path.with_name(path.name + ".corrupt")
            os.replace(path, aside)
            skipped.append(f"{path.name}: {type(exc).__name__}: {exc} (kept as {aside.name})")
    detail = f" ({'; '.join(skipped)})" if skipped else ""
    raise LogdirError(
        f"no usable checkpoint in {str(Path(run_path) / CHECKPOINT_DIR)!r}{detail}; the run cannot be resumed"
    )


def restore(learner: Learner, state: dict[str, Any]) -> None:
    """Put a checkpoint's state into a freshly built learner of the same run."""
    learner.strategy.load_state_dict(state["strategy"])
    learner.obs_stats = state["obs_stats"]
    learner.counters = Counters(**state["counters"])
