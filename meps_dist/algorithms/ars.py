"""ARS: Augmented Random Search (Mania, Guy and Recht 2018), versions V1, V1-t, V2 and V2-t.

V1 uses raw observations, V2 z-score normalised ones; the -t versions update with the top b of
the N directions, the others with all N. The step is lr / (b * delta_R) * sum (r+ - r-) eps.
"""

from __future__ import annotations

from dataclasses import dataclass

from meps_dist.algorithms.base import AntitheticStrategy, RolloutNeeds
from meps_dist.algorithms.common import top_b_step
from meps_dist.fields import doc_field, require, require_choice, require_top_b

VARIANTS = ("V1", "V1-t", "V2", "V2-t")


@dataclass(frozen=True)
class ARSConfig:
    """ARS hyperparameters; presets hold the ARS paper's per-task values."""

    variant: str = doc_field("V2-t", "V1, V1-t (raw observations) or V2, V2-t (normalised); -t: top-b")
    lr: float = doc_field(0.02, "step size alpha of the ARS paper")
    n_directions: int = doc_field(16, "N: directions sampled per iteration")
    top_b: int = doc_field(8, "b: top directions used (must equal N for V1 and V2)")
    sigma: float = doc_field(0.03, "exploration noise nu")
    reward_shift: float = doc_field(0.0, "survival-bonus shift subtracted from each step's reward in training")

    def __post_init__(self):
        require_choice("variant", self.variant, VARIANTS)
        require(self.lr > 0, "lr", self.lr, "> 0")
        require_top_b(self.n_directions, self.top_b)
        if not self.variant.endswith("-t"):
            require(
                self.top_b == self.n_directions,
                "top_b (b)",
                self.top_b,
                f"= n_directions (N) = {self.n_directions} for {self.variant}, which uses every direction; "
                f"use variant {self.variant}-t for top-b",
            )
        require(self.sigma > 0, "sigma", self.sigma, "> 0")

    @property
    def normalize_obs(self) -> bool:
        return self.variant.startswith("V2")


class ARS(AntitheticStrategy):
    name = "ars"

    def rollout_needs(self) -> RolloutNeeds:
        c = self.config
        return RolloutNeeds(sigma=c.sigma, reward_shift=c.reward_shift, normalize_obs=c.normalize_obs)

    def _update(self, iteration, candidates, fitness, valid) -> dict:
        r_plus, r_minus, directions = self.pairs(candidates, fitness, valid)  # directions with both sides valid
        if len(r_plus) == 0:
            return {"delta_R": float("nan"), "kept_directions": 0}
        step, metrics = top_b_step(r_plus, r_minus, directions, min(self.config.top_b, len(r_plus)), self.config.lr)
        self._mean = self._mean + step.reshape(self.param_shape)
        return metrics
