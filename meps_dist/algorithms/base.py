"""The ask/tell interface every algorithm implements, and the antithetic noise-table template.

A strategy states what its rollouts need (`rollout_needs`: sigma, the parameter std, M, the
reward shift, normalisation, the entropy reading), asks for candidates (references into the
noise table, or parameter vectors) and is told the results of their rollouts. The engine never
knows which algorithm asked. `tell` is a fixed pipeline: each candidate's rollouts averaged over
its draws (eq. 10), fitness from those, the algorithm's own `_update`, then the common metrics and
the algorithm's own (`result_metrics`).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np

from meps_dist.core.messages import Candidate, CandidateResult, RolloutResult
from meps_dist.core.noise import NoiseTable
from meps_dist.core.seeding import STREAM_ASK, generator


@dataclass(frozen=True)
class RolloutNeeds:
    """What the rollouts of a strategy's candidates need from the engine."""

    sigma: float = 0.0  # scale of the noise-table directions around mu (0: candidates carry their parameters)
    param_std: float = 0.0  # v: std of every rollout's own parameter draw around its candidate (0: deterministic)
    rollouts: int = 1  # M: rollouts (parameter draws) per candidate, averaged into its result (eq. 10)
    reward_shift: float = 0.0  # subtracted from every step's reward in training (shaped_return)
    normalize_obs: bool = True  # z-score observations with the run's running statistics
    entropy: str = "eq19"  # the entropy reading of a stochastic policy's rollouts (core/entropy.py)


def _mean(values: list[float]) -> float:
    total = 0.0
    for value in values:  # in job order
        total += value
    return total / len(values)


def average_draws(rollouts: Sequence[RolloutResult], draws: int) -> list[CandidateResult]:
    """Each candidate's `draws` rollouts (consecutive, in job order: engine/learner.py's
    expand_jobs) averaged (eq. 10: G is the mean over the M draws), their steps summed; a
    candidate with a non-finite rollout is invalid."""
    if draws < 1 or len(rollouts) % draws:
        raise ValueError(f"{len(rollouts)} rollouts are not {draws} draws for each candidate")
    out = []
    for candidate_id in range(len(rollouts) // draws):
        group = rollouts[candidate_id * draws : (candidate_id + 1) * draws]
        if draws == 1:
            r = group[0]
            out.append(CandidateResult(candidate_id, r.env_return, r.shaped_return, r.entropy_sum, r.steps, r.finite))
            continue
        out.append(
            CandidateResult(
                candidate_id=candidate_id,
                env_return=_mean([r.env_return for r in group]),
                shaped_return=_mean([r.shaped_return for r in group]),
                entropy_sum=_mean([r.entropy_sum for r in group]),
                steps=sum(r.steps for r in group),
                valid=all(r.finite for r in group),
            )
        )
    return out


class Strategy(ABC):
    """Base class: holds the mean parameters mu (the policy's, core/policy.py) and the run seed."""

    name: str = ""

    def __init__(
        self, config, param_shape: tuple[int, ...], run_seed: int, table: NoiseTable, initial: np.ndarray | None = None
    ):
        self.config = config
        self.param_shape = tuple(param_shape)
        self.run_seed = int(run_seed)
        self.table = table
        # the first mean: zeros (the linear policy), or the policy's own start (core/policy.py)
        self._mean = (
            np.zeros(self.param_shape, dtype=np.float64)
            if initial is None
            else np.array(initial, dtype=np.float64).reshape(self.param_shape)
        )
        self._dim = int(np.prod(self.param_shape))

    @property
    def mean(self) -> np.ndarray:
        return self._mean

    @property
    def dim(self) -> int:
        return self._dim

    @abstractmethod
    def rollout_needs(self) -> RolloutNeeds:
        """What this strategy's rollouts need: the one place the engine learns it."""

    def ask_rng(self, iteration: int) -> np.random.Generator:
        return generator(self.run_seed, STREAM_ASK, iteration)

    @abstractmethod
    def ask(self, iteration: int) -> list[Candidate]:
        """The candidates of `iteration`: a pure function of (run seed, iteration, state)."""

    def fitness(self, results: Sequence[CandidateResult]) -> np.ndarray:
        """What the update maximises; by default the shaped return (reward shift applied)."""
        return np.array([r.shaped_return for r in results], dtype=np.float64)

    def tell(
        self, iteration: int, candidates: Sequence[Candidate], rollouts: Sequence[RolloutResult]
    ) -> dict[str, Any]:
        """Update mu from the rollouts of `ask(iteration)`'s candidates (rollout_needs().rollouts
        a candidate, in job order); return the update's metrics."""
        results = average_draws(rollouts, self.rollout_needs().rollouts)  # eq. 10
        fitness = self.fitness(results)
        valid = np.array([r.valid for r in results], dtype=bool)
        before = self.mean.copy()
        metrics = self._update(iteration, candidates, fitness, valid)
        metrics["step_norm"] = float(np.linalg.norm(self.mean - before))
        metrics["mu_norm"] = float(np.linalg.norm(self.mean))
        metrics["fitness_mean"] = float(np.mean(fitness[valid])) if valid.any() else float("nan")
        metrics.update(self.result_metrics(results, valid, [r for r in rollouts if r.finite]))
        return metrics

    def result_metrics(
        self, results: Sequence[CandidateResult], valid: np.ndarray, rollouts: Sequence[RolloutResult]
    ) -> dict[str, Any]:
        """The algorithm's own metrics of an iteration's results (none by default)."""
        return {}

    @abstractmethod
    def _update(self, iteration: int, candidates: Sequence[Candidate], fitness: np.ndarray, valid: np.ndarray) -> dict:
        """The algorithm's own step: change mu, return its metrics."""

    def state_dict(self) -> dict[str, Any]:
        """Everything the strategy needs to continue (checkpoints); no RNG state: seeds are derived."""
        return {"mean": self._mean.copy()}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self._mean = np.array(state["mean"], dtype=np.float64).reshape(self.param_shape)


class AntitheticStrategy(Strategy):
    """N directions eps_i = table[offset_i : offset_i + d], each scored at mu + sigma eps_i and
    mu - sigma eps_i. Candidates come in pairs: 2i is the + side of direction i, 2i + 1 the - side."""

    n_directions: int = 0

    def ask(self, iteration: int) -> list[Candidate]:
        offsets = self.table.sample_offsets(self.ask_rng(iteration), self.dim, self.config.n_directions)
        return [Candidate(noise_offset=int(offset), sign=sign) for offset in offsets for sign in (+1, -1)]

    def pairs(self, candidates: Sequence[Candidate], fitness: np.ndarray, valid: np.ndarray):
        """(F+, F-, eps) of the directions whose two sides are both valid; eps is (n, d) float64."""
        offsets = np.array([c.noise_offset for c in candidates[0::2]])
        keep = valid[0::2] & valid[1::2]
        directions = (
            np.stack([self.table.get(int(o), self.dim) for o in offsets[keep]]).astype(np.float64)
            if keep.any()
            else np.zeros((0, self.dim))
        )
        return fitness[0::2][keep], fitness[1::2][keep], directions
