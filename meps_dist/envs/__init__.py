"""Small continuous-control tasks of meps-dist's own, registered with gymnasium on import.

`meps_dist/LinearTarget-v0`: the reward is -||a - W s||^2 for a fixed matrix W, so a linear
policy can reach return 0. It costs microseconds a step and makes every algorithm, the CLI and
the executors testable in seconds. `meps_dist/FixedCost-v0`: the same reward, and each step sleeps
`step_s` seconds (default 0.01; `--set env.step_s=...`), for the scale benchmark. (The tasks that
fail on purpose, for the tests of error handling, are in tests/fault_envs.py.)
"""

from __future__ import annotations

import gymnasium as gym

from meps_dist.envs.fixed_cost import FixedCostEnv  # noqa: F401
from meps_dist.envs.linear_target import LinearTargetEnv  # noqa: F401

if "meps_dist/LinearTarget-v0" not in gym.registry:
    gym.register(
        id="meps_dist/LinearTarget-v0", entry_point="meps_dist.envs.linear_target:LinearTargetEnv", max_episode_steps=50
    )
if "meps_dist/FixedCost-v0" not in gym.registry:
    gym.register(
        id="meps_dist/FixedCost-v0", entry_point="meps_dist.envs.fixed_cost:FixedCostEnv", max_episode_steps=10
    )
