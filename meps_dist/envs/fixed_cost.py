"""A task of fixed, known cost per step, for the scale benchmark (experiments/engineering/bench_scale.py)."""

from __future__ import annotations

import time

import gymnasium as gym
import numpy as np


class FixedCostEnv(gym.Env):
    """LinearTarget's reward, and each step sleeps `step_s` seconds: a simulator whose cost is
    known and takes no CPU, so that many workers on a few cores behave as if each had its own
    core, and what is left to measure is the learner's and the driver's own time."""

    def __init__(self, step_s: float = 0.01, obs_dim: int = 4, act_dim: int = 2):
        if not step_s >= 0:
            raise ValueError(f"step_s must be >= 0 seconds, got {step_s}")
        rng = np.random.Generator(np.random.PCG64(2024))
        self.step_s = float(step_s)
        self.target = rng.uniform(-0.5, 0.5, size=(obs_dim, act_dim))
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, shape=(obs_dim,), dtype=np.float64)
        self.action_space = gym.spaces.Box(-5.0, 5.0, shape=(act_dim,), dtype=np.float64)
        self._obs = np.zeros(obs_dim)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self._obs = self.np_random.standard_normal(self._obs.shape)
        return self._obs.copy(), {}

    def step(self, action):
        time.sleep(self.step_s)
        error = np.asarray(action) - self._obs @ self.target
        self._obs = self.np_random.standard_normal(self._obs.shape)
        return self._obs.copy(), -float(error @ error), False, False, {}
