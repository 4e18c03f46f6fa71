"""A cheap task for tests and smoke runs (see meps_dist.envs)."""

from __future__ import annotations

import gymnasium as gym
import numpy as np


class LinearTargetEnv(gym.Env):
    """Observation s ~ N(c, I) each step; reward -||a - W s||^2; never terminates."""

    def __init__(self, obs_dim: int = 4, act_dim: int = 2):
        rng = np.random.Generator(np.random.PCG64(2024))
        self.target = rng.uniform(-0.5, 0.5, size=(obs_dim, act_dim))
        self.centre = rng.uniform(-1.0, 1.0, size=obs_dim)
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, shape=(obs_dim,), dtype=np.float64)
        self.action_space = gym.spaces.Box(-5.0, 5.0, shape=(act_dim,), dtype=np.float64)
        self._obs = np.zeros(obs_dim)

    def _draw(self) -> np.ndarray:
        self._obs = self.centre + self.np_random.standard_normal(self.centre.shape)
        return self._obs.copy()

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        return self._draw(), {}

    def step(self, action):
        error = np.asarray(action) - self._obs @ self.target
        reward = -float(error @ error)
        return self._draw(), reward, False, False, {}
