"""Mergeable running mean and variance for observation normalisation (ARS V2's normaliser).

Workers return one `ObsStats` per rollout (the delta); the learner merges them in job order
with Chan et al.'s parallel update, which is exact and numerically stable, so merged statistics
equal whole-batch statistics up to rounding, and the same inputs in the same order always give
the same bits.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

# NOTE: features whose std is below this are treated as constant and normalised to 0 (ARS does
# the same by dividing by infinity), instead of being blown up by a tiny std.
MIN_STD = 1e-8


@dataclass(frozen=True)
class ObsStats:
    """count, mean and sum of squared deviations (M2) of a batch of observations."""

    count: int
    mean: np.ndarray
    m2: np.ndarray

    @classmethod
    def empty(cls, dim: int) -> "ObsStats":
        return cls(0, np.zeros(dim), np.zeros(dim))

    @classmethod
    def from_batch(cls, observations: np.ndarray) -> "ObsStats":
        """Statistics of the rows of a (count, dim) array."""
        obs = np.asarray(observations, dtype=np.float64)
        if obs.ndim != 2:
            raise ValueError(f"expected a (count, dim) array, got shape {obs.shape}")
        if obs.shape[0] == 0:
            return cls.empty(obs.shape[1])
        mean = obs.mean(axis=0)
        return cls(obs.shape[0], mean, ((obs - mean) ** 2).sum(axis=0))

    @property
    def var(self) -> np.ndarray:
        return self.m2 / self.count if self.count > 0 else np.ones_like(self.mean)

    def normaliser(self, std_floor: float = MIN_STD) -> tuple[np.ndarray, np.ndarray]:
        """(mean, std) for s = (obs - mean) / std; before any data, (0, 1): the identity. A std
        below `std_floor` is raised to it, except a constant feature's (below MIN_STD), which
        is normalised to 0."""
        if self.count < 2:
            return np.zeros_like(self.mean), np.ones_like(self.mean)
        std = np.sqrt(self.var)
        constant = std < MIN_STD
        if std_floor > MIN_STD:
            std = np.maximum(std, std_floor)
        return self.mean.copy(), np.where(constant, np.inf, std)


def merge_all(start: ObsStats, deltas) -> ObsStats:
    """Merge `deltas` into `start`, in one step: the batch form of Chan's update,
    mean = sum_i n_i mean_i / n and M2 = sum_i (M2_i + n_i (mean_i - mean)^2), in the order given
    (callers pass job-id order), so the same inputs always give the same bits."""
    parts = [s for s in (start, *deltas) if s.count > 0]
    if len(parts) <= 1:
        return parts[0] if parts else start
    # NOTE: numpy reductions, not BLAS products, whose summation order may follow the thread count
    counts = np.array([s.count for s in parts], dtype=np.float64)[:, None]
    means = np.stack([s.mean for s in parts])
    count = int(sum(s.count for s in parts))
    mean = (counts * means).sum(axis=0) / count
    m2 = np.stack([s.m2 for s in parts]).sum(axis=0) + (counts * np.square(means - mean)).sum(axis=0)
    return ObsStats(count, mean, m2)
