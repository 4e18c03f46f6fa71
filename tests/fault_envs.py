"""Tasks that fail on purpose, for the tests of the trainer's error handling, registered on import.
Tests name them as "tests.fault_envs:meps_dist_tests/NAME-v0" (`task`): gymnasium's module:id
form, so every process that makes the task, a Ray worker too, imports this file first
(core/envs.py). It imports from the repository root (pyproject's pytest pythonpath; test_ray
puts the root on the workers' PYTHONPATH).

- NaNReward-v0 returns a NaN reward in some episodes (non-finite returns);
- RaiseInStep-v0 raises inside `step` (a task with a bug in it);
- CrashOnce-v0 ends its worker process once (a worker that dies);
- CrashOnSeed-v0 ends its worker process on some seeds, every time (a job that kills workers).
"""

from __future__ import annotations

import os

import gymnasium as gym

from meps_dist.envs.linear_target import LinearTargetEnv

MODULE = "tests.fault_envs"


def task(name: str) -> str:
    """The task id of one of these tasks, e.g. task("NaNReward") -> "tests.fault_envs:meps_dist_tests/NaNReward-v0"."""
    return f"{MODULE}:meps_dist_tests/{name}-v0"


class NaNRewardEnv(LinearTargetEnv):
    """LinearTarget whose reward is NaN at step `nan_step` of every episode reset with a seed
    divisible by `poison_every` (so some rollouts of an iteration fail and others do not)."""

    def __init__(self, nan_step: int = 3, poison_every: int = 4, **kwargs):
        super().__init__(**kwargs)
        self.nan_step = nan_step
        self.poison_every = poison_every
        self._t = 0
        self._poisoned = False

    def reset(self, *, seed=None, options=None):
        self._t = 0
        self._poisoned = seed is not None and seed % self.poison_every == 0
        return super().reset(seed=seed, options=options)

    def step(self, action):
        obs, reward, terminated, truncated, info = super().step(action)
        self._t += 1
        if self._poisoned and self._t == self.nan_step:
            reward = float("nan")
        return obs, reward, terminated, truncated, info


class RaiseInStepEnv(LinearTargetEnv):
    """LinearTarget whose `step` raises at step `raise_step`: a task with a bug in it."""

    def __init__(self, raise_step: int = 5, **kwargs):
        super().__init__(**kwargs)
        self.raise_step = raise_step
        self._t = 0

    def reset(self, *, seed=None, options=None):
        self._t = 0
        return super().reset(seed=seed, options=options)

    def step(self, action):
        self._t += 1
        if self._t == self.raise_step:
            raise FloatingPointError(f"simulated physics blow-up at step {self._t}")
        return super().step(action)


class CrashOnceEnv(LinearTargetEnv):
    """LinearTarget that ends its own process (os._exit) at its first reset if the file named by
    $MEPS_DIST_CRASH_MARKER does not exist yet, creating it: a worker that crashes once. Without
    the variable it is LinearTarget exactly."""

    def reset(self, *, seed=None, options=None):
        marker = os.environ.get("MEPS_DIST_CRASH_MARKER")
        if marker and not os.path.exists(marker):
            with open(marker, "w") as fh:
                fh.write(str(os.getpid()))
            os._exit(3)
        return super().reset(seed=seed, options=options)


class CrashOnSeedEnv(LinearTargetEnv):
    """LinearTarget that ends its own process at every reset with a seed divisible by
    `poison_every`: a job that kills any worker it runs on, beside jobs that are healthy."""

    poison_every = 4

    def reset(self, *, seed=None, options=None):
        if seed is not None and seed % self.poison_every == 0:
            os._exit(3)
        return super().reset(seed=seed, options=options)


for _name, _cls in (
    ("NaNReward", NaNRewardEnv),
    ("RaiseInStep", RaiseInStepEnv),
    ("CrashOnce", CrashOnceEnv),
    ("CrashOnSeed", CrashOnSeedEnv),
):
    if f"meps_dist_tests/{_name}-v0" not in gym.registry:
        gym.register(id=f"meps_dist_tests/{_name}-v0", entry_point=_cls, max_episode_steps=50)
