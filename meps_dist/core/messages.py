"""What crosses between the learner and the workers: frozen data, reassembled by job id.

A training job names its parameters by reference (a noise-table offset and a sign, around the
iteration's mu) plus two seeds; only CMA-ES sends explicit parameter vectors. A result is a few
scalars and the observation-statistics delta of the rollout.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from meps_dist.core.policy import PolicyShape
from meps_dist.core.running_stats import ObsStats
from meps_dist.core.seeding import rollout_seeds

NO_OFFSET = -1


@dataclass(frozen=True)
class Candidate:
    """One policy distribution a strategy wants scored, as M rollouts (the strategy's RolloutNeeds).

    theta = base + param_std * xi, xi ~ N(0, I) drawn afresh for every rollout, where base is
    `params` if given (CMA-ES), else mu + sign * sigma * table[noise_offset : noise_offset + d].
    """

    noise_offset: int = NO_OFFSET
    sign: int = 0
    params: np.ndarray | None = None


@dataclass(frozen=True)
class RolloutJob:
    """One rollout of one parameter draw of a candidate.

    A training job leaves its seeds out: the worker derives them from (run seed, iteration,
    job id) with the seed plan (`seeds`), which costs the learner nothing per job."""

    job_id: int
    candidate_id: int
    noise_offset: int
    sign: int
    params: np.ndarray | None
    param_std: float
    draw_seed: int | None = None
    env_seed: int | None = None
    collect_obs_stats: bool = True

    def seeds(self, run_seed: int, iteration: int) -> tuple[int, int]:
        """(env_seed, draw_seed): the job's own, else rollout_seeds(run_seed, iteration, job_id)."""
        if self.env_seed is not None and self.draw_seed is not None:
            return self.env_seed, self.draw_seed
        return rollout_seeds(run_seed, iteration, self.job_id)


@dataclass(frozen=True)
class RolloutContext:
    """What every job of one executor call shares: sent per chunk or put once per call, not per job."""

    iteration: int
    mu: np.ndarray  # the policy's parameters: (obs_dim, act_dim) for the linear policy, else flat; float64
    sigma: float  # the noise-table perturbation scale
    obs_mean: np.ndarray
    obs_std: np.ndarray
    reward_shift: float = 0.0  # subtracted from every step's reward in shaped_return (ARS)
    entropy_mode: str = "eq19"
    clip_actions: bool = True
    run_seed: int = 0  # for the seeds of jobs that leave theirs out
    policy: PolicyShape | None = None  # None: the linear policy of mu's shape


@dataclass(frozen=True)
class RolloutResult:
    """The scalars of one rollout; `entropy_sum` is 0 for a deterministic policy."""

    job_id: int
    env_return: float  # the task's own return, the number to report
    shaped_return: float  # env_return - reward_shift * steps, what training ranks
    entropy_sum: float  # sum over steps of the entropy term (eq. 18/19 without alpha)
    steps: int
    obs_stats: ObsStats | None  # None where the job did not collect statistics

    @property
    def finite(self) -> bool:
        return math.isfinite(self.env_return) and math.isfinite(self.shaped_return) and math.isfinite(self.entropy_sum)


@dataclass(frozen=True)
class CandidateResult:
    """A candidate's rollouts averaged over its draws (eq. 10: G is the mean over the M draws)."""

    candidate_id: int
    env_return: float
    shaped_return: float
    entropy_sum: float
    steps: int  # total over the draws
    valid: bool = True  # False where a rollout was non-finite and the run skips such candidates
