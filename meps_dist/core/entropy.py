"""The entropy of MEPS's stochastic linear policy (paper eq. 14-19).

With theta ~ N(mu, v^2 I) and a = theta^T s, the action is Gaussian with covariance
v^2 (s^T s) I_n (eq. 14), so log|Sigma| = n log(v^2 s^T s). The rollout accumulates
sum_t log(s_t^T s_t); `entropy_sum` turns that into the per-rollout bonus for each reading.
"""

from __future__ import annotations

import math

import numpy as np

ENTROPY_MODES = ("eq19", "eq19_scalar", "exact")
# What is subtracted from the entropy term at every step before it enters G_e (see length_neutral).
ENTROPY_BASELINES = ("none", "iteration_mean")
# NOTE: guards log(0) when a normalised observation is exactly zero (e.g. every feature constant).
MIN_SQ_NORM = 1e-12


def gaussian_policy_entropy(v: float, s: np.ndarray, n: int, mode: str = "exact") -> np.ndarray:
    """Per-state entropy term for states `s` of shape (..., m) and n action dimensions.

    - "exact":       H = n/2 + n/2 log(2 pi) + 1/2 n log(v^2 s^T s)   (eq. 15, the differential entropy)
    - "eq19":        n log(v^2 s^T s)   (eq. 19 as written: log|v^2 I s^T s| with I of size n, constants dropped)
    - "eq19_scalar": log(v^2 s^T s)     (the reading of eq. 19 without the factor n)
    """
    sq_norm = np.maximum(np.sum(np.square(s), axis=-1), MIN_SQ_NORM)
    log_det_per_dim = math.log(v * v) + np.log(sq_norm)
    if mode == "exact":
        return 0.5 * n + 0.5 * n * math.log(2 * math.pi) + 0.5 * n * log_det_per_dim
    if mode == "eq19":
        return n * log_det_per_dim
    if mode == "eq19_scalar":
        return log_det_per_dim
    raise ValueError(f"unknown entropy mode {mode!r}; choose one of {ENTROPY_MODES}")


def entropy_sum(mode: str, v: float, n: int, steps: int, sum_log_sq_norm: float) -> float:
    """Sum over a rollout's `steps` of `gaussian_policy_entropy`, from sum_t log(s_t^T s_t) (eq. 18)."""
    if steps == 0:
        return 0.0
    log_det_sum = steps * math.log(v * v) + sum_log_sq_norm
    if mode == "exact":
        return steps * (0.5 * n + 0.5 * n * math.log(2 * math.pi)) + 0.5 * n * log_det_sum
    if mode == "eq19":
        return n * log_det_sum
    if mode == "eq19_scalar":
        return log_det_sum
    raise ValueError(f"unknown entropy mode {mode!r}; choose one of {ENTROPY_MODES}")


def per_step_mean(entropy_sums: np.ndarray, steps: np.ndarray) -> float:
    """h_bar = sum_k H_k / sum_k T_k: the entropy term per step over rollouts with entropy sums
    H_k (eq. 18) over T_k steps; 0 where no step was taken."""
    total_steps = float(np.sum(steps))
    return float(np.sum(entropy_sums)) / total_steps if total_steps > 0 else 0.0


def length_neutral(entropy_sums: np.ndarray, steps: np.ndarray, h_bar: float) -> np.ndarray:
    """H_k - h_bar * T_k: the entropy sum of each rollout less a per-step baseline h_bar.

    Beyond the paper. The eq. 19 term h(s) = c + log(s^T s) (times n for eq19) has a constant
    part c = log v^2 that is large and negative for small v, so sum_t h(s_t) is dominated by
    c * T: on a task that ends early it is a price per step alive, and the shortest episode wins.
    With h_bar the mean per-step term of the iteration's rollouts, the bonus rewards states of
    above-average entropy and penalises the others, but a step of average entropy is worth 0:
    episode length is neither rewarded nor punished, and over the batch the bonuses sum to 0
    (a zero-mean entropy reward, as Yu et al. 2022). Within one iteration h_bar is a constant,
    so the ranking of rollouts of equal length is the same with or without it.
    """
    return np.asarray(entropy_sums, dtype=np.float64) - h_bar * np.asarray(steps, dtype=np.float64)
