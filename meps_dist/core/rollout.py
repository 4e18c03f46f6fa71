"""Rollouts of linear policies, many at once, and the batch of jobs one worker runs.

`run_jobs` is what every executor runs where the environments live: the serial executor in
process, a Ray actor on a node. It runs a call's jobs on the slots of a `Sims` in lockstep: each
slot plays one job's episode, and a slot whose episode ends takes the next job. The policy, the
normalisation and the entropy term are computed for all slots in one numpy expression a step,
row by row, so a job's numbers do not depend on which jobs share its call, on the number of slots
or on the backend (tests/test_sims.py). It returns only scalars and observation-statistics deltas.
"""

from __future__ import annotations

import queue
import threading
import traceback
from dataclasses import dataclass
from time import perf_counter
from typing import Sequence

import numpy as np

from meps_dist.core.entropy import MIN_SQ_NORM, entropy_sum
from meps_dist.core.messages import NO_OFFSET, RolloutContext, RolloutJob, RolloutResult
from meps_dist.core.noise import NoiseTable
from meps_dist.core.policy import policy_theta
from meps_dist.core.running_stats import ObsStats
from meps_dist.core.sims import SimStepError, Sims


@dataclass(frozen=True)
class JobFailure:
    """An exception raised inside a rollout, with the job and the worker it happened on."""

    job_id: int
    worker: str
    error: str
    traceback: str

    def message(self, iteration: int) -> str:
        return (
            f"iteration {iteration + 1}: job {self.job_id} failed on {self.worker}: {self.error}\n"
            f"--- original traceback ---\n{self.traceback}"
        )


def job_theta(table: NoiseTable, context: RolloutContext, job: RolloutJob, draw_seed: int) -> np.ndarray:
    """The parameters job `job` runs, from (mu, offset, sign, draw seed)."""
    mu = context.mu
    noise = table.get(job.noise_offset, mu.size) if job.noise_offset != NO_OFFSET else None
    return policy_theta(mu, noise, job.sign, context.sigma, job.params, job.param_std, draw_seed)


def _kept(sims: Sims, name: str, shape: tuple[int, int, int], longer_ok: bool = False) -> np.ndarray:
    """The first shape[0] rows of an array of `shape` kept on `sims` from call to call (with
    `longer_ok`, its axis 1 may be longer): its memory is written once, not at every call. A
    fresh np.zeros is mapped lazily, page by page, on first write: Humanoid's observation buffer
    (64 x 1000 x 348 floats, 178 MB) cost 420-450 us a lockstep step in page faults, against
    25-33 us reused (2-core EPYC, 2026-12-17). Every row a call reads is written by that call
    first (a slot's parameters when its job starts, its observations step by step), so what a
    former call left in it is never read."""
    kept = sims.__dict__.setdefault("_kept_buffers", {})
    buf = kept.get(name)
    fits = (
        buf is not None
        and buf.shape[0] >= shape[0]
        and buf.shape[2] == shape[2]
        and (buf.shape[1] >= shape[1] if longer_ok else buf.shape[1] == shape[1])
    )
    if not fits:
        buf = kept[name] = np.zeros((max(shape[0], sims.capacity), *shape[1:]))
    return buf[: shape[0]]


class _Slots:
    """Per-slot state of the jobs in flight; the large arrays (parameters, observations) are
    kept from call to call (`_kept`), the others allocated once per call."""

    def __init__(self, sims: Sims, n: int, obs_dim: int, act_dim: int, collect: bool, horizon: int):
        self.sims = sims
        self.n = n
        self.job = np.full(n, -1, dtype=np.int64)  # index into the call's jobs, -1: free
        self.theta = _kept(sims, "theta", (n, obs_dim, act_dim))
        self.stochastic = np.zeros(n, dtype=bool)
        self.total = np.zeros(n)
        self.steps = np.zeros(n, dtype=np.int64)
        self.sum_log_sq = np.zeros(n)
        self.s = np.zeros((n, obs_dim))
        self.s_rows = self.s[:, None, :]  # (n, 1, obs_dim) for the row-by-row matmul
        self.s_sq = np.zeros((n, obs_dim))
        self.log_sq = np.zeros(n)
        # the actions of all the sims' slots; this call's jobs use the first n
        self.all_actions = np.zeros((sims.capacity, act_dim))
        self.actions = self.all_actions[:n]
        self.action_rows = self.actions.reshape(n, 1, act_dim)
        self.done = np.zeros(n, dtype=bool)
        self.ids = np.arange(n)
        self.obs_buf = _kept(sims, "obs", (n, horizon, obs_dim), longer_ok=True) if collect else None

    def grow(self) -> None:
        old = self.obs_buf
        self.obs_buf = _kept(self.sims, "obs", (old.shape[0], 2 * old.shape[1], old.shape[2]), longer_ok=True)
        self.obs_buf[:, : old.shape[1]] = old


# A running call gives episodes away only where they are worth the round trips: where the given
# episodes' steps left (up to the time limit), at this call's seconds per episode step so far,
# come to at least this long.
MIN_GIVE_S = 0.01


class Giving:
    """Where another thread (a Ray worker's `give`, workers/actor.py) asks a running `run_jobs`
    for some of its episodes: `request` is a queue that the lockstep loop, which reads it once a
    step, answers with what it gives (`run_jobs`'s `give`), or with None."""

    def __init__(self):
        self.lock = threading.Lock()
        self.request: queue.Queue | None = None


def _nbytes(value) -> int:
    """The bytes of the numpy arrays in `value`, a dict or list of them (what a give hands over)."""
    if isinstance(value, np.ndarray):
        return value.nbytes
    items = value.values() if isinstance(value, dict) else value if isinstance(value, (list, tuple)) else ()
    return sum(_nbytes(item) for item in items)


def run_jobs(
    sims: Sims,
    table: NoiseTable,
    context: RolloutContext,
    jobs: Sequence[RolloutJob],
    worker: str = "the serial executor",
    give: Giving | None = None,
    given: dict | None = None,
) -> list[RolloutResult] | JobFailure:
    """Run `jobs` on `sims`, results in job order; an exception becomes a JobFailure naming the
    job and the worker, with the original traceback, instead of an opaque remote error.

    `give`: where another thread may ask for some of this call's work while it runs (the Ray
    executor's `dealing = "steal"`): at the next step the loop gives half of its jobs not yet
    started and half of its episodes in progress, their simulations' state (`Sims.export_slots`),
    step counts, sums and observations so far, and leaves them out of its results. `given`: what
    another call gave, to go on with here: each episode goes on exactly as it would have where it
    started (tests/test_sims.py), so results never depend on what was given where.

    NOTE: this is the one function longer than 60 lines, on purpose: the lockstep step loop is
    the trainer's hot path, and its state lives in locals and in-place numpy calls (no method
    call or attribute lookup per step that it can avoid), which is what keeps rollouts at about
    0.9 of the raw MuJoCo rate (README, Performance)."""
    jobs = list(jobs)
    running = given["running"] if given is not None else None
    if given is not None:
        jobs = list(running["jobs"]) + list(given["fresh"]) + jobs
    if not jobs:
        return []
    if give is not None and not sims.can_export:
        give = None  # (gymnasium's simulations cannot be moved)
    obs_dim, act_dim = context.mu.shape
    n = min(len(jobs), sims.capacity)
    # NOTE: the buffer is for all slots, allocated when any job collects
    collect = any(job.collect_obs_stats for job in jobs)
    b = _Slots(sims, n, obs_dim, act_dim, collect, horizon=min(sims.max_episode_steps or 1000, 1000))
    limit = sims.time_limit
    mean, std = context.obs_mean, context.obs_std
    low, high = sims.act_low, sims.act_high
    results: list[RolloutResult | None] = [None] * len(jobs)
    next_job = 0
    current = -1  # the job being started or finished, for error reports
    gave: set[int] = set()  # the indices of the jobs given away while in progress
    began = perf_counter()

    def start(slots: np.ndarray) -> None:
        nonlocal next_job, current
        seeds = []
        for slot in slots:
            current = next_job
            job = jobs[next_job]
            b.job[slot] = next_job
            env_seed, draw_seed = job.seeds(context.run_seed, context.iteration)
            b.theta[slot] = job_theta(table, context, job, draw_seed)
            b.stochastic[slot] = job.param_std > 0
            b.total[slot] = b.sum_log_sq[slot] = 0.0
            b.steps[slot] = 0
            seeds.append(env_seed)
            next_job += 1
        sims.reset(slots, seeds)

    def adopt(slots: np.ndarray) -> None:
        """Go on with the episodes in progress of `given` on `slots` (its first jobs)."""
        nonlocal next_job, current
        for i, slot in enumerate(slots):
            current = next_job
            job = jobs[next_job]
            b.job[slot] = next_job
            b.theta[slot] = job_theta(table, context, job, job.seeds(context.run_seed, context.iteration)[1])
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
            next_job += 1
        sims.import_slots(slots, running["sim"])

    def package(rate: float) -> dict | None:
        """What this call gives when asked (see `give`): half of its jobs not started, and half
        of its episodes in progress where their steps left to the time limit, at `rate` seconds
        a step, come to at least MIN_GIVE_S (those furthest from the limit), with `nbytes`, the
        bytes of the arrays that go with them; None if nothing."""
        fresh_n = (len(jobs) - next_job) // 2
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
                "sim": sims.export_slots(order),
                "obs_rows": [
                    b.obs_buf[slot, : b.steps[slot]].copy() if collect and job.collect_obs_stats else None
                    for slot, job in zip(order, moved)
                ],
            },
        }
        out["nbytes"] = _nbytes(out["running"])
        del jobs[len(jobs) - fresh_n :], results[len(results) - fresh_n :]
        gave.update(int(b.job[slot]) for slot in order)
        b.job[order] = -1
        return out

    def masks(active: np.ndarray, tick: int, next_limit: int) -> tuple:
        """What the loop keeps of the slots with a job (`active`, some) once slots have changed
        hands: whether all have one, the rows to step, those whose entropy term counts, whether
        any does, and the tick at which the next reaches the time limit."""
        all_active = bool(active.all())
        entropy_rows = active & b.stochastic
        if limit is not None:
            next_limit = tick + int(limit - b.steps[active].max())
        return (
            all_active,
            slice(0, n) if all_active else np.flatnonzero(active),
            entropy_rows,
            bool(entropy_rows.any()),
            next_limit,
        )

    def finish(slot: int) -> None:
        nonlocal current
        index = current = int(b.job[slot])
        job = jobs[index]
        steps = int(b.steps[slot])
        entropy = (
            entropy_sum(context.entropy_mode, job.param_std, act_dim, steps, float(b.sum_log_sq[slot]))
            if job.param_std > 0
            else 0.0
        )
        stats = None
        if job.collect_obs_stats:
            observations = b.obs_buf[slot, :steps]
            # NOTE: a rollout with non-finite observations yields no statistics, so one bad episode
            # cannot poison the normaliser of the whole run.
            stats = ObsStats.from_batch(observations) if np.isfinite(observations).all() else ObsStats.empty(obs_dim)
        total = float(b.total[slot])
        results[index] = RolloutResult(
            job_id=job.job_id,
            env_return=total,
            shaped_return=total - context.reward_shift * steps,
            entropy_sum=entropy,
            steps=steps,
            obs_stats=stats,
        )
        b.job[slot] = -1

    try:
        adopted = min(len(running["jobs"]), n) if running is not None else 0
        if adopted:
            adopt(b.ids[:adopted])
        if adopted < n:
            start(b.ids[adopted:])
        all_active, active, rows = True, b.job >= 0, slice(0, n)
        entropy_rows = b.stochastic.copy()
        any_stochastic = bool(entropy_rows.any())
        # `synced`: every slot is at step `tick`; `tick` is never below a slot's step (a call that
        # goes on with given episodes starts at the furthest one's)
        tick, synced = int(b.steps.max()), not adopted
        # the tick at which the next slot reaches the time limit
        next_limit = limit if limit is not None else -1
        obs = sims.obs[:n]
        with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
            while True:
                if give is not None and give.request is not None:
                    with give.lock:
                        answer, give.request = give.request, None
                    out = None
                    try:  # (every request taken is answered, with None if the package fails)
                        if answer is not None:
                            done_steps = sum(r.steps for r in results if r is not None) + int(b.steps[b.job >= 0].sum())
                            out = package((perf_counter() - began) / max(done_steps, 1))
                    finally:
                        if answer is not None:
                            answer.put(out)
                    if out is not None:
                        active = b.job >= 0
                        all_active, rows, entropy_rows, any_stochastic, next_limit = masks(active, tick, next_limit)
                if collect:
                    if tick >= b.obs_buf.shape[1] and int(b.steps.max()) >= b.obs_buf.shape[1]:
                        b.grow()
                    if synced:
                        b.obs_buf[:, tick] = obs
                    elif all_active:
                        b.obs_buf[b.ids, b.steps] = obs
                    else:
                        b.obs_buf[rows, b.steps[rows]] = obs[rows]
                # NOTE: the expressions of policy.normalise and policy.act, row by row: a row's
                # numbers do not depend on the other rows
                np.subtract(obs, mean, out=b.s)
                np.divide(b.s, std, out=b.s)
                np.matmul(b.s_rows, b.theta, out=b.action_rows)
                if any_stochastic:
                    np.square(b.s, out=b.s_sq)
                    np.add.reduce(b.s_sq, axis=1, out=b.log_sq)
                    np.maximum(b.log_sq, MIN_SQ_NORM, out=b.log_sq)
                    np.log(b.log_sq, out=b.log_sq)
                    np.add(b.sum_log_sq, b.log_sq, out=b.sum_log_sq, where=entropy_rows)
                if context.clip_actions:
                    np.maximum(b.actions, low, out=b.actions)
                    np.minimum(b.actions, high, out=b.actions)
                current = -1
                sims.step(rows, b.all_actions)
                if all_active:
                    np.add(b.total, sims.reward[:n], out=b.total)
                    b.steps += 1
                else:
                    np.add(b.total, sims.reward[:n], out=b.total, where=active)
                    b.steps += active
                tick += 1
                if sims.can_terminate or limit is None:
                    np.logical_or(sims.terminated[:n], sims.truncated[:n], out=b.done)
                    if not all_active:
                        # NOTE: a free slot keeps its last episode's flag; unmasked, it would send
                        # every later step through the ending branch below (about 15 numpy calls)
                        np.logical_and(b.done, active, out=b.done)
                    ending = np.count_nonzero(b.done)
                else:
                    ending = False
                if tick == next_limit:  # gymnasium's TimeLimit
                    np.logical_or(b.done, b.steps >= limit, out=b.done)
                    ending = True
                if ending:
                    if not all_active:
                        b.done &= active
                    ended = np.flatnonzero(b.done)
                    for slot in ended:
                        finish(int(slot))
                    free = np.flatnonzero(b.job < 0)
                    refill = free[: len(jobs) - next_job]
                    if len(refill):
                        start(refill)
                        synced = False
                    b.done[:] = False
                    active = b.job >= 0
                    if not active.any():
                        break
                    all_active, rows, entropy_rows, any_stochastic, next_limit = masks(active, tick, next_limit)
    except SimStepError as exc:
        index = int(b.job[exc.slot]) if exc.slot < n and b.job[exc.slot] >= 0 else max(current, 0)
        cause = exc.__cause__ or exc
        return JobFailure(jobs[index].job_id, worker, str(exc), "".join(traceback.format_exception(cause)))
    except Exception as exc:  # noqa: BLE001 - reported whole to the learner
        index = current if current >= 0 else int(np.flatnonzero(b.job >= 0)[0]) if (b.job >= 0).any() else 0
        return JobFailure(jobs[index].job_id, worker, f"{type(exc).__name__}: {exc}", traceback.format_exc())
    if gave:
        return [r for i, r in enumerate(results) if i not in gave]  # type: ignore[misc]
    return results  # type: ignore[return-value]
