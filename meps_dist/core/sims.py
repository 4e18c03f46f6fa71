"""Many simulations of one task, stepped together: the rollout engine's view of a task.

A `Sims` holds `capacity` slots. Each slot is one episode in progress; `reset` starts episodes
on some slots, `step` advances some slots by one task step. Both write the slots' rows of the
preallocated `obs`, `reward`, `terminated` and `truncated` arrays, which the engine reads. Where
`time_limit` is set, the engine ends an episode at that many steps itself (gymnasium's TimeLimit);
otherwise `truncated` carries the environment's own truncation.

Two kinds, one meaning:

- `GymSims`: one `gymnasium.make(task)` environment per slot, stepped one after another. Any
  task works this way; it is the reference.
- `MujocoSims`: gymnasium's MuJoCo v5 locomotion tasks re-expressed over raw MuJoCo, every
  slot's observation, reward and termination computed in one numpy expression per step, with no
  wrapper stack and no per-step dicts. The planar tasks (HalfCheetah, Hopper, Swimmer, Walker2d)
  step all slots in one `mujoco.batch.Batch.step` call (mujoco >= 4); Ant reads contact forces,
  which only `mj_rnePostConstraint` on an `MjData` computes, so it keeps one `MjData` per slot and
  calls the same two MuJoCo functions gymnasium calls (as the planar tasks do on an older mujoco). Observations, rewards, terminations and truncations
  are bit-identical to gymnasium's for the same seeds and actions (tests/test_sims.py checks every
  step); `fast_path_for` says which tasks have this path and why a task does not.
"""

from __future__ import annotations

from time import perf_counter
from typing import Callable

import gymnasium as gym
import mujoco
import numpy as np
from gymnasium.utils import seeding

try:  # mujoco >= 4: many simulations of one model stepped in one call
    from mujoco import batch as mujoco_batch
except ImportError:  # older mujoco: the per-MjData loop below, with the same results
    mujoco_batch = None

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
    # set to a list to record every episode as (qpos, qvel, actions) for `meps-dist bench`,
    # whose ceiling replays them
    recorded: list | None = None

    def state(self, slot: int) -> tuple[np.ndarray, np.ndarray] | None:
        """(qpos, qvel) of a slot's simulation, where there is one."""
        return None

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


# --- gymnasium's MuJoCo v5 tasks over raw MuJoCo ---------------------------------------------


def _wrappers_are_plain(env: gym.Env) -> bool:
    """True when `env` is gymnasium.make's own stack (TimeLimit, OrderEnforcing, the env checker)."""
    from gymnasium.wrappers import OrderEnforcing, PassiveEnvChecker, TimeLimit

    while isinstance(env, gym.Wrapper):
        if type(env) not in (TimeLimit, OrderEnforcing, PassiveEnvChecker):
            return False
        env = env.env
    return True


def _task_kinds() -> dict[type, str]:
    from gymnasium.envs.mujoco.ant_v5 import AntEnv
    from gymnasium.envs.mujoco.half_cheetah_v5 import HalfCheetahEnv
    from gymnasium.envs.mujoco.hopper_v5 import HopperEnv
    from gymnasium.envs.mujoco.swimmer_v5 import SwimmerEnv
    from gymnasium.envs.mujoco.walker2d_v5 import Walker2dEnv

    return {HalfCheetahEnv: "half_cheetah", HopperEnv: "hopper", SwimmerEnv: "swimmer", Walker2dEnv: "walker2d", AntEnv: "ant"}


# The task keyword arguments MujocoSims reproduces (it reads their values from the environment);
# any other one makes the task step through gymnasium. default_camera_config only moves the camera.
_COMMON_KWARGS = {"frame_skip", "forward_reward_weight", "ctrl_cost_weight", "reset_noise_scale",
                  "exclude_current_positions_from_observation", "default_camera_config"}
_HEALTH_KWARGS = {"healthy_reward", "terminate_when_unhealthy", "healthy_z_range"}
FAST_PATH_KWARGS = {
    "half_cheetah": _COMMON_KWARGS,
    "swimmer": _COMMON_KWARGS,
    "hopper": _COMMON_KWARGS | _HEALTH_KWARGS | {"healthy_angle_range", "healthy_state_range"},
    "walker2d": _COMMON_KWARGS | _HEALTH_KWARGS | {"healthy_angle_range"},
    "ant": _COMMON_KWARGS | _HEALTH_KWARGS | {"contact_cost_weight", "contact_force_range", "main_body",
                                              "include_cfrc_ext_in_observation"},
}


def fast_path_for(env: gym.Env) -> tuple[str | None, str]:
    """(kind, why): the MujocoSims kind for this environment, or None and the reason it has none."""
    kind = _task_kinds().get(type(env.unwrapped))
    if kind is None:
        return None, (
            f"{type(env.unwrapped).__name__} has no fast path yet (HalfCheetah, Hopper, Swimmer, Walker2d and Ant v5 "
            f"have one); it steps through gymnasium"
        )
    if not _wrappers_are_plain(env):
        return None, "the environment has wrappers of its own, which only gymnasium's step applies"
    given = set(env.spec.kwargs) if env.spec is not None else set()
    foreign = sorted(given - FAST_PATH_KWARGS[kind] - {"render_mode", "width", "height", "camera_name"})
    if foreign:
        return None, (f"the fast path does not reproduce {', '.join('env.' + k for k in foreign)}, so the task steps "
                      f"through gymnasium (bit-identical, slower)")
    u = env.unwrapped
    if u.render_mode is not None:
        return None, "rendering goes through gymnasium"
    try:
        if kind == "ant" and (u._main_body != 1 or not u._exclude_current_positions_from_observation):
            return None, "this Ant configuration is reproduced through gymnasium"
        if kind != "ant" and not u._exclude_current_positions_from_observation:
            return None, "observations with the current position are reproduced through gymnasium"
    except AttributeError:
        return None, f"this gymnasium's {type(u).__name__} keeps its settings where the fast path does not look"
    return kind, ""


class MujocoSims(Sims):
    """gymnasium's MuJoCo v5 tasks, every slot's step in a few numpy expressions (see module doc).

    `use_batch`: step the slots in one mujoco.batch call (planar tasks, where available); else
    one MjData per slot in a loop, which is what Ant needs for its contact forces."""

    backend = "mujoco"

    def __init__(self, env: gym.Env, kind: str, capacity: int = MAX_SLOTS, use_batch: bool | None = None):
        u = env.unwrapped
        self.kind = kind
        self.capacity = capacity
        self.model = u.model
        self.frame_skip = int(u.frame_skip)
        self.dt = u.dt  # model.opt.timestep * frame_skip, the same float gymnasium divides by
        self.init_qpos = np.array(u.init_qpos, dtype=np.float64)
        self.init_qvel = np.array(u.init_qvel, dtype=np.float64)
        self.noise_scale = float(u._reset_noise_scale)
        self.fw = u._forward_reward_weight
        self.cw = u._ctrl_cost_weight
        self.obs_dim = int(env.observation_space.shape[0])
        self.act_dim = int(env.action_space.shape[0])
        self.act_low = np.asarray(env.action_space.low, dtype=np.float64)
        self.act_high = np.asarray(env.action_space.high, dtype=np.float64)
        self.max_episode_steps = env.spec.max_episode_steps if env.spec is not None else None
        self.time_limit = self.max_episode_steps
        self.can_terminate = kind in ("hopper", "walker2d", "ant") and bool(u._terminate_when_unhealthy)
        if kind in ("hopper", "walker2d", "ant"):
            self.healthy_reward = u._healthy_reward
            self.terminate_when_unhealthy = bool(u._terminate_when_unhealthy)
            self.min_z, self.max_z = u._healthy_z_range
        if kind in ("hopper", "walker2d"):
            self.min_angle, self.max_angle = u._healthy_angle_range
        if kind == "hopper":
            self.min_state, self.max_state = u._healthy_state_range
        if kind == "ant":
            self.contact_cost_weight = u._contact_cost_weight
            self.contact_lo, self.contact_hi = u._contact_force_range
            self.include_cfrc = bool(u._include_cfrc_ext_in_observation)
        # HalfCheetah and Ant draw the reset velocities from a normal, the others from a uniform
        self.normal_qvel = kind in ("half_cheetah", "ant")
        self.nq, self.nv = self.model.nq, self.model.nv
        self._init_buffers()
        self._prefix = [np.arange(k) for k in range(capacity + 1)]
        self._x_before = np.zeros(capacity)
        possible = kind != "ant" and mujoco_batch is not None
        self.use_batch = possible if use_batch is None else (use_batch and possible)
        if self.use_batch:
            self.batch = mujoco_batch.Batch(self.model, capacity, nthread=1)
            self.qpos = self.batch.bind("qpos")
            self.qvel = self.batch.bind("qvel")
            self.ctrl = self.batch.bind("ctrl")
        else:
            self.datas = [mujoco.MjData(self.model) for _ in range(capacity)]
            self.qpos = np.zeros((capacity, self.nq))
            self.qvel = np.zeros((capacity, self.nv))
            if kind == "ant":
                self.cfrc = np.zeros((capacity, self.model.nbody, 6))
                self.torso_x = np.zeros(capacity)

    # --- episodes --------------------------------------------------------------------------
    def reset(self, slots, seeds):
        slots = np.asarray(slots, dtype=np.int64)
        qpos = np.empty((len(slots), self.nq))
        qvel = np.empty((len(slots), self.nv))
        s = self.noise_scale
        for i, seed in enumerate(seeds):
            # MujocoEnv.reset: Env.reset seeds np_random, then reset_model draws qpos, then qvel
            rng, _ = seeding.np_random(int(seed))
            qpos[i] = self.init_qpos + rng.uniform(low=-s, high=s, size=self.nq)
            if self.normal_qvel:
                qvel[i] = self.init_qvel + s * rng.standard_normal(self.nv)
            else:
                qvel[i] = self.init_qvel + rng.uniform(low=-s, high=s, size=self.nv)
        if self.use_batch:
            self.batch.reset(slots, stage=0)
            self.qpos[slots] = qpos
            self.qvel[slots] = qvel
            self.batch.forward(slots)
        else:
            for i, slot in enumerate(slots):
                # MujocoEnv.reset and set_state: mj_resetData, the state, mj_forward
                data = self.datas[slot]
                mujoco.mj_resetData(self.model, data)
                data.qpos[:] = qpos[i]
                data.qvel[:] = qvel[i]
                mujoco.mj_forward(self.model, data)
                self._gather(slot, data)
        self.terminated[slots] = False
        self._observe(slots)

    def state(self, slot):
        return self.qpos[slot].copy(), self.qvel[slot].copy()

    def _gather(self, slot: int, data: mujoco.MjData) -> None:
        self.qpos[slot] = data.qpos
        self.qvel[slot] = data.qvel
        if self.kind == "ant":
            self.cfrc[slot] = data.cfrc_ext
            self.torso_x[slot] = data.xpos[1, 0]  # the main body's position, as AntEnv reads it

    # --- one step -----------------------------------------------------------------------------
    def step(self, rows, actions):
        a = actions[rows]
        # Ant's reward follows the torso body, the planar tasks' the root joint's x
        x = self.torso_x if self.kind == "ant" else self.qpos[:, 0]
        if isinstance(rows, slice):
            x_before = self._x_before[rows]
            np.copyto(x_before, x[rows])
        else:
            x_before = x[rows]  # a copy already
        t0 = perf_counter()
        if self.use_batch:
            self.ctrl[rows] = a
            self.batch.step(self._ids(rows), nstep=self.frame_skip)
            self.physics_s += perf_counter() - t0
        else:
            self._step_datas(rows, a)
        x_velocity = np.subtract(x[rows], x_before)
        np.divide(x_velocity, self.dt, out=x_velocity)
        if self.kind == "ant":
            self._reward_ant(rows, x_velocity, a)
        else:
            self._reward_planar(rows, x_velocity, a)
        self._observe(rows)

    def _step_datas(self, rows, a) -> None:
        """MujocoEnv._step_mujoco_simulation on each slot's MjData: ctrl, mj_step with frame_skip,
        mj_rnePostConstraint (which fills cfrc_ext)."""
        ids = range(rows.start or 0, rows.stop) if isinstance(rows, slice) else rows
        model, nstep = self.model, self.frame_skip
        for i, slot in enumerate(ids):
            data = self.datas[slot]
            data.ctrl[:] = a[i]
            t0 = perf_counter()
            mujoco.mj_step(model, data, nstep=nstep)
            mujoco.mj_rnePostConstraint(model, data)
            self.physics_s += perf_counter() - t0
            self._gather(slot, data)

    def _ids(self, rows) -> np.ndarray | None:
        if not isinstance(rows, slice):
            return rows
        if rows.stop == self.capacity:
            return None
        return self._prefix[rows.stop]

    def _ctrl_cost(self, a: np.ndarray) -> np.ndarray:
        cost = np.add.reduce(np.square(a), axis=1)
        return np.multiply(self.cw, cost, out=cost)

    def _reward_planar(self, rows, x_velocity, a):
        # NOTE: x * 1.0 is x exactly, so the default weight's product is skipped
        forward_reward = x_velocity if self.fw == 1.0 else np.multiply(self.fw, x_velocity)
        if self.kind in ("half_cheetah", "swimmer"):
            if isinstance(rows, slice):
                np.subtract(forward_reward, self._ctrl_cost(a), out=self.reward[rows])
            else:
                self.reward[rows] = forward_reward - self._ctrl_cost(a)
            return
        healthy = self._healthy(rows)
        # NOTE: the same operations, in the same order, as HopperEnv/Walker2dEnv._get_rew
        rewards = forward_reward + healthy * self.healthy_reward
        self.reward[rows] = rewards - self._ctrl_cost(a)
        self.terminated[rows] = ~healthy & self.terminate_when_unhealthy

    def _healthy(self, rows) -> np.ndarray:
        qpos = self.qpos[rows]
        z, angle = qpos[:, 1], qpos[:, 2]
        healthy = (self.min_z < z) & (z < self.max_z) & (self.min_angle < angle) & (angle < self.max_angle)
        if self.kind == "hopper":
            state = np.concatenate((qpos[:, 2:], self.qvel[rows]), axis=1)
            healthy &= np.all((self.min_state < state) & (state < self.max_state), axis=1)
        return healthy

    def _reward_ant(self, rows, x_velocity, a):
        # NOTE: the same operations, in the same order, as AntEnv._get_rew and is_healthy
        forward_reward = x_velocity * self.fw
        qpos, qvel = self.qpos[rows], self.qvel[rows]
        z = qpos[:, 2]
        finite = np.isfinite(qpos).all(axis=1) & np.isfinite(qvel).all(axis=1)
        healthy = finite & (self.min_z <= z) & (z <= self.max_z)
        rewards = forward_reward + healthy * self.healthy_reward
        contact = np.clip(self.cfrc[rows], self.contact_lo, self.contact_hi)
        contact_cost = self.contact_cost_weight * np.add.reduce(np.square(contact.reshape(len(contact), -1)), axis=1)
        costs = self._ctrl_cost(a) + contact_cost
        self.reward[rows] = rewards - costs
        self.terminated[rows] = ~healthy & self.terminate_when_unhealthy

    def _observe(self, rows) -> None:
        obs = self.obs
        if self.kind in ("half_cheetah", "hopper", "walker2d"):
            k = self.nq - 1
            obs[rows, :k] = self.qpos[rows, 1:]
            if self.kind == "half_cheetah":
                obs[rows, k:] = self.qvel[rows]
            else:
                obs[rows, k:] = np.clip(self.qvel[rows], -10, 10)
        else:  # swimmer, ant: without x and y
            k = self.nq - 2
            obs[rows, :k] = self.qpos[rows, 2:]
            obs[rows, k : k + self.nv] = self.qvel[rows]
            if self.kind == "ant" and self.include_cfrc:
                contact = np.clip(self.cfrc[rows, 1:], self.contact_lo, self.contact_hi)
                obs[rows, k + self.nv :] = contact.reshape(contact.shape[0], -1)


BACKENDS = ("auto", "gymnasium")


def make_sims(make: Callable[[], gym.Env], backend: str = "auto") -> Sims:
    """The fastest exact Sims for the task `make()` builds: MujocoSims where the task has the
    fast path and backend is "auto", else GymSims."""
    env = make()
    if backend == "auto":
        kind, _ = fast_path_for(env)
        if kind is not None:
            try:
                sims = MujocoSims(env, kind)
            except AttributeError as exc:  # a gymnasium whose tasks keep their settings elsewhere
                import warnings

                warnings.warn(f"the fast MuJoCo path does not know this gymnasium's {type(env.unwrapped).__name__} "
                              f"({exc}); stepping through gymnasium", stacklevel=2)
            else:
                env.close()
                return sims
    elif backend != "gymnasium":
        raise ValueError(f"unknown rollout backend {backend!r}; choose one of {BACKENDS}")
    return GymSims(make, first=env)
