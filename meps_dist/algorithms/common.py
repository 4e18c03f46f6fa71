"""Pure math shared by the update rules: arrays in, arrays out."""

from __future__ import annotations

import numpy as np

# NOTE: when every kept return is equal (e.g. Swimmer's first iterations) the numerator of the
# ARS/MEPS step is 0 as well; dividing by this floor instead of 0 gives a zero step, not NaN.
MIN_RETURN_STD = 1e-8


def centered_ranks(values: np.ndarray) -> np.ndarray:
    """Ranks mapped linearly onto [-0.5, 0.5] (Salimans et al. 2017's fitness shaping).
    Ties are broken by position, so the result is deterministic."""
    values = np.asarray(values)
    ranks = np.empty(values.size, dtype=np.float64)
    ranks[np.argsort(values, kind="stable")] = np.arange(values.size, dtype=np.float64)
    if values.size > 1:
        ranks = ranks / (values.size - 1) - 0.5
    else:
        ranks[:] = 0.0
    return ranks.reshape(values.shape)


def top_directions(fit_plus: np.ndarray, fit_minus: np.ndarray, b: int) -> np.ndarray:
    """Indices of the b directions with the largest max(F+, F-) (ARS; MEPS Algorithm 1 line 11),
    best first; ties go to the lower index."""
    best = np.maximum(fit_plus, fit_minus)
    return np.argsort(-best, kind="stable")[:b]


def top_b_step(
    fit_plus: np.ndarray,
    fit_minus: np.ndarray,
    directions: np.ndarray,
    b: int,
    lr: float,
    sigma_divisor: float = 1.0,
    fixed_delta_r: float | None = None,
) -> tuple[np.ndarray, dict]:
    """The ARS update of mu (V1-t/V2-t step 7; V1/V2 with b = N), and MEPS's (Algorithm 1 lines
    11-12 on G_e):

        step = lr / (b * sigma_divisor * delta_R) * sum_{l <= b} (F+_(l) - F-_(l)) eps_(l)

    over the b best directions by max(F+, F-), delta_R the std of their 2b returns (or
    `fixed_delta_r` in its place); sigma_divisor is 1 for ARS, sigma for Algorithm 1 as printed.
    `directions` has one row per direction (N, d).
    """
    keep = top_directions(fit_plus, fit_minus, b)
    kept = np.concatenate([fit_plus[keep], fit_minus[keep]])
    delta_r = float(np.std(kept))
    scale = fixed_delta_r if fixed_delta_r is not None else max(delta_r, MIN_RETURN_STD)
    step = (lr / (len(keep) * sigma_divisor * scale)) * ((fit_plus[keep] - fit_minus[keep]) @ directions[keep])
    return step, {"delta_R": delta_r, "kept_directions": int(len(keep))}


def antithetic_gradient(
    fit_plus: np.ndarray, fit_minus: np.ndarray, directions: np.ndarray, sigma: float
) -> np.ndarray:
    """Vanilla ES with antithetic sampling (paper eq. 7):
    grad = 1 / (2 sigma N) * sum_i (F+_i - F-_i) eps_i."""
    n = len(fit_plus)
    return ((fit_plus - fit_minus) @ directions) / (2.0 * sigma * n)
