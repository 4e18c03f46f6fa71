"""Vanilla ES with antithetic sampling (paper eq. 7):

    mu <- mu + lr / (2 sigma N) * sum_i (F(mu + sigma eps_i) - F(mu - sigma eps_i)) eps_i

with each side scored as the mean return of M rollouts (Table III's M).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from meps_dist.algorithms.base import AntitheticStrategy, RolloutNeeds
from meps_dist.algorithms.common import MIN_RETURN_STD, antithetic_gradient, centered_ranks
from meps_dist.fields import doc_field, require, require_choice

SHAPINGS = ("centered_rank", "std", "none")


@dataclass(frozen=True)
class VESConfig:
    """Vanilla ES hyperparameters (paper Table III); defaults are its HalfCheetah column."""

    lr: float = doc_field(0.02, "step size lr")
    n_directions: int = doc_field(32, "N: antithetic direction pairs per iteration")
    sigma: float = doc_field(0.03, "exploration range sigma")
    n_rollouts: int = doc_field(1, "M: rollouts averaged per perturbed policy")
    fitness_shaping: str = doc_field(
        "centered_rank",
        "F in eq. 7: 'centered_rank' (Salimans et al. 2017), 'std' (returns / their std) or 'none' (raw returns)",
    )
    reward_shift: float = doc_field(0.0, "subtracted from each step's reward in training")
    normalize_obs: bool = doc_field(True, "z-score observation normalisation")

    def __post_init__(self):
        require(self.lr > 0, "lr", self.lr, "> 0")
        require(self.n_directions >= 1, "n_directions (N)", self.n_directions, "an integer >= 1")
        require(self.sigma > 0, "sigma", self.sigma, "> 0")
        require(self.n_rollouts >= 1, "n_rollouts (M)", self.n_rollouts, "an integer >= 1")
        require_choice("fitness_shaping", self.fitness_shaping, SHAPINGS)


class VES(AntitheticStrategy):
    name = "ves"

    def rollout_needs(self) -> RolloutNeeds:
        c = self.config
        return RolloutNeeds(
            sigma=c.sigma, rollouts=c.n_rollouts, reward_shift=c.reward_shift, normalize_obs=c.normalize_obs
        )

    def _update(self, iteration, candidates, fitness, valid) -> dict:
        fit_plus, fit_minus, directions = self.pairs(candidates, fitness, valid)
        if len(fit_plus) == 0:
            return {}
        both = np.concatenate([fit_plus, fit_minus])
        # NOTE: eq. 7 on raw returns (thousands on MuJoCo) with lr = 0.02 takes steps of hundreds
        # and diverges; the paper does not say how it scaled them. Centered ranks are the shaping
        # of the ES it cites ([1], Salimans et al.); 'none' keeps eq. 7 literally.
        if self.config.fitness_shaping == "centered_rank":
            both = centered_ranks(both)
        elif self.config.fitness_shaping == "std":
            both = both / max(float(np.std(both)), MIN_RETURN_STD)
        n = len(fit_plus)
        grad = antithetic_gradient(both[:n], both[n:], directions, self.config.sigma)
        self._mean = self._mean + self.config.lr * grad.reshape(self.param_shape)
        return {"grad_norm": float(np.linalg.norm(grad))}
