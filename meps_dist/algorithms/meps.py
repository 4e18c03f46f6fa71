"""MEPS: Maximum Entropy Evolution Policy Search (the paper's Algorithm 1).

theta ~ N(mu, v^2 I). For each of N antithetic directions eps_i, the two stochastic policies
mu +/- sigma eps_i are each scored by M rollouts, every rollout with its own parameter draw
(eq. 10), with the entropy-regularised return G_e of eq. 19. The top b directions by
max(G_e+, G_e-) update mu.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from meps_dist.algorithms.base import AntitheticStrategy, RolloutNeeds
from meps_dist.algorithms.common import top_b_step
from meps_dist.fields import doc_field, require, require_choice, require_top_b
from meps_dist.core.entropy import ENTROPY_BASELINES, ENTROPY_MODES, length_neutral, per_step_mean


@dataclass(frozen=True)
class MEPSConfig:
    """MEPS hyperparameters (paper Table II); defaults are Table II's HalfCheetah column, with eq. 19
    read as the `paper` preset reads it (the scalar term, length-neutral; docs/algorithm.md)."""

    lr: float = doc_field(0.02, "step size lr")
    n_directions: int = doc_field(16, "N: directions sampled per iteration")
    top_b: int = doc_field(8, "b: top-performing directions used in the update (b <= N)")
    sigma: float = doc_field(0.03, "exploration range sigma of the directions")
    alpha: float = doc_field(0.1, "temperature alpha of the entropy bonus")
    n_draws: int = doc_field(1, "M: parameter draws (one rollout each) per stochastic policy")
    policy_std: float = doc_field(0.01, "v: std of the policy parameters, theta ~ N(mu, v^2 I)")
    step_scale: str = doc_field(
        "ars",
        "'ars': lr / (b * delta_R) as ARS; 'paper': lr / (b * sigma * delta_R) as Algorithm 1 line 12; "
        "'fixed': lr / (b * fixed_delta_R), a constant in place of delta_R (the authors' code: 100)",
    )
    fixed_delta_R: float = doc_field(100.0, "the constant that replaces delta_R when step_scale = 'fixed'")
    entropy: str = doc_field(
        "eq19_scalar",
        "entropy term: 'eq19' n*log(v^2 s's) as written; 'eq19_scalar' log(v^2 s's) (the authors' code); 'exact' eq. "
        "15 (s: the last layer's input, h's + 1 for an MLP with biases: docs/algorithm.md)",
    )
    entropy_baseline: str = doc_field(
        "iteration_mean",
        "'none': the entropy term as read; 'iteration_mean': less its mean per step over the iteration's "
        "training rollouts, so that episode length is neither rewarded nor punished (beyond the paper)",
    )
    reward_shift: float = doc_field(0.0, "subtracted from each step's reward in training (ARS's shift)")
    normalize_obs: bool = doc_field(True, "z-score observation normalisation (paper IV-B.1)")

    def __post_init__(self):
        require(self.lr > 0, "lr", self.lr, "> 0")
        require_top_b(self.n_directions, self.top_b)
        require(self.sigma > 0, "sigma", self.sigma, "> 0")
        require(self.alpha >= 0, "alpha", self.alpha, ">= 0")
        require(self.n_draws >= 1, "n_draws (M)", self.n_draws, "an integer >= 1")
        require(self.policy_std >= 0, "policy_std (v)", self.policy_std, ">= 0")
        require(
            self.alpha == 0 or self.policy_std > 0,
            "policy_std (v)",
            self.policy_std,
            "> 0 when alpha > 0: a deterministic policy (v = 0) has entropy -inf",
        )
        require_choice("step_scale", self.step_scale, ("ars", "paper", "fixed"))
        require(self.fixed_delta_R > 0, "fixed_delta_R", self.fixed_delta_R, "> 0")
        require_choice("entropy", self.entropy, ENTROPY_MODES)
        require_choice("entropy_baseline", self.entropy_baseline, ENTROPY_BASELINES)


class MEPS(AntitheticStrategy):
    """Algorithm 1. The engine runs lines 5-8 (the 2N stochastic policies mu +/- sigma eps_i, M
    rollouts each, every rollout with its own draw theta ~ N(mu +/- sigma eps_i, v^2 I)) as
    `rollout_needs` says; `fitness` and `_update` are lines 9-12."""

    name = "meps"

    def rollout_needs(self) -> RolloutNeeds:
        c = self.config
        return RolloutNeeds(
            sigma=c.sigma,
            param_std=c.policy_std,
            rollouts=c.n_draws,
            reward_shift=c.reward_shift,
            normalize_obs=c.normalize_obs,
            entropy=c.entropy,
        )

    def fitness(self, results) -> np.ndarray:
        """Line 9, G_e (eq. 19) of each stochastic policy, its M draws' rollouts averaged as eq. 10
        (Strategy.tell: average_draws): sum_t r_t + alpha * sum_t H(s_t), the entropy sum less
        h_bar per step where entropy_baseline = 'iteration_mean'."""
        shaped = np.array([r.shaped_return for r in results], dtype=np.float64)  # sum_t r_t (reward shift applied)
        entropy, steps = self._entropy_per_rollout(results)  # sum_t H(s_t) (eq. 18), steps per draw
        if self.config.entropy_baseline == "iteration_mean":
            valid = np.array([r.valid for r in results], dtype=bool)
            entropy = length_neutral(entropy, steps, per_step_mean(entropy[valid], steps[valid]))
        return shaped + self.config.alpha * entropy

    def _update(self, iteration, candidates, fitness, valid) -> dict:
        """Lines 10-12: the b best directions by max(G_e+, G_e-), their returns' std delta_R, the step."""
        g_plus, g_minus, eps = self.pairs(candidates, fitness, valid)  # directions with both sides valid
        if len(g_plus) == 0:
            return {"delta_R": float("nan"), "kept_directions": 0}
        c = self.config
        # NOTE: Algorithm 1 divides by b * sigma * delta_R ('paper'); ARS by b * delta_R ('ars', the
        # default: with lr = 0.02 and sigma = 0.03 the paper's step is 33x larger and diverged here:
        # docs/algorithm.md); the authors' code by b * 100 ('fixed').
        step, metrics = top_b_step(
            g_plus,
            g_minus,
            eps,
            min(c.top_b, len(g_plus)),
            c.lr,
            sigma_divisor=c.sigma if c.step_scale == "paper" else 1.0,
            fixed_delta_r=c.fixed_delta_R if c.step_scale == "fixed" else None,
        )
        self._mean = self._mean + step.reshape(self.param_shape)
        return metrics

    def _entropy_per_rollout(self, results) -> tuple[np.ndarray, np.ndarray]:
        """(entropy sum, steps) per rollout of each candidate: its entropy_sum is the mean of its
        M draws, its steps their total."""
        entropy = np.array([r.entropy_sum for r in results], dtype=np.float64)
        steps = np.array([r.steps for r in results], dtype=np.float64) / self.config.n_draws
        return entropy, steps

    def result_metrics(self, results, valid, rollouts) -> dict:
        """The entropy sum per rollout and its bonus (over the finite rollouts); h_bar, the entropy
        term per step over the iteration's valid candidates, and alpha times it."""
        entropy, steps = self._entropy_per_rollout(results)
        h_bar = per_step_mean(entropy[valid], steps[valid]) if valid.any() else float("nan")
        sums = np.array([r.entropy_sum for r in rollouts]) if len(rollouts) else np.array([np.nan])
        return {
            "entropy_sum_mean": float(np.mean(sums)),
            "entropy_bonus_mean": float(self.config.alpha * np.mean(sums)),
            "entropy_per_step": h_bar,
            "entropy_bonus_per_step": self.config.alpha * h_bar,
        }
