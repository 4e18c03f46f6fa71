"""What the rollout engine sees of a task's simulations: `Sims`, and the slot counts."""

from __future__ import annotations

import numpy as np

# Slots per worker: enough that numpy's per-call cost is shared by many simulations, few enough
# that a worker's buffers stay in cache-sized memory.
MAX_SLOTS = 64
GYM_MAX_SLOTS = 8


class SimStepError(Exception):
    """An exception inside one slot's simulation; `slot` names it, `__cause__` is the original."""

    def __init__(self, slot: int, message: str):
        super().__init__(message)
        self.slot = slot


class Sims:
    capacity: int
    obs_dim: int
    act_dim: int
    act_low: np.ndarray
    act_high: np.ndarray
    max_episode_steps: int | None  # the task's time limit
    time_limit: int | None  # the limit the engine applies (None: the environment truncates itself)
    can_terminate: bool = True  # False where episodes end only at the time limit
    backend: str
    obs: np.ndarray  # (capacity, obs_dim)
    reward: np.ndarray  # (capacity,)
    terminated: np.ndarray  # (capacity,) bool
    truncated: np.ndarray  # (capacity,) bool
    # seconds inside the simulator's step: mj_step (and mj_rnePostConstraint) for MujocoSims,
    # gymnasium's whole env.step for GymSims
    physics_s: float = 0.0
    # whether `export_slots` can hand episodes in progress to other simulations (MujocoSims)
    can_export: bool = False

    def state(self, slot: int) -> tuple[np.ndarray, np.ndarray] | None:
        """(qpos, qvel) of a slot's simulation, where there is one."""
        return None

    def export_slots(self, slots: np.ndarray) -> dict | None:
        """Everything the slots' episodes in progress need to go on elsewhere (another worker's
        `import_slots`) exactly as they would have here; None where these simulations cannot
        (GymSims: a gymnasium environment's state is not a value). See core/rollout.py, `give`."""
        return None

    def import_slots(self, slots: np.ndarray, exported: dict) -> None:
        """Take on, in `slots`, the episodes that `export_slots` gave (of simulations of the same task)."""
        raise NotImplementedError(f"{type(self).__name__} cannot take episodes from elsewhere")

    def _init_buffers(self) -> None:
        self.obs = np.zeros((self.capacity, self.obs_dim))
        self.reward = np.zeros(self.capacity)
        self.terminated = np.zeros(self.capacity, dtype=bool)
        self.truncated = np.zeros(self.capacity, dtype=bool)

    def reset(self, slots: np.ndarray, seeds: np.ndarray) -> None:
        """Start an episode on each of `slots`, as env.reset(seed=seed)."""
        raise NotImplementedError

    def step(self, rows: slice | np.ndarray, actions: np.ndarray) -> None:
        """Advance the slots `rows` (slice(0, k) or an index array) by one step with their rows of
        `actions`, (capacity, act_dim)."""
        raise NotImplementedError

    def close(self) -> None:
        pass
