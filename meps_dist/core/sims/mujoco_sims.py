"""`MujocoSims`: gymnasium's MuJoCo v5 locomotion tasks over raw MuJoCo (see the package doc).

Everything that differs between tasks comes from the table in tasks.py and is resolved once, in
`__init__`, to plain attributes, arrays and functions: the step reads no table and compares no names.
"""

from __future__ import annotations

from functools import partial
from time import perf_counter

import gymnasium as gym
import mujoco
import numpy as np
from gymnasium.utils import seeding

from meps_dist.core.sims.base import MAX_SLOTS, Sims
from meps_dist.core.sims.formulas import OwnFormulas
from meps_dist.core.sims.tasks import TASKS, settings

try:  # mujoco >= 4: many simulations of one model stepped in one call
    from mujoco import batch as mujoco_batch
except ImportError:  # older mujoco: the per-MjData loop below, with the same results
    mujoco_batch = None


class MujocoSims(OwnFormulas, Sims):
    """gymnasium's MuJoCo v5 tasks, every slot's step in a few numpy expressions (see module doc).

    `use_batch`: step the slots in one mujoco.batch call (planar tasks, where available); else
    one MjData per slot in a loop, which is what the tasks that read more of MjData need (Ant's
    and the Humanoids' contact forces, InvertedDoublePendulum's and Reacher's positions)."""

    backend = "mujoco"
    can_export = True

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
        self.noise_scale = float(s.get("reset_noise_scale", 0.0))  # Reacher draws its own noise
        self._draw = {"reacher": self._draw_reacher, "pusher": self._draw_pusher}.get(task.reset, self._draw_noise)
        self.fw = s.get("forward_reward_weight")  # HumanoidStandup has no forward reward
        self.cw = s.get("ctrl_cost_weight")  # InvertedPendulum has no control cost
        self.obs_dim = int(env.observation_space.shape[0])
        self.act_dim = int(env.action_space.shape[0])
        self.act_low = np.asarray(env.action_space.low, dtype=np.float64)
        self.act_high = np.asarray(env.action_space.high, dtype=np.float64)
        self.max_episode_steps = env.spec.max_episode_steps if env.spec is not None else None
        self.time_limit = self.max_episode_steps
        self.normal_qvel = task.normal_qvel
        self.nq, self.nv = self.model.nq, self.model.nv
        self._init_buffers()
        self._prefix = [np.arange(k, dtype=np.int32) for k in range(capacity + 1)]  # (mujoco.batch's own id type)
        self._x_before = np.zeros(capacity)
        self._init_state(task, s, use_batch)
        self._init_terms(task, s)

    def _init_state(self, task, s, use_batch: bool | None) -> None:
        """The slots' qpos and qvel: a mujoco.batch's, or copies gathered from one MjData each."""
        possible = not task.per_data and mujoco_batch is not None
        self.use_batch = possible if use_batch is None else (use_batch and possible)
        if self.use_batch:
            self.batch = mujoco_batch.Batch(self.model, self.capacity, nthread=1)
            self.qpos = self.batch.bind("qpos")
            self.qvel = self.batch.bind("qvel")
            self.ctrl = self.batch.bind("ctrl")
            self._batch_step = _unchecked_step(self.batch) or self._checked_step
        else:
            self.datas = [mujoco.MjData(self.model) for _ in range(self.capacity)]
            self.qpos = np.zeros((self.capacity, self.nq))
            self.qvel = np.zeros((self.capacity, self.nv))
        self.fields: dict[str, np.ndarray] = {}
        self._x = self.qpos[:, 0]  # the x the forward reward follows: the planar tasks' root joint
        self._set_x = _nothing_to_set  # (a view of qpos: nothing to copy after a step)
        if task.per_data:
            self._init_fields(task, s)

    def _init_fields(self, task, s) -> None:
        """Per-slot copies of the MjData fields the task reads (cfrc_ext, cinert, ...), the pairs
        (copy's row, MjData's array) that `_gather_fields` copies, and the forward reward's x."""
        names = [name for flag, name, _ in task.fields if s[flag]]
        x_field = ["xipos"] if task.x_mass_center else ["xpos"] if task.x_body is not None else []
        names = list(
            dict.fromkeys(names + (["cfrc_ext"] if task.contact is not None else []) + list(task.gathers) + x_field)
        )
        self.fields = {name: np.zeros((self.capacity, *getattr(self.datas[0], name).shape)) for name in names}
        self._copies = [
            [(self.fields[name][slot], getattr(data, name)) for name in names] for slot, data in enumerate(self.datas)
        ]
        self.cfrc = self.fields.get("cfrc_ext")
        self.torso_x = np.zeros(self.capacity)
        self._x = self.torso_x
        self._gather = self._gather_fields
        if task.x_mass_center:
            self._body_mass = self.model.body_mass
            self._mass_sum = self.model.body_mass.sum()
            self._set_x = self._mass_center_x
        elif task.x_body is not None:
            self._x_body = task.x_body
            self._set_x = self._body_x
        else:
            self._set_x = self._root_x

    def _init_terms(self, task, s) -> None:
        """The observation's layout and the reward's and termination's terms, from the table."""
        self.skip, self.clip_qvel = task.skipped_qpos, task.clip_qvel
        self._k = self.nq - task.skipped_qpos  # qpos entries in the observation
        self._healthy = None if task.health is None else task.health(s, self.qpos, self.qvel)
        # a task without terminate_when_unhealthy (InvertedPendulum) ends every unhealthy episode
        self.can_terminate = self._healthy is not None and bool(s.get("terminate_when_unhealthy", True))
        self._costs = self._ctrl_only
        if task.contact is not None:
            self.contact_cost_weight = s[task.contact.weight]
            self.contact_lo, self.contact_hi = s[task.contact.range]
            clip_forces = task.contact.clip_forces
            self._contact_cost = self._contact_cost_of_clipped_forces if clip_forces else self._clipped_contact_cost
            self._costs = self._ctrl_and_contact
        if task.reward == "standup":
            self._reward = self._reward_standup
            self.timestep = self.model.opt.timestep  # what HumanoidStandupEnv divides qpos[2] by
        elif task.reward == "alive":
            self._reward = self._reward_alive
        elif task.reward == "double_pendulum":
            self._reward = self._reward_double_pendulum
            self.healthy_reward = s["healthy_reward"]
            self.can_terminate = True  # where the tip's z falls to 1
        elif task.reward == "reacher":
            self._reward = self._reward_reacher
            self.wd, self.wc = s["reward_dist_weight"], s["reward_control_weight"]
            self._fingertip, self._target = self.model.body("fingertip").id, self.model.body("target").id
        elif task.reward == "pusher":
            self._reward = self._reward_pusher
            self.wn, self.wd, self.wc = s["reward_near_weight"], s["reward_dist_weight"], s["reward_control_weight"]
            self._tips_arm, self._object, self._goal = (
                self.model.body(name).id for name in ("tips_arm", "object", "goal")
            )
        elif self._healthy is None:
            self._reward = self._reward_plain
        else:
            self._reward = self._reward_healthy
            self.healthy_reward = s["healthy_reward"]
            self.terminate_when_unhealthy = bool(s["terminate_when_unhealthy"])
        if task.observe == "double_pendulum":
            self._observe = self._observe_double_pendulum
        elif task.observe == "reacher":
            self._observe = self._observe_reacher
        elif task.observe == "pusher":
            self._observe = self._observe_pusher
        else:
            self._init_obs_parts(task, s)

    def _init_obs_parts(self, task, s) -> None:
        """The observation after qpos and qvel: (start, stop, field's copies, first row, transform)."""
        start, self._obs_parts = self._k + self.nv, []
        for flag, name, first in task.fields:
            clip = task.contact is not None and task.contact.clip_forces and name == "cfrc_ext"
            if not clip and not isinstance(s[flag], bool):
                # HumanoidEnv's _get_obs includes a part where `flag is True`, its observation_space where bool(flag)
                raise AttributeError(f"env.{flag}={s[flag]!r} is not a bool")
            if not s[flag]:
                continue
            buf = self.fields[name]
            stop = start + buf[0, first:].size
            transform = partial(np.clip, a_min=self.contact_lo, a_max=self.contact_hi) if clip else _same
            self._obs_parts.append((start, stop, buf, first, transform))
            start = stop
        if start != self.obs_dim:
            raise AttributeError(f"the observation has {self.obs_dim} entries, the table's layout {start}")

    # --- episodes --------------------------------------------------------------------------
    def reset(self, slots, seeds):
        slots = np.asarray(slots, dtype=np.int64)
        qpos = np.empty((len(slots), self.nq))
        qvel = np.empty((len(slots), self.nv))
        for i, seed in enumerate(seeds):
            # MujocoEnv.reset: Env.reset seeds np_random, then reset_model draws qpos, then qvel
            rng, _ = seeding.np_random(int(seed))
            qpos[i], qvel[i] = self._draw(rng)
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
            self._set_x(slots)
        self.terminated[slots] = False
        self._observe(slots)

    def _draw_noise(self, rng) -> tuple[np.ndarray, np.ndarray]:
        s = self.noise_scale
        qpos = self.init_qpos + rng.uniform(low=-s, high=s, size=self.nq)
        if self.normal_qvel:
            return qpos, self.init_qvel + s * rng.standard_normal(self.nv)
        return qpos, self.init_qvel + rng.uniform(low=-s, high=s, size=self.nv)

    def state(self, slot):
        return self.qpos[slot].copy(), self.qvel[slot].copy()

    def export_slots(self, slots: np.ndarray) -> dict:
        """The slots' whole MuJoCo integration state (a mujoco.batch's state rows, or
        mj_getState's mjSTATE_INTEGRATION of each MjData: qpos, qvel, act, warm start, ctrl, ...,
        what MuJoCo documents as enough to go on bit for bit), with the copies the next step
        reads (the observation, the forward reward's x, the gathered fields)."""
        slots = np.asarray(slots, dtype=np.int64)
        out = {
            "obs": self.obs[slots].copy(),
            "x": self._x[slots].copy(),
            "fields": {name: buf[slots].copy() for name, buf in self.fields.items()},
        }
        if self.use_batch:
            out["state"] = self.batch.state[slots].copy()
        else:
            spec = mujoco.mjtState.mjSTATE_INTEGRATION
            state = np.empty((len(slots), mujoco.mj_stateSize(self.model, spec)))
            for row, slot in zip(state, slots):
                mujoco.mj_getState(self.model, self.datas[slot], row, spec)
            out["state"], out["qpos"], out["qvel"] = state, self.qpos[slots].copy(), self.qvel[slots].copy()
        return out

    def import_slots(self, slots: np.ndarray, exported: dict) -> None:
        slots = np.asarray(slots, dtype=np.int64)
        if self.use_batch:
            self.batch.state[slots] = exported["state"]
        else:
            spec = mujoco.mjtState.mjSTATE_INTEGRATION
            for row, slot in zip(exported["state"], slots):
                mujoco.mj_setState(self.model, self.datas[slot], row, spec)
            self.qpos[slots], self.qvel[slots] = exported["qpos"], exported["qvel"]
            self._x[slots] = exported["x"]  # (with a batch, a view of the state's qpos)
        for name, rows in exported["fields"].items():
            self.fields[name][slots] = rows
        self.obs[slots] = exported["obs"]
        self.terminated[slots] = False

    def _gather(self, slot: int, data: mujoco.MjData) -> None:
        self.qpos[slot] = data.qpos
        self.qvel[slot] = data.qvel

    def _gather_fields(self, slot: int, data: mujoco.MjData) -> None:
        self.qpos[slot] = data.qpos
        self.qvel[slot] = data.qvel
        for copy, field in self._copies[slot]:
            copy[...] = field

    # the forward reward's x of the slots `rows` (a slice or slot numbers), from the gathered copies
    def _body_x(self, rows) -> None:
        self.torso_x[rows] = self.fields["xpos"][rows, self._x_body, 0]  # the main body's, as AntEnv reads it

    def _mass_center_x(self, rows) -> None:
        # humanoid_v5.mass_center: the same einsum over all of xipos, for all rows in one call (each
        # row's sum is taken in the same order, so bit-identical to one call a row; its x alone may
        # sum differently: tests/test_sims.py)
        num = np.einsum("b,rbj->rj", self._body_mass, self.fields["xipos"][rows])
        self.torso_x[rows] = (num / self._mass_sum)[:, 0]

    def _root_x(self, rows) -> None:
        self.torso_x[rows] = self.qpos[rows, 0]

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
            self._batch_step(self._ids(rows), self.frame_skip)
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
        self._set_x(rows)

    def _ids(self, rows) -> np.ndarray | None:
        """The batch's ids of `rows` (a prefix slice or sorted unique slot numbers), int32 as
        mujoco.batch takes them; None for all."""
        if not isinstance(rows, slice):
            return rows.astype(np.int32)
        if rows.stop == self.capacity:
            return None
        return self._prefix[rows.stop]

    def _checked_step(self, ids: np.ndarray | None, nstep: int) -> None:
        self.batch.step(ids, nstep=nstep)

    def _ctrl_cost(self, a: np.ndarray) -> np.ndarray:
        cost = np.add.reduce(np.square(a), axis=1)
        return np.multiply(self.cw, cost, out=cost)

    def _ctrl_only(self, rows, a) -> np.ndarray:
        return self._ctrl_cost(a)

    def _ctrl_and_contact(self, rows, a) -> np.ndarray:
        return self._ctrl_cost(a) + self._contact_cost(rows)

    def _contact_cost_of_clipped_forces(self, rows) -> np.ndarray:
        """AntEnv.contact_cost: weight * the sum of the squares of cfrc_ext clipped to the range."""
        contact = np.clip(self.cfrc[rows], self.contact_lo, self.contact_hi)
        squares = np.square(contact.reshape(len(contact), -1))
        return self.contact_cost_weight * np.add.reduce(squares, axis=1)

    def _clipped_contact_cost(self, rows) -> np.ndarray:
        """HumanoidEnv.contact_cost (HumanoidStandupEnv's impact cost): weight * the sum of the
        squares of cfrc_ext, the cost clipped to the range."""
        forces = self.cfrc[rows]
        squares = np.square(forces.reshape(len(forces), -1))
        cost = self.contact_cost_weight * np.add.reduce(squares, axis=1)
        return np.clip(cost, self.contact_lo, self.contact_hi)

    def _reward_plain(self, rows, x_velocity, a):
        """HalfCheetahEnv/SwimmerEnv._get_rew: forward reward minus control cost."""
        # NOTE: x * 1.0 is x exactly, so the default weight's product is skipped
        forward_reward = x_velocity if self.fw == 1.0 else np.multiply(self.fw, x_velocity)
        if isinstance(rows, slice):
            np.subtract(forward_reward, self._ctrl_cost(a), out=self.reward[rows])
        else:
            self.reward[rows] = forward_reward - self._ctrl_cost(a)

    def _reward_healthy(self, rows, x_velocity, a):
        # NOTE: the same operations, in the same order, as Hopper/Walker2d/Ant/HumanoidEnv._get_rew;
        # x * w is w * x exactly, and x * 1.0 is x, so the default weight's product is skipped
        forward_reward = x_velocity if self.fw == 1.0 else np.multiply(self.fw, x_velocity)
        healthy = self._healthy(rows)
        rewards = forward_reward + healthy * self.healthy_reward
        self.reward[rows] = rewards - self._costs(rows, a)
        self.terminated[rows] = ~healthy & self.terminate_when_unhealthy

    def _reward_standup(self, rows, x_velocity, a):
        """HumanoidStandupEnv._get_rew: uph_cost - quad_ctrl_cost - quad_impact_cost + 1, in that order."""
        uph_cost = (self.qpos[rows, 2] - 0) / self.timestep
        self.reward[rows] = uph_cost - self._ctrl_cost(a) - self._contact_cost(rows) + 1

    def _observe(self, rows) -> None:
        obs, k, nv = self.obs, self._k, self.nv
        obs[rows, :k] = self.qpos[rows, self.skip :]
        if self.clip_qvel:
            # NOTE: np.clip(qvel, -10, 10) as two ufuncs, the same values (NaN included) without
            # np.clip's Python wrapper (20 us a step at 9 rows)
            velocity = np.maximum(self.qvel[rows], -10.0)
            obs[rows, k : k + nv] = np.minimum(velocity, 10.0, out=velocity)
        else:
            obs[rows, k : k + nv] = self.qvel[rows]
        for start, stop, copies, first, transform in self._obs_parts:
            part = transform(copies[rows, first:])
            obs[rows, start:stop] = part.reshape(len(part), -1)


def _same(x: np.ndarray) -> np.ndarray:
    return x


def _nothing_to_set(rows) -> None:
    pass


def _unchecked_step(batch):
    """`batch.step` without its per-call validation of the ids, or None where this mujoco's Batch
    is not built as 4.1's is (then the public step is used).

    NOTE: Batch.step checks on every call that its ids are integers, sorted, unique and in range
    before it passes them to the compiled batch: a seventh of Hopper's lockstep overhead a step
    (experiments/results/bench/code-notes.md). Ours are built by `_ids` from slot numbers that are all of
    that by construction, so the step calls the compiled one directly; a failed simulation is
    reported as Batch.step reports it (tests/test_sims.py checks both against the public step)."""
    raw, check = getattr(batch, "_b", None), getattr(batch, "_check", None)
    if raw is None or not callable(getattr(raw, "step", None)) or not callable(check):
        return None
    step, stage = raw.step, int(mujoco.mjtStage.mjSTAGE_NONE)

    def unchecked(ids: np.ndarray | None, nstep: int) -> None:
        failed = step(ids, nstep, stage)
        if failed:
            check(ids, failed)

    return unchecked
