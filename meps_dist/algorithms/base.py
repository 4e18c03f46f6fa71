"""The ask/tell interface every algorithm implements, and the antithetic noise-table template.

A strategy asks for candidates (references into the noise table, or parameter vectors) and is
told their results. The engine never knows which algorithm asked. `tell` is a fixed pipeline:
fitness from the results, the algorithm's own `_update`, then the common metrics.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from typing import Any, Sequence

import numpy as np

from meps_dist.algorithms.common import top_b_step
from meps_dist.core.messages import Candidate, CandidateResult
from meps_dist.core.noise import NoiseTable
from meps_dist.core.seeding import STREAM_ASK, generator


class Strategy(ABC):
    """Base class: holds the mean parameters mu (obs_dim x act_dim) and the run seed."""

    name: str = ""

    def __init__(self, config, param_shape: tuple[int, int], run_seed: int, table: NoiseTable):
        self.config = config
        self.param_shape = tuple(param_shape)
        self.run_seed = int(run_seed)
        self.table = table
        self._mean = np.zeros(self.param_shape, dtype=np.float64)
        self._dim = int(np.prod(self.param_shape))

    # What the engine needs to build a rollout context.
    @property
    def mean(self) -> np.ndarray:
        return self._mean

    @property
    def dim(self) -> int:
        return self._dim

    @property
    def sigma(self) -> float:
        return float(getattr(self.config, "sigma", 0.0))

    @property
    def normalize_obs(self) -> bool:
        return bool(getattr(self.config, "normalize_obs", True))

    @property
    def reward_shift(self) -> float:
        return float(getattr(self.config, "reward_shift", 0.0))

    @property
    def entropy_mode(self) -> str:
        return "eq19"

    def ask_rng(self, iteration: int) -> np.random.Generator:
        return generator(self.run_seed, STREAM_ASK, iteration)

    @abstractmethod
    def ask(self, iteration: int) -> list[Candidate]:
        """The candidates of `iteration`: a pure function of (run seed, iteration, state)."""

    def fitness(self, results: Sequence[CandidateResult]) -> np.ndarray:
        """What the update maximises; by default the shaped return (reward shift applied)."""
        return np.array([r.shaped_return for r in results], dtype=np.float64)

    def tell(self, iteration: int, candidates: Sequence[Candidate], results: Sequence[CandidateResult]) -> dict[str, Any]:
        """Update mu from the results of `ask(iteration)`; return the update's metrics."""
        fitness = self.fitness(results)
        valid = np.array([r.valid for r in results], dtype=bool)
        before = self.mean.copy()
        metrics = self._update(iteration, candidates, fitness, valid)
        metrics["step_norm"] = float(np.linalg.norm(self.mean - before))
        metrics["mu_norm"] = float(np.linalg.norm(self.mean))
        metrics["fitness_mean"] = float(np.mean(fitness[valid])) if valid.any() else float("nan")
        metrics.update(self.result_metrics(results, valid))
        return metrics

    def result_metrics(self, results: Sequence[CandidateResult], valid: np.ndarray) -> dict[str, Any]:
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

    def candidate(self, offset: int, sign: int) -> Candidate:
        return Candidate(noise_offset=int(offset), sign=sign)

    def ask(self, iteration: int) -> list[Candidate]:
        offsets = self.table.sample_offsets(self.ask_rng(iteration), self.dim, self.config.n_directions)
        return [self.candidate(offset, sign) for offset in offsets for sign in (+1, -1)]

    def pairs(self, candidates: Sequence[Candidate], fitness: np.ndarray, valid: np.ndarray):
        """(F+, F-, eps) of the directions whose two sides are both valid; eps is (n, d) float64."""
        offsets = np.array([c.noise_offset for c in candidates[0::2]])
        keep = valid[0::2] & valid[1::2]
        directions = np.stack([self.table.get(int(o), self.dim) for o in offsets[keep]]).astype(np.float64) if keep.any() else np.zeros((0, self.dim))
        return fitness[0::2][keep], fitness[1::2][keep], directions

    def top_b_update(
        self, candidates, fitness: np.ndarray, valid: np.ndarray, sigma_divisor: float = 1.0, fixed_delta_r: float | None = None
    ) -> dict:
        """mu += top_b_step(...) over the valid directions (ARS, and MEPS on G_e)."""
        fit_plus, fit_minus, directions = self.pairs(candidates, fitness, valid)
        if len(fit_plus) == 0:
            return {"delta_R": float("nan"), "kept_directions": 0}
        b = min(self.config.top_b, len(fit_plus))
        step, metrics = top_b_step(fit_plus, fit_minus, directions, b, self.config.lr, sigma_divisor, fixed_delta_r)
        self._mean = self._mean + step.reshape(self.param_shape)
        return metrics
