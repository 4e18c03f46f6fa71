"""Work handed from one running call of `run_jobs` to another (the Ray executor's `dealing = "steal"`).

While a call runs, another thread (a Ray worker's `give`, workers/actor.py) may ask it for some of
its work through a `Giving`. The lockstep loop looks once a step (`Handover.asked`); when asked,
it gives half of its jobs not yet started and half of its episodes in progress, where their steps
left are worth the round trips: their simulations' state (`Sims.export_slots`), step counts,
sums and observations so far, and leaves them out of its results (`Handover.answer`). Another
call goes on with what was given exactly as the giver would have (`adopt`), so results never
depend on what was given where (tests/test_sims.py).
"""

from __future__ import annotations

import queue
import threading
from time import perf_counter
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:  # (the loop's state: core/rollout.py)
    from meps_dist.core.rollout import Lockstep

# A running call gives episodes away only where they are worth the round trips: where the given
# episodes' steps left (up to the time limit), at this call's seconds per episode step so far,
# come to at least this long.
MIN_GIVE_S = 0.01


class Giving:
    """Where another thread asks a running `run_jobs` for some of its episodes: `request` is a
    queue that the lockstep loop, which reads it once a step, answers with what it gives, or
    with None."""

    def __init__(self):
        self.lock = threading.Lock()
        self.request: queue.Queue | None = None


def _nbytes(value) -> int:
    """The bytes of the numpy arrays in `value`, a dict or list of them (what a give hands over)."""
    if isinstance(value, np.ndarray):
        return value.nbytes
    items = value.values() if isinstance(value, dict) else value if isinstance(value, (list, tuple)) else ()
    return sum(_nbytes(item) for item in items)


class Handover:
    """The loop's side of a `Giving`: whether it is asked, and its answer."""

    def __init__(self, giving: Giving):
        self.giving = giving
        self.began = perf_counter()

    def asked(self) -> bool:
        return self.giving.request is not None

    def answer(self, loop: Lockstep) -> bool:
        """Take the request and answer it with what `loop` gives (None if nothing, or if packing
        fails: every request taken is answered); True where slots changed hands."""
        with self.giving.lock:
            answer, self.giving.request = self.giving.request, None
        if answer is None:
            return False
        out = None
        try:
            b = loop.b
            done_steps = sum(r.steps for r in loop.results if r is not None) + int(b.steps[b.job >= 0].sum())
            out = package(loop, (perf_counter() - self.began) / max(done_steps, 1))
        finally:
            answer.put(out)
        return out is not None


def package(loop: Lockstep, rate: float) -> dict | None:
    """What `loop` gives when asked: half of its jobs not started, and half of its episodes in
    progress where their steps left to the time limit, at `rate` seconds a step, come to at least
    MIN_GIVE_S (those furthest from the limit), with `nbytes`, the bytes of the arrays that go with
    them; None if nothing."""
    b, jobs, limit = loop.b, loop.jobs, loop.limit
    fresh_n = (len(jobs) - loop.next_job) // 2
    alive = np.flatnonzero(b.job >= 0)
    order = alive[np.argsort(b.steps[alive], kind="stable")][: len(alive) // 2]
    if limit is not None:
        left = np.maximum(limit - b.steps[order], 0)
        if float(left.sum()) * rate < MIN_GIVE_S:
            order = order[:0]
    if not fresh_n and not len(order):
        return None
    # (everything is read before anything changes: a failure here leaves the call as it was)
    fresh = jobs[len(jobs) - fresh_n :]
    moved = [jobs[int(b.job[slot])] for slot in order]
    out = {
        "fresh": fresh,
        "running": {
            "jobs": moved,
            "steps": b.steps[order].copy(),
            "total": b.total[order].copy(),
            "sum_log_sq": b.sum_log_sq[order].copy(),
            "sim": loop.sims.export_slots(order),
            "obs_rows": [
                b.obs_buf[slot, : b.steps[slot]].copy() if loop.collect and job.collect_obs_stats else None
                for slot, job in zip(order, moved)
            ],
        },
    }
    out["nbytes"] = _nbytes(out["running"])
    del jobs[len(jobs) - fresh_n :], loop.results[len(loop.results) - fresh_n :]
    loop.gave.update(int(b.job[slot]) for slot in order)
    b.job[order] = -1
    return out


def adopt(loop: Lockstep, slots: np.ndarray, running: dict) -> None:
    """Go on with the episodes in progress that another call gave (`running`) on `slots`, which
    take the loop's first jobs: their parameters, step counts, sums, observations and states."""
    b = loop.b
    for i, slot in enumerate(slots):
        loop.current = loop.next_job
        job = loop.jobs[loop.next_job]
        b.job[slot] = loop.next_job
        b.theta[slot] = loop.theta_of(job)
        b.stochastic[slot] = job.param_std > 0
        b.total[slot], b.steps[slot], b.sum_log_sq[slot] = (
            running["total"][i],
            running["steps"][i],
            running["sum_log_sq"][i],
        )
        rows = running["obs_rows"][i]
        if rows is not None and len(rows):
            while b.obs_buf.shape[1] < len(rows):
                b.grow()
            b.obs_buf[slot, : len(rows)] = rows
        loop.next_job += 1
    loop.sims.import_slots(slots, running["sim"])
