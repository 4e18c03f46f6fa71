"""The learner loop: ask, evaluate through the executor, tell, update the normaliser, score the
mean policy without noise. Fixed work per iteration; every step counted, evaluation included."""

from __future__ import annotations

import copy
import dataclasses
import time
from dataclasses import dataclass, field
from typing import Any, Callable, Sequence

import numpy as np

from meps_dist.algorithms import ALGORITHMS, Strategy
from meps_dist.algorithms.base import RolloutNeeds
from meps_dist.config import RunConfig
from meps_dist.core.envs import TaskInfo
from meps_dist.core.messages import NO_OFFSET, Candidate, RolloutContext, RolloutJob, RolloutResult
from meps_dist.core.noise import NoiseTable
from meps_dist.core.running_stats import ObsStats, merge_all
from meps_dist.core.seeding import eval_seed, evaluation_seed, init_seed
from meps_dist.core.threads import one_blas_thread
from meps_dist.engine.executor import Executor
from meps_dist.errors import NonFiniteReturnError

# Metrics that depend on the machine and the executor (timings, chunking), not on the run's numbers.
WALL_CLOCK_FIELDS = (
    "wall_time_s",
    "iteration_s",
    "rollout_s",
    "learner_s",
    "steps_per_s",
    "idle_fraction",
    "bytes_sent",
    "bytes_received",
)


@dataclass
class Counters:
    iteration: int = 0  # completed iterations
    timesteps: int = 0  # all environment steps, training and evaluation
    train_timesteps: int = 0
    eval_timesteps: int = 0
    episodes: int = 0
    train_episodes: int = 0
    wall_time_s: float = 0.0
    next_eval_step: int = 0  # eval_every_steps: the training steps at or past which the next evaluation is due


def expand_jobs(candidates: Sequence[Candidate], needs: RolloutNeeds) -> list[RolloutJob]:
    """One job per rollout: each candidate gets needs.rollouts consecutive job ids, each with its
    own seeds from the seed plan (so + and - draw fresh parameters and fresh resets), which the
    worker derives from (run seed, iteration, job id): RolloutJob.seeds."""
    jobs = []
    for candidate_id, candidate in enumerate(candidates):
        for _ in range(needs.rollouts):
            jobs.append(
                RolloutJob(
                    job_id=len(jobs),
                    candidate_id=candidate_id,
                    noise_offset=candidate.noise_offset,
                    sign=candidate.sign,
                    params=candidate.params,
                    param_std=needs.param_std,
                    collect_obs_stats=needs.normalize_obs,
                )
            )
    return jobs


def describe_nonfinite(iteration: int, job: RolloutJob, result: RolloutResult, run_seed: int) -> str:
    where = (
        f"direction offset {job.noise_offset}, sign {job.sign:+d}"
        if job.noise_offset != NO_OFFSET
        else ("an explicit parameter vector" if job.params is not None else "the mean policy")
    )
    env_seed, draw_seed = job.seeds(run_seed, iteration - 1)
    return (
        f"iteration {iteration}: job {job.job_id} ({where}, env seed {env_seed}, draw seed {draw_seed}) "
        f"returned env_return={result.env_return}, entropy_sum={result.entropy_sum} after {result.steps} steps"
    )


def eval_jobs(run_seed: int, episodes: int, first_job_id: int = 0, iteration: int | None = None) -> list[RolloutJob]:
    """Episodes of the mean policy without noise: from the run's fixed evaluation seeds, or with
    `iteration`, from the seeds of the evaluation of the mean that iteration starts from
    (eval_seeds = "per_evaluation")."""
    return [
        RolloutJob(
            job_id=first_job_id + k,
            candidate_id=-1,
            noise_offset=NO_OFFSET,
            sign=0,
            params=None,
            param_std=0.0,
            draw_seed=0,
            env_seed=eval_seed(run_seed, k) if iteration is None else evaluation_seed(run_seed, iteration, k),
            collect_obs_stats=False,
        )
        for k in range(episodes)
    ]


@dataclass
class Learner:
    """Owns the strategy, the normaliser statistics and the counters of one run."""

    run: RunConfig
    algo_config: Any
    task: TaskInfo
    executor: Executor
    table: NoiseTable
    strategy: Strategy = field(init=False)
    obs_stats: ObsStats = field(init=False)
    counters: Counters = field(init=False)

    def __post_init__(self):
        strategy_cls = ALGORITHMS[self.run.algo][1]
        self.policy = self.run.policy_shape(self.task.obs_dim, self.task.act_dim)
        self.strategy = strategy_cls(
            self.algo_config,
            self.policy.param_shape,
            self.run.seed,
            self.table,
            None if self.policy.linear else self.policy.initial(init_seed(self.run.seed)),
        )
        self.obs_stats = ObsStats.empty(self.task.obs_dim)
        self.counters = Counters()

    # --- what the loop and the outside world read -------------------------------------------
    def normaliser(self) -> tuple[np.ndarray, np.ndarray]:
        """The frozen (mean, std) of the current iteration; identity where the algorithm does not normalise."""
        if not self.strategy.rollout_needs().normalize_obs:
            return np.zeros(self.task.obs_dim), np.ones(self.task.obs_dim)
        return self.obs_stats.normaliser(self.run.obs_std_floor)

    def done(self) -> bool:
        return self.run.budget_spent(dataclasses.asdict(self.counters))

    def _scoring(self, iteration: int) -> bool:
        """Whether this iteration scores the mean it starts from (eval_every, or eval_every_steps)."""
        if self.run.eval_every_steps is None:
            return iteration % self.run.eval_every == 0
        return self.counters.train_timesteps >= self.counters.next_eval_step

    def context(self, needs: RolloutNeeds) -> RolloutContext:
        """What every job of the current iteration shares: mu, the frozen normaliser, the seeds' keys."""
        obs_mean, obs_std = self.normaliser()
        return RolloutContext(
            iteration=self.counters.iteration,
            mu=self.strategy.mean.copy(),
            sigma=needs.sigma,
            obs_mean=obs_mean,
            obs_std=obs_std,
            reward_shift=needs.reward_shift,
            entropy_mode=needs.entropy,
            clip_actions=self.run.clip_actions,
            run_seed=self.run.seed,
            policy=None if self.policy.linear else self.policy,
        )

    # --- one iteration ------------------------------------------------------------------------
    def step(self) -> dict[str, Any]:
        """Run one iteration and return its metrics row. An iteration is applied whole or not at
        all: if anything raises (a lost cluster during the evaluation, a NaN, Ctrl-C), the
        strategy, the normaliser and the counters are put back as they were before it."""
        snapshot = (copy.deepcopy(self.strategy.state_dict()), self.obs_stats, dataclasses.replace(self.counters))
        try:
            with one_blas_thread():  # a seed's numbers in any process (core/threads.py)
                return self._step()
        except BaseException:
            strategy_state, self.obs_stats, self.counters = snapshot
            self.strategy.load_state_dict(strategy_state)
            raise

    def _step(self) -> dict[str, Any]:
        t_start = time.perf_counter()
        executor, strategy, iteration = self.executor, self.strategy, self.counters.iteration
        io0 = (executor.bytes_sent, executor.bytes_received, executor.busy_s)
        needs = strategy.rollout_needs()
        candidates = strategy.ask(iteration)
        jobs = expand_jobs(candidates, needs)
        # NOTE: the mean this iteration starts from is scored in the same executor call as the
        # training rollouts (they share mu and the normaliser), so no worker idles through a
        # separate evaluation call. The final mean is scored by final_evaluation().
        scoring = self._scoring(iteration)
        eval_jobs = self._eval_jobs(self.run.eval_episodes, first_job_id=len(jobs)) if scoring else []
        context = self.context(needs)
        t_ask = time.perf_counter()
        all_results = executor.evaluate(context, jobs + eval_jobs)
        t_rollouts = time.perf_counter()
        if [r.job_id for r in all_results] != [j.job_id for j in jobs + eval_jobs]:
            raise RuntimeError(f"iteration {iteration}: the executor returned results for the wrong jobs")
        results, eval_results = all_results[: len(jobs)], all_results[len(jobs) :]
        bad = self._check_finite(iteration, jobs, results)
        finite = [r for r in results if r.finite]
        tell_metrics = strategy.tell(iteration, candidates, results)
        if needs.normalize_obs:
            self.obs_stats = merge_all(self.obs_stats, (r.obs_stats for r in finite if r.obs_stats is not None))
        self._count(results, eval_results, scoring)
        t_end = time.perf_counter()
        row = self._row(finite, results, eval_results, len(bad))
        row.update(tell_metrics)
        row.update(self._timing(t_start, t_ask, t_rollouts, t_end, io0, results, eval_results))
        return row

    def _check_finite(self, iteration: int, jobs, results) -> list:
        """The (job, result) pairs with a non-finite number; NonFiniteReturnError under nan_policy = stop."""
        bad = [(job, result) for job, result in zip(jobs, results) if not result.finite]
        if bad and self.run.nan_policy == "stop":
            raise NonFiniteReturnError(
                f"{describe_nonfinite(iteration + 1, *bad[0], self.run.seed)}"
                + (f" (and {len(bad) - 1} more jobs)" if len(bad) > 1 else "")
                + ". The iteration was not applied: mu is as after the previous iteration. "
                "Check the task, or drop such directions and go on with --set nan_policy=skip "
                "(meps-dist train --resume LOGDIR --set nan_policy=skip continues this run)."
            )
        return bad

    def _count(self, results, eval_results, scored: bool) -> None:
        train_steps = sum(r.steps for r in results)
        eval_steps = int(sum(r.steps for r in eval_results))
        c = self.counters
        if scored and self.run.eval_every_steps is not None:  # due again at the next multiple past this one
            c.next_eval_step = (c.train_timesteps // self.run.eval_every_steps + 1) * self.run.eval_every_steps
        c.train_timesteps += train_steps
        c.train_episodes += len(results)
        c.iteration += 1
        c.timesteps += train_steps + eval_steps
        c.eval_timesteps += eval_steps
        c.episodes += len(results) + len(eval_results)

    def _row(self, finite, results, eval_results, n_bad: int) -> dict[str, Any]:
        """The iteration's metrics row: counters, the evaluation, the training returns."""
        c = self.counters
        eval_returns = [r.env_return for r in eval_results]
        eval_lengths = [r.steps for r in eval_results]
        train_returns = np.array([r.env_return for r in finite]) if finite else np.array([np.nan])
        return {
            "iteration": c.iteration,
            "timesteps": c.timesteps,
            "train_timesteps": c.train_timesteps,
            "eval_timesteps": c.eval_timesteps,
            "episodes": c.episodes,
            "train_episodes": c.train_episodes,
            "eval_return": float(np.mean(eval_returns)) if eval_returns else None,
            "eval_return_std": float(np.std(eval_returns)) if eval_returns else None,
            "eval_episode_length": float(np.mean(eval_lengths)) if eval_lengths else None,
            "train_return_mean": float(np.mean(train_returns)),
            "train_return_max": float(np.max(train_returns)),
            "train_return_min": float(np.min(train_returns)),
            "train_return_std": float(np.std(train_returns)),
            "train_episode_length": float(np.mean([r.steps for r in results])),
            "n_nonfinite": n_bad,
        }

    def _timing(self, t_start, t_ask, t_rollouts, t_end, io0, results, eval_results) -> dict[str, Any]:
        """WALL_CLOCK_FIELDS of the iteration."""
        executor = self.executor
        sent0, received0, busy0 = io0
        iteration_s = t_end - t_start
        self.counters.wall_time_s += iteration_s
        steps = sum(r.steps for r in results) + int(sum(r.steps for r in eval_results))
        return {
            "wall_time_s": self.counters.wall_time_s,
            "iteration_s": iteration_s,
            "rollout_s": t_rollouts - t_ask,
            "learner_s": (t_ask - t_start) + (t_end - t_rollouts),
            "steps_per_s": steps / iteration_s if iteration_s > 0 else None,
            # the share of worker time spent waiting while the rollouts of this iteration ran
            # (workers as the executor counts them at the end: clamped where workers came or went)
            "idle_fraction": min(
                1.0, max(0.0, 1.0 - (executor.busy_s - busy0) / (max(executor.workers, 1) * (t_rollouts - t_ask)))
            )
            if t_rollouts > t_ask
            else None,
            "bytes_sent": executor.bytes_sent - sent0,
            "bytes_received": executor.bytes_received - received0,
        }

    def _eval_jobs(self, episodes: int, first_job_id: int = 0) -> list[RolloutJob]:
        """The evaluation of the mean the current iteration starts from, on the run's eval_seeds."""
        iteration = self.counters.iteration if self.run.eval_seeds == "per_evaluation" else None
        return eval_jobs(self.run.seed, episodes, first_job_id, iteration)

    def evaluate(self, episodes: int) -> tuple[list[float], list[int]]:
        """Score mu without parameter noise on the run's evaluation seeds (environment return only)."""
        needs = self.strategy.rollout_needs()
        context = self.context(RolloutNeeds(normalize_obs=needs.normalize_obs, entropy=needs.entropy))  # mu itself
        with one_blas_thread():
            results = self.executor.evaluate(context, self._eval_jobs(episodes))
        return [r.env_return for r in results], [r.steps for r in results]

    def final_evaluation(self) -> dict[str, Any]:
        """Score the mean the run ends with (what policy_final.npz holds) on the first
        final_eval_episodes evaluation seeds (under eval_seeds = "per_evaluation", those of the
        iteration after the last, which no row has scored). Its steps are not in the counters: a run extended
        later has the same rows as one that ran longer from the start."""
        returns, lengths = self.evaluate(self.run.final_eval_episodes)
        c = self.counters
        return {
            "iteration": c.iteration,
            "timesteps": c.timesteps,
            "episodes": c.episodes,
            "eval_return": float(np.mean(returns)),
            "eval_return_std": float(np.std(returns)),
            "eval_episode_length": float(np.mean(lengths)),
            "eval_returns": [float(r) for r in returns],
            "eval_lengths": [int(n) for n in lengths],
            "eval_timesteps": int(sum(lengths)),
        }

    def train(
        self,
        on_metrics: Callable[[dict[str, Any]], None] | None = None,
        should_stop: Callable[[], bool] | None = None,
    ) -> dict[str, Any] | None:
        """Iterate until the budget is spent or `should_stop()` says so (checked between
        iterations, so an iteration is applied whole or not at all); `on_metrics` gets each row."""
        row = None
        while not self.done() and not (should_stop is not None and should_stop()):
            row = self.step()
            if on_metrics is not None:
                on_metrics(row)
        return row
