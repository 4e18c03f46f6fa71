"""`MujocoSims`: gymnasium's MuJoCo v5 locomotion tasks over raw MuJoCo (see the package doc).

Everything that differs between tasks comes from the table in tasks.py and is resolved once, in
`__init__`, to plain attributes, arrays and functions: the step reads no table and compares no names.
"""

from __future__ import annotations

from time import perf_counter

import gymnasium as gym
import mujoco
import numpy as np
from gymnasium.utils import seeding

from meps_dist.core.sims.base import MAX_SLOTS, Sims
from meps_dist.core.sims.tasks import TASKS, settings

try:  # mujoco >= 4: many simulations of one model stepped in one call
    from mujoco import batch as mujoco_batch
except ImportError:  # older mujoco: the per-MjData loop below, with the same results
    mujoco_batch = None


class MujocoSims(Sims):
    """gymnasium's MuJoCo v5 tasks, every slot's step in a few numpy expressions (see module doc).

    `use_batch`: step the slots in one mujoco.batch call (planar tasks, where available); else
    one MjData per slot in a loop, which is what Ant needs for its contact forces."""

    backend = "mujoco"

    def __init__(self, env: gym.Env, kind: str, capacity: int = MAX_SLOTS, use_batch: bool | None = None):
        u, task, s = env.unwrapped, TASKS[kind], settings(env)
        if s is None:
            raise AttributeError(f"{type(u).__name__} has no spec to read its settings from")
        self.kind = kind
        self.capacity = capacity
        self.model = u.model
        self.frame_skip = int(u.frame_skip)
        self.dt = u.dt  # model.opt.timestep * frame_skip, the same float gymnasium divides by
        self.init_qpos = np.array(u.init_qpos, dtype=np.float64)
        self.init_qvel = np.array(u.init_qvel, dtype=np.float64)
        self.noise_scale = float(s["reset_noise_scale"])
        self.fw = s["forward_reward_weight"]
        self.cw = s["ctrl_cost_weight"]
        self.obs_dim = int(env.observation_space.shape[0])
        self.act_dim = int(env.action_space.shape[0])
        self.act_low = np.asarray(env.action_space.low, dtype=np.float64)
        self.act_high = np.asarray(env.action_space.high, dtype=np.float64)
        self.max_episode_steps = env.spec.max_episode_steps if env.spec is not None else None
        self.time_limit = self.max_episode_steps
        self.normal_qvel = task.normal_qvel
        self.nq, self.nv = self.model.nq, self.model.nv
        self._init_buffers()
        self._prefix = [np.arange(k) for k in range(capacity + 1)]
        self._x_before = np.zeros(capacity)
        self._init_state(task, use_batch)
        self._init_terms(task, s)

    def _init_state(self, task, use_batch: bool | None) -> None:
        """The slots' qpos and qvel: a mujoco.batch's, or copies gathered from one MjData each."""
        possible = not task.contact_forces and task.x_body is None and mujoco_batch is not None
        self.use_batch = possible if use_batch is None else (use_batch and possible)
        if self.use_batch:
            self.batch = mujoco_batch.Batch(self.model, self.capacity, nthread=1)
            self.qpos = self.batch.bind("qpos")
            self.qvel = self.batch.bind("qvel")
            self.ctrl = self.batch.bind("ctrl")
        else:
            self.datas = [mujoco.MjData(self.model) for _ in range(self.capacity)]
            self.qpos = np.zeros((self.capacity, self.nq))
            self.qvel = np.zeros((self.capacity, self.nv))
        if task.contact_forces or task.x_body is not None:
            self.cfrc = np.zeros((self.capacity, self.model.nbody, 6))
            self.torso_x = np.zeros(self.capacity)
            self._x_body = task.x_body
            self._gather = self._gather_with_contacts
        # the x the forward reward follows: Ant's torso body, the planar tasks' root joint
        self._x = self.torso_x if task.x_body is not None else self.qpos[:, 0]

    def _init_terms(self, task, s) -> None:
        """The observation's layout and the reward's and termination's terms, from the table."""
        self.skip, self.clip_qvel = task.skipped_qpos, task.clip_qvel
        self._k = self.nq - task.skipped_qpos  # qpos entries in the observation
        self._healthy = None if task.health is None else task.health(s, self.qpos, self.qvel)
        self.can_terminate = self._healthy is not None and bool(s["terminate_when_unhealthy"])
        if self._healthy is None:
            self._reward = self._reward_plain
        else:
            self._reward = self._reward_healthy
            self.healthy_reward = s["healthy_reward"]
            self.terminate_when_unhealthy = bool(s["terminate_when_unhealthy"])
        self.contact = task.contact_forces
        self.include_cfrc = False
        if task.contact_forces:
            self.contact_cost_weight = s["contact_cost_weight"]
            self.contact_lo, self.contact_hi = s["contact_force_range"]
            self.include_cfrc = bool(s["include_cfrc_ext_in_observation"])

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

    def _gather_with_contacts(self, slot: int, data: mujoco.MjData) -> None:
        self.qpos[slot] = data.qpos
        self.qvel[slot] = data.qvel
        self.cfrc[slot] = data.cfrc_ext
        self.torso_x[slot] = data.xpos[self._x_body, 0]  # the main body's position, as AntEnv reads it

    # --- one step -----------------------------------------------------------------------------
    def step(self, rows, actions):
        a = actions[rows]
        x = self._x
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
        self._reward(rows, x_velocity, a)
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

    def _reward_plain(self, rows, x_velocity, a):
        """HalfCheetahEnv/SwimmerEnv._get_rew: forward reward minus control cost."""
        # NOTE: x * 1.0 is x exactly, so the default weight's product is skipped
        forward_reward = x_velocity if self.fw == 1.0 else np.multiply(self.fw, x_velocity)
        if isinstance(rows, slice):
            np.subtract(forward_reward, self._ctrl_cost(a), out=self.reward[rows])
        else:
            self.reward[rows] = forward_reward - self._ctrl_cost(a)

    def _reward_healthy(self, rows, x_velocity, a):
        # NOTE: the same operations, in the same order, as HopperEnv/Walker2dEnv/AntEnv._get_rew;
        # x * w is w * x exactly, and x * 1.0 is x, so the default weight's product is skipped
        forward_reward = x_velocity if self.fw == 1.0 else np.multiply(self.fw, x_velocity)
        healthy = self._healthy(rows)
        rewards = forward_reward + healthy * self.healthy_reward
        costs = self._ctrl_cost(a)
        if self.contact:
            contact = np.clip(self.cfrc[rows], self.contact_lo, self.contact_hi)
            squares = np.square(contact.reshape(len(contact), -1))
            contact_cost = self.contact_cost_weight * np.add.reduce(squares, axis=1)
            costs = costs + contact_cost
        self.reward[rows] = rewards - costs
        self.terminated[rows] = ~healthy & self.terminate_when_unhealthy

    def _observe(self, rows) -> None:
        obs, k, nv = self.obs, self._k, self.nv
        obs[rows, :k] = self.qpos[rows, self.skip :]
        if self.clip_qvel:
            obs[rows, k : k + nv] = np.clip(self.qvel[rows], -10, 10)
        else:
            obs[rows, k : k + nv] = self.qvel[rows]
        if self.include_cfrc:
            contact = np.clip(self.cfrc[rows, 1:], self.contact_lo, self.contact_hi)
            obs[rows, k + nv :] = contact.reshape(contact.shape[0], -1)
