"""Rollouts of policies (linear or MLP), many at once, and the batch of jobs one worker runs.

`run_jobs` is what every executor runs where the environments live: the serial executor in
process, a Ray actor on a node. It runs a call's jobs on the slots of a `Sims` in lockstep: each
slot plays one job's episode, and a slot whose episode ends takes the next job. The policy, the
normalisation and the entropy term are computed for all slots in one numpy expression a step,
row by row, so a job's numbers do not depend on which jobs share its call, on the number of slots
or on the backend (tests/test_sims.py). It returns only scalars and observation-statistics deltas.
"""

from __future__ import annotations

import traceback
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from meps_dist.core.entropy import MIN_SQ_NORM, entropy_sum
from meps_dist.core.handover import Giving, Handover, adopt
from meps_dist.core.messages import NO_OFFSET, RolloutContext, RolloutJob, RolloutResult
from meps_dist.core.noise import NoiseTable
from meps_dist.core.policy import PolicyShape, policy_theta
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
    fresh np.zeros is mapped lazily, page by page, on first write: on Humanoid's 178 MB observation
    buffer the page faults cost an order of magnitude more a step than a buffer reused
    (experiments/results/bench/code-notes.md). Every row a call reads is written by that call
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

    def __init__(
        self, sims: Sims, n: int, obs_dim: int, act_dim: int, collect: bool, horizon: int, policy: PolicyShape | None
    ):
        self.sims = sims
        self.n = n
        self.job = np.full(n, -1, dtype=np.int64)  # index into the call's jobs, -1: free
        if policy is None:  # the linear policy: a slot's theta is its (obs_dim, act_dim) matrix
            self.theta = _kept(sims, "theta", (n, obs_dim, act_dim))
            feature_dim = obs_dim
        else:  # an MLP: a slot's theta is its flat parameter vector (core/policy.py's layout)
            self.theta = _kept(sims, "theta_flat", (n, 1, policy.size))[:, 0, :]
            feature_dim = policy.feature_dim
        self.stochastic = np.zeros(n, dtype=bool)
        self.total = np.zeros(n)
        self.steps = np.zeros(n, dtype=np.int64)
        self.sum_log_sq = np.zeros(n)
        self.s = np.zeros((n, obs_dim))
        self.s_rows = self.s[:, None, :]  # (n, 1, obs_dim) for the row-by-row matmul
        self.s_sq = np.zeros((n, feature_dim))  # the squares of the last layer's input (eq. 19's s)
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
    executor's `dealing = "steal"`; core/handover.py): what is given is left out of the results.
    `given`: what another call gave, to go on with here, exactly as it would have gone on where it
    started."""
    jobs = list(jobs)
    if given is not None:
        jobs = list(given["running"]["jobs"]) + list(given["fresh"]) + jobs
    if not jobs:
        return []
    handover = Handover(give) if give is not None and sims.can_export else None  # (gymnasium's cannot move)
    loop = Lockstep(sims, table, context, jobs, handover)
    try:
        loop.begin(given["running"] if given is not None else None)
        loop.run()
    except SimStepError as exc:
        b = loop.b
        index = int(b.job[exc.slot]) if exc.slot < loop.n and b.job[exc.slot] >= 0 else max(loop.current, 0)
        cause = exc.__cause__ or exc
        return JobFailure(jobs[index].job_id, worker, str(exc), "".join(traceback.format_exception(cause)))
    except Exception as exc:  # noqa: BLE001 - reported whole to the learner
        b = loop.b
        index = loop.current if loop.current >= 0 else int(np.flatnonzero(b.job >= 0)[0]) if (b.job >= 0).any() else 0
        return JobFailure(jobs[index].job_id, worker, f"{type(exc).__name__}: {exc}", traceback.format_exc())
    if loop.gave:
        return [r for i, r in enumerate(loop.results) if i not in loop.gave]  # type: ignore[misc]
    return loop.results  # type: ignore[return-value]


class Lockstep:
    """One call's jobs stepped in lockstep on the slots of a `Sims`: a slot plays one job's
    episode, and a slot whose episode ends takes the next job.

    NOTE: the step (`observe`, `act`, `advance`) is the trainer's hot path: its arrays are written
    in place by numpy calls, each method binds what it reads to locals once, and the loop makes
    three method calls a step, a small part of a step's numpy and MuJoCo work (the bench:
    experiments/results/bench/issue38/)."""

    def __init__(self, sims: Sims, table: NoiseTable, context: RolloutContext, jobs: list, handover):
        self.sims, self.table, self.context, self.jobs, self.handover = sims, table, context, jobs, handover
        policy = context.policy
        self.policy = policy = None if policy is None or policy.linear else policy  # None: the linear policy
        obs_dim, self.act_dim = context.mu.shape if policy is None else (policy.obs_dim, policy.act_dim)
        self.n = n = min(len(jobs), sims.capacity)
        # NOTE: the buffer is for all slots, allocated when any job collects
        self.collect = any(job.collect_obs_stats for job in jobs)
        horizon = min(sims.max_episode_steps or 1000, 1000)
        self.b = _Slots(sims, n, obs_dim, self.act_dim, self.collect, horizon, policy)
        self.limit = sims.time_limit
        self.results: list[RolloutResult | None] = [None] * len(jobs)
        self.next_job = 0
        self.current = -1  # the job being started or finished, for error reports
        self.gave: set[int] = set()  # the indices of the jobs given away while in progress

    def theta_of(self, job: RolloutJob) -> np.ndarray:
        return job_theta(self.table, self.context, job, job.seeds(self.context.run_seed, self.context.iteration)[1])

    def start(self, slots: np.ndarray) -> None:
        """The next jobs on `slots`: their parameters, their episodes reset."""
        b, context, seeds = self.b, self.context, []
        for slot in slots:
            self.current = self.next_job
            job = self.jobs[self.next_job]
            b.job[slot] = self.next_job
            env_seed, draw_seed = job.seeds(context.run_seed, context.iteration)
            b.theta[slot] = job_theta(self.table, context, job, draw_seed)
            b.stochastic[slot] = job.param_std > 0
            b.total[slot] = b.sum_log_sq[slot] = 0.0
            b.steps[slot] = 0
            seeds.append(env_seed)
            self.next_job += 1
        self.sims.reset(slots, seeds)

    def begin(self, running: dict | None) -> None:
        """Every slot with a job: first the episodes given in progress (`running`), then new ones."""
        b, n = self.b, self.n
        adopted = min(len(running["jobs"]), n) if running is not None else 0
        if adopted:
            adopt(self, b.ids[:adopted], running)
        if adopted < n:
            self.start(b.ids[adopted:])
        self.obs = self.sims.obs[:n]
        self.all_active, self.active, self.rows = True, b.job >= 0, slice(0, n)
        self.entropy_rows = b.stochastic.copy()
        self.any_stochastic = bool(self.entropy_rows.any())
        # `synced`: every slot is at step `tick`; `tick` is never below a slot's step (a call that
        # goes on with given episodes starts at the furthest one's)
        self.tick, self.synced = int(b.steps.max()), not adopted
        # the tick at which the next slot reaches the time limit
        self.next_limit = self.limit if self.limit is not None else -1

    def remask(self) -> None:
        """What the loop keeps of the slots with a job (some) once slots have changed hands:
        whether all have one, the rows to step, those whose entropy term counts, whether any
        does, and the tick at which the next reaches the time limit."""
        b, active = self.b, self.b.job >= 0
        self.active = active
        self.all_active = bool(active.all())
        self.entropy_rows = active & b.stochastic
        if self.limit is not None:
            self.next_limit = self.tick + int(self.limit - b.steps[active].max())
        self.rows = slice(0, self.n) if self.all_active else np.flatnonzero(active)
        self.any_stochastic = bool(self.entropy_rows.any())

    def run(self) -> None:
        handover = self.handover
        with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
            while True:
                if handover is not None and handover.asked() and handover.answer(self):
                    self.remask()
                self.observe()
                self.act()
                if self.advance() and not self.end_episodes():
                    return

    def observe(self) -> None:
        """The observations of this step into the slots' buffer (the normaliser's statistics)."""
        if not self.collect:
            return
        b, obs = self.b, self.obs
        if self.tick >= b.obs_buf.shape[1] and int(b.steps.max()) >= b.obs_buf.shape[1]:
            b.grow()
        if self.synced:
            b.obs_buf[:, self.tick] = obs
        elif self.all_active:
            b.obs_buf[b.ids, b.steps] = obs
        else:
            b.obs_buf[self.rows, b.steps[self.rows]] = obs[self.rows]

    def act(self) -> None:
        """Every slot's action, and its entropy term (eq. 19's log s's) where its policy is stochastic.
        NOTE: the expressions of policy.normalise and policy.policy_action, row by row: a row's
        numbers do not depend on the other rows."""
        b, context = self.b, self.context
        np.subtract(self.obs, context.obs_mean, out=b.s)
        np.divide(b.s, context.obs_std, out=b.s)
        if self.policy is None:
            np.matmul(b.s_rows, b.theta, out=b.action_rows)
            features = b.s
        else:  # an MLP, every slot with its own parameters: one batched product per layer
            b.actions[:], features = self.policy.forward(b.theta, b.s)
        if self.any_stochastic:
            # eq. 19 on the last layer's input: given the hidden layers' draws, the action is
            # Gaussian with variance v^2 (h's + 1 with a bias) per dimension (docs/algorithm.md)
            np.square(features, out=b.s_sq)
            np.add.reduce(b.s_sq, axis=1, out=b.log_sq)
            if self.policy is not None and self.policy.bias:
                b.log_sq += 1.0
            np.maximum(b.log_sq, MIN_SQ_NORM, out=b.log_sq)
            np.log(b.log_sq, out=b.log_sq)
            np.add(b.sum_log_sq, b.log_sq, out=b.sum_log_sq, where=self.entropy_rows)
        if context.clip_actions:
            np.maximum(b.actions, self.sims.act_low, out=b.actions)
            np.minimum(b.actions, self.sims.act_high, out=b.actions)

    def advance(self) -> bool:
        """One step of every slot with a job; whether an episode ended (or reached the time limit)."""
        b, sims, n = self.b, self.sims, self.n
        self.current = -1
        sims.step(self.rows, b.all_actions)
        if self.all_active:
            np.add(b.total, sims.reward[:n], out=b.total)
            b.steps += 1
        else:
            np.add(b.total, sims.reward[:n], out=b.total, where=self.active)
            b.steps += self.active
        self.tick += 1
        ending = False
        if sims.can_terminate or self.limit is None:
            np.logical_or(sims.terminated[:n], sims.truncated[:n], out=b.done)
            if not self.all_active:
                # NOTE: a free slot keeps its last episode's flag; unmasked, it would send
                # every later step through `end_episodes` (about 15 numpy calls)
                np.logical_and(b.done, self.active, out=b.done)
            ending = bool(np.count_nonzero(b.done))
        if self.tick == self.next_limit:  # gymnasium's TimeLimit
            np.logical_or(b.done, b.steps >= self.limit, out=b.done)
            ending = True
        return ending

    def end_episodes(self) -> bool:
        """The ended episodes' results, their slots refilled with the next jobs; False once no
        slot has a job."""
        b = self.b
        if not self.all_active:
            b.done &= self.active
        for slot in np.flatnonzero(b.done):
            self.finish(int(slot))
        free = np.flatnonzero(b.job < 0)
        refill = free[: len(self.jobs) - self.next_job]
        if len(refill):
            self.start(refill)
            self.synced = False
        b.done[:] = False
        if not (b.job >= 0).any():
            return False
        self.remask()
        return True

    def finish(self, slot: int) -> None:
        """The result of the episode on `slot`, which is free after."""
        b, context = self.b, self.context
        index = self.current = int(b.job[slot])
        job = self.jobs[index]
        steps = int(b.steps[slot])
        entropy = (
            entropy_sum(context.entropy_mode, job.param_std, self.act_dim, steps, float(b.sum_log_sq[slot]))
            if job.param_std > 0
            else 0.0
        )
        stats = None
        if job.collect_obs_stats:
            observations = b.obs_buf[slot, :steps]
            # NOTE: a rollout with non-finite observations yields no statistics, so one bad episode
            # cannot poison the normaliser of the whole run.
            stats = (
                ObsStats.from_batch(observations) if np.isfinite(observations).all() else ObsStats.empty(b.s.shape[1])
            )
        total = float(b.total[slot])
        self.results[index] = RolloutResult(
            job_id=job.job_id,
            env_return=total,
            shaped_return=total - context.reward_shift * steps,
            entropy_sum=entropy,
            steps=steps,
            obs_stats=stats,
        )
        b.job[slot] = -1
