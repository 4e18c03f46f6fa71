"""`GymSims`: one gymnasium environment per slot, the reference every task can use."""

from __future__ import annotations

from time import perf_counter
from typing import Callable

import gymnasium as gym
import numpy as np

from meps_dist.core.sims.base import GYM_MAX_SLOTS, SimStepError, Sims


class GymSims(Sims):
    """One gymnasium environment per slot (made on first use), stepped through gymnasium."""

    backend = "gymnasium"

    def __init__(self, make: Callable[[], gym.Env], capacity: int = GYM_MAX_SLOTS, first: gym.Env | None = None):
        self._make = make
        self.envs = [first if first is not None else make()]
        env = self.envs[0]
        self.capacity = capacity
        self.obs_dim = int(env.observation_space.shape[0])
        self.act_dim = int(env.action_space.shape[0])
        self.act_low = np.asarray(env.action_space.low, dtype=np.float64)
        self.act_high = np.asarray(env.action_space.high, dtype=np.float64)
        self.max_episode_steps = env.spec.max_episode_steps if env.spec is not None else None
        self.time_limit = None  # the environments' own TimeLimit truncates
        self._init_buffers()

    def state(self, slot):
        data = getattr(self.envs[slot].unwrapped, "data", None)
        return (data.qpos.copy(), data.qvel.copy()) if data is not None and hasattr(data, "qpos") else None

    def _env(self, slot: int) -> gym.Env:
        while len(self.envs) <= slot:
            self.envs.append(self._make())
        return self.envs[slot]

    def reset(self, slots, seeds):
        for slot, seed in zip(slots, seeds):
            obs, _ = self._env(int(slot)).reset(seed=int(seed))
            self.obs[slot] = obs
            self.terminated[slot] = self.truncated[slot] = False

    def step(self, rows, actions):
        for slot in range(rows.start, rows.stop) if isinstance(rows, slice) else rows:
            try:
                t0 = perf_counter()
                obs, reward, terminated, truncated, _ = self.envs[slot].step(actions[slot].copy())
                self.physics_s += perf_counter() - t0
            except Exception as exc:  # noqa: BLE001 - the engine reports it with the slot's job
                raise SimStepError(int(slot), f"{type(exc).__name__}: {exc}") from exc
            self.obs[slot] = obs
            self.reward[slot] = reward
            self.terminated[slot] = terminated
            self.truncated[slot] = truncated

    def close(self):
        for env in self.envs:
            env.close()
