"""A run's directory: config.json, metrics.jsonl, policy_final.npz and final_eval.json (and
policy_last.npz when a run stops early). A directory holding a run is never overwritten unless
asked, and one process at a time writes to it (LOCK, an advisory lock held while a run trains)."""

from __future__ import annotations

import contextlib
import errno
import json
import math
import os
import shutil
import socket
import time
from pathlib import Path
from typing import Any

import numpy as np

from meps_dist.errors import LogdirError

CONFIG = "config.json"
METRICS = "metrics.jsonl"
POLICY_FINAL = "policy_final.npz"
POLICY_LAST = "policy_last.npz"
FINAL_EVAL = "final_eval.json"
CHECKPOINT_DIR = "checkpoints"
RUN_FILES = (CONFIG, METRICS, POLICY_FINAL, POLICY_LAST, FINAL_EVAL, CHECKPOINT_DIR)
LOCK = ".lock"  # flock()ed by the process training into the directory; says who holds it


def _take_lock(path: Path):
    """(the open lock file, now flock()ed, None), or (None, who holds it); (None, None) on a
    platform without flock."""
    try:
        import fcntl
    except ImportError:
        return None, None
    for _ in range(10):
        fh = open(path / LOCK, "a+")
        try:
            fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            fh.seek(0)
            holder = fh.read().strip() or "another process"
            fh.close()
            return None, holder
        try:
            if os.fstat(fh.fileno()).st_ino == os.stat(path / LOCK).st_ino:
                return fh, None
        except FileNotFoundError:
            pass
        fh.close()  # the file was removed by the run that held it, after we opened it: take the new one
    return None, "another process (the lock file keeps changing)"


def lock_holder(path: str | Path) -> str | None:
    """Who trains into run directory `path` now ("pid P on HOST since TIME"), or None."""
    if not (Path(path) / LOCK).is_file():
        return None
    fh, holder = _take_lock(Path(path))
    if fh is not None:
        fh.close()
    return holder


def default_logdir(env_id: str, algo: str, seed: int) -> Path:
    """runs/{env}__{algo}__{seed}__{unix time} (CleanRL's run name)."""
    return Path("runs") / f"{env_id.replace('/', '_')}__{algo}__{seed}__{int(time.time())}"


def _json_safe(value: Any) -> Any:
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, (np.floating, np.integer)):
        return _json_safe(value.item())
    if isinstance(value, dict):
        return {k: _json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_json_safe(v) for v in value]
    return value


@contextlib.contextmanager
def writing(run_path: Path, what: str, tmp: Path | None = None):
    """An OSError while writing a run's files (a full disk, lost permissions, a failing disk)
    becomes a LogdirError that says what to do, and `tmp`, a half-written file, goes; whatever was
    renamed into place before stays intact."""
    try:
        yield
    except OSError as exc:
        if tmp is not None:
            with contextlib.suppress(OSError):
                tmp.unlink(missing_ok=True)
        full = exc.errno in (errno.ENOSPC, errno.EDQUOT)
        raise LogdirError(
            f"cannot write {what} in {str(run_path)!r} ({exc.strerror or exc}){': the disk is full' if full else ''}. "
            "The checkpoints written before stay loadable: "
            f"{'free space' if full else 'fix the disk or its permissions'}, "
            f"then `meps-dist train --resume {run_path}`"
        ) from exc


def save_policy(
    path: Path,
    mu: np.ndarray,
    obs_mean: np.ndarray,
    obs_std: np.ndarray,
    env_id: str,
    algo: str,
    policy: dict | None = None,
    act_bounds: tuple[np.ndarray, np.ndarray] | None = None,
) -> None:
    """An .npz a user can load without the trainer (meps_dist.load_policy): the mean `mu`, the
    normaliser, the policy's family and sizes (`policy`, JSON: core/policy.PolicyShape; a file
    without it is the linear policy a = mu^T ((obs - obs_mean) / obs_std)) and the task's action
    bounds. Written to a temporary file first and renamed, so a reader never sees half a file."""
    tmp = path.with_name(path.name + ".tmp")
    extra = {}
    if policy is not None:
        extra["policy"] = np.array(json.dumps(policy))
    if act_bounds is not None:
        extra["act_low"], extra["act_high"] = (np.asarray(bound, dtype=np.float64) for bound in act_bounds)
    try:
        with open(tmp, "wb") as fh:
            np.savez(
                fh, mu=mu, obs_mean=obs_mean, obs_std=obs_std, env_id=np.array(env_id), algo=np.array(algo), **extra
            )
        os.replace(tmp, path)
    except OSError:
        tmp.unlink(missing_ok=True)
        raise


class RunDir:
    def __init__(self, path: Path):
        self.path = Path(path)
        self._metrics = None
        self._lock = None

    def lock(self) -> None:
        """Take the directory's lock for the life of this process, or raise LogdirError naming the
        process that trains into it (two writers would interleave their metrics and checkpoints)."""
        fh, holder = _take_lock(self.path)
        if holder:
            raise LogdirError(
                f"{holder} is training into {str(self.path)!r}; wait for it to end, or choose another --logdir"
            )
        if fh is None:
            return
        fh.seek(0)
        fh.truncate()
        fh.write(f"pid {os.getpid()} on {socket.gethostname()} since {time.strftime('%Y-%m-%d %H:%M:%S')}\n")
        fh.flush()
        self._lock = fh  # released by unlock(), or when the process ends, however it ends

    def unlock(self) -> None:
        """Release the lock and remove its file (a run that ends leaves no .lock behind; one killed
        leaves a file that no process holds, which the next run takes)."""
        if self._lock is not None:
            with contextlib.suppress(OSError):  # while held: nobody can take the old file in between
                (self.path / LOCK).unlink()
            self._lock.close()  # closing the file releases the flock
            self._lock = None

    @classmethod
    def prepare(cls, path: str | Path, overwrite: bool = False) -> "RunDir":
        """Check that `path` can take a new run, before any work starts."""
        path = Path(path)
        if path.exists() and not path.is_dir():
            raise LogdirError(f"logdir {str(path)!r} is a file, not a directory; choose another --logdir")
        present = [name for name in RUN_FILES if (path / name).exists()]
        if present and not overwrite:
            state = "a finished run" if POLICY_FINAL in present else "an unfinished run"
            raise LogdirError(
                f"logdir {str(path)!r} already holds {state} ({', '.join(present)}); "
                f"pass --overwrite to replace it, or choose another --logdir"
            )
        try:
            path.mkdir(parents=True, exist_ok=True)
            probe = path / ".write-test"
            probe.write_text("ok")
            probe.unlink()
        except OSError as exc:
            raise LogdirError(
                f"cannot write to logdir {str(path)!r}: {exc.strerror or exc}; choose another --logdir"
            ) from None
        return cls(path)

    def clear(self) -> None:
        """Remove a previous run's files (--overwrite), once the new run is ready to start."""
        for name in RUN_FILES:
            target = self.path / name
            if target.is_dir():
                shutil.rmtree(target)
            elif target.exists():
                target.unlink()
        for old in self.path.glob("events.out.tfevents.*"):
            old.unlink()

    @classmethod
    def open_existing(cls, path: str | Path) -> "RunDir":
        """The directory of a run to resume; LogdirError if it holds none."""
        path = Path(path)
        if not path.is_dir():
            raise LogdirError(f"no run to resume at {str(path)!r}: not a directory")
        if not (path / CONFIG).is_file():
            raise LogdirError(f"{str(path)!r} holds no meps-dist run (no {CONFIG}); nothing to resume")
        return cls(path)

    def finished(self) -> bool:
        """Whether the run ended at the budget its config.json names: policy_final.npz is written
        only then (a resume that extends the run removes it), and the last metrics row is at that
        budget (which also tells a run extended before policy_final.npz was removed on resume)."""
        if not (self.path / POLICY_FINAL).exists():
            return False
        try:
            run, rows = self.read_config()["run"], self.metrics()
        except (LogdirError, OSError, ValueError, KeyError, TypeError):
            return False
        if not rows or not isinstance(run, dict):
            return False
        last = rows[-1]
        return (run.get("iterations") is not None and last.get("iteration", 0) >= run["iterations"]) or (
            run.get("timesteps") is not None and last.get("timesteps", 0) >= run["timesteps"]
        )

    def unfinish(self) -> None:
        """A finished run about to be extended: until it ends again it has no final policy or evaluation."""
        (self.path / POLICY_FINAL).unlink(missing_ok=True)
        self.write_final_eval(None)

    def has_checkpoint(self) -> bool:
        folder = self.path / CHECKPOINT_DIR
        return folder.is_dir() and any(folder.glob("ckpt_*.pkl"))

    def metrics(self) -> list[dict[str, Any]]:
        return read_metrics(self.path)

    def final_eval(self) -> dict[str, Any] | None:
        """final_eval.json, or None where the run has none (unfinished, or its evaluation failed)."""
        try:
            return json.loads((self.path / FINAL_EVAL).read_text())
        except (OSError, ValueError):
            return None

    def read_config(self) -> dict[str, Any]:
        try:
            config = json.loads((self.path / CONFIG).read_text())
            if not isinstance(config, dict) or not {"run", "algo"} <= set(config):
                raise ValueError("it lacks the 'run' and 'algo' sections")
            return config
        except (OSError, ValueError) as exc:
            raise LogdirError(f"{CONFIG} in {str(self.path)!r} is corrupt ({exc}); the run cannot be resumed") from None

    def truncate_metrics(self, last_iteration: int) -> int:
        """Keep the rows up to `last_iteration` (those a checkpoint covers; a torn last line goes
        too), so that a resumed run writes each iteration exactly once. Returns the rows kept."""
        path = self.path / METRICS
        if not path.exists():
            return 0
        kept = []
        for line in path.read_text(encoding="utf-8").splitlines():
            try:
                row = json.loads(line)
            except ValueError:
                continue
            if row.get("iteration", 0) <= last_iteration:
                kept.append(line)
        tmp = path.with_name(path.name + ".tmp")
        with writing(self.path, METRICS, tmp):
            tmp.write_text("".join(line + "\n" for line in kept), encoding="utf-8")
            os.replace(tmp, path)
        return len(kept)

    def write_config(self, config: dict[str, Any]) -> None:
        tmp = self.path / (CONFIG + ".tmp")
        with writing(self.path, CONFIG, tmp):
            tmp.write_text(json.dumps(_json_safe(config), indent=2) + "\n")
            os.replace(tmp, self.path / CONFIG)

    def write_final_eval(self, result: dict[str, Any] | None) -> None:
        """final_eval.json, the evaluation of the final mean (atomically); None removes it."""
        target = self.path / FINAL_EVAL
        if result is None:
            target.unlink(missing_ok=True)
            return
        tmp = target.with_name(FINAL_EVAL + ".tmp")
        with writing(self.path, FINAL_EVAL, tmp):
            tmp.write_text(json.dumps(_json_safe(result), indent=2) + "\n")
            os.replace(tmp, target)

    def append_metrics(self, row: dict[str, Any]) -> None:
        with writing(self.path, METRICS):
            if self._metrics is None:
                self._metrics = open(self.path / METRICS, "a", encoding="utf-8")
            self._metrics.write(json.dumps(_json_safe(row)) + "\n")
            self._metrics.flush()

    def sync_metrics(self) -> None:
        """On disk before a checkpoint is: a checkpoint of iteration k never outlives rows <= k
        (a row whose write failed is flushed again here, and fails again: no checkpoint then)."""
        if self._metrics is not None:
            with writing(self.path, METRICS):
                self._metrics.flush()
                os.fsync(self._metrics.fileno())

    def save_policy(self, name: str, mu, obs_mean, obs_std, env_id: str, algo: str, **recorded) -> Path:
        """save_policy into the logdir; `recorded`: its `policy` and `act_bounds`."""
        target = self.path / name
        with writing(self.path, name):
            save_policy(target, mu, obs_mean, obs_std, env_id, algo, **recorded)
        return target

    def close(self) -> None:
        if self._metrics is not None:
            metrics, self._metrics = self._metrics, None
            # NOTE: a flush that fails here failed already (reported there); a torn last line is dropped on resume
            with contextlib.suppress(OSError):
                metrics.flush()
                os.fsync(metrics.fileno())  # before the final checkpoint, as before every other
            with contextlib.suppress(OSError):
                metrics.close()  # the handle goes whatever the disk says


def read_metrics(path: str | Path) -> list[dict[str, Any]]:
    """The rows of a run's metrics.jsonl."""
    path = Path(path)
    if path.is_dir():
        path = path / METRICS
    with open(path, encoding="utf-8") as fh:
        lines = [line for line in fh if line.strip()]
    rows = []
    for number, line in enumerate(lines):
        try:
            rows.append(json.loads(line))
        except ValueError:
            if number < len(lines) - 1:
                raise
            # NOTE: a last line torn by a kill mid-write is not an iteration (resume drops it too)
    return rows
