"""The fast path's table: how each of gymnasium's MuJoCo v5 locomotion tasks is reproduced.

A `Task` says how the observation is built, which reward terms apply, what "healthy" means, how
the reset noise is drawn and which of the task's keyword arguments the fast path honours. The
settings themselves come from gymnasium's public API: `settings` reads the keyword arguments
the task was made with (its constructor's defaults, then `env.spec.kwargs`), and MujocoSims
takes `model`, `frame_skip`, `dt`, `init_qpos` and `init_qvel` from the environment.
"""

from __future__ import annotations

import importlib
import inspect
from dataclasses import dataclass
from functools import cache
from typing import Any, Callable

import gymnasium as gym
import numpy as np

# healthy(rows) -> (len(rows),) bool, built once per MujocoSims from (settings, qpos, qvel)
Health = Callable[[dict[str, Any], np.ndarray, np.ndarray], Callable[[Any], np.ndarray]]


def _strictly_inside(lo: list[float], hi: list[float]):
    """columns -> whether every column of each row is strictly inside its (lo, hi): one comparison
    per bound over all columns at once, instead of one per range (Hopper's check in half the time:
    experiments/results/bench/code-notes.md)."""
    lo_arr, hi_arr = np.asarray(lo, dtype=np.float64), np.asarray(hi, dtype=np.float64)

    def inside(columns: np.ndarray) -> np.ndarray:
        return np.logical_and(lo_arr < columns, columns < hi_arr).all(axis=1)

    return inside


def upright(s: dict[str, Any], qpos_all: np.ndarray, qvel_all: np.ndarray):
    """Walker2dEnv.is_healthy: z and angle strictly inside their ranges."""
    min_z, max_z = s["healthy_z_range"]
    min_angle, max_angle = s["healthy_angle_range"]

    def healthy(rows):
        # NOTE: four comparisons of two columns beat _strictly_inside here (17 against 19 us at 9 rows)
        qpos = qpos_all[rows]
        z, angle = qpos[:, 1], qpos[:, 2]
        return (min_z < z) & (z < max_z) & (min_angle < angle) & (angle < max_angle)

    return healthy


def upright_and_bounded(s: dict[str, Any], qpos_all: np.ndarray, qvel_all: np.ndarray):
    """HopperEnv.is_healthy: upright, and every state entry but x and z strictly inside its range."""
    min_z, max_z = s["healthy_z_range"]
    min_angle, max_angle = s["healthy_angle_range"]
    min_state, max_state = s["healthy_state_range"]
    # the columns qpos[1:] and qvel: z has its range; the angle is inside both its own and the
    # state range, i.e. inside their intersection (strict bounds: x > a and x > b is x > max(a, b))
    n = qpos_all.shape[1] - 1 + qvel_all.shape[1]
    lo, hi = [float(min_state)] * n, [float(max_state)] * n
    lo[0], hi[0] = min_z, max_z
    lo[1], hi[1] = max(min_angle, min_state), min(max_angle, max_state)
    inside = _strictly_inside(lo, hi)
    state = _joined(qpos_all, qvel_all)
    if state is not None:  # a mujoco.batch's qvel follows its qpos in memory: read both as one array

        def healthy(rows):
            return inside(state[rows, 1:])

        return healthy

    def healthy(rows):
        return inside(np.concatenate((qpos_all[rows, 1:], qvel_all[rows]), axis=1))

    return healthy


def _joined(qpos: np.ndarray, qvel: np.ndarray) -> np.ndarray | None:
    """A read-only (slots, nq + nv) view of qpos and qvel side by side where qvel's columns follow
    qpos's in each row of one buffer (mujoco.batch's state rows: time, qpos, qvel, ...), else None.
    It saves the concatenation of Hopper's health check (about 20 us a step at 9 rows)."""
    item = qpos.itemsize
    if (
        qpos.dtype != qvel.dtype
        or qpos.shape[0] != qvel.shape[0]
        or qpos.strides != qvel.strides
        or qpos.strides[1] != item
        or _root(qpos) is not _root(qvel)
        or qvel.__array_interface__["data"][0] != qpos.__array_interface__["data"][0] + qpos.shape[1] * item
    ):
        return None
    # NOTE: every element the view reads is one of qpos's or qvel's, in the buffer both are views
    # of, which the view keeps alive through qpos
    return np.lib.stride_tricks.as_strided(
        qpos, shape=(qpos.shape[0], qpos.shape[1] + qvel.shape[1]), strides=qpos.strides, writeable=False
    )


def _root(a: np.ndarray) -> np.ndarray:
    """The array that owns `a`'s memory (the end of its chain of views)."""
    while isinstance(a.base, np.ndarray):
        a = a.base
    return a


def finite_and_high(s: dict[str, Any], qpos_all: np.ndarray, qvel_all: np.ndarray):
    """AntEnv.is_healthy: a finite state, the torso's z inside its range (bounds included)."""
    min_z, max_z = s["healthy_z_range"]

    def healthy(rows):
        qpos, qvel = qpos_all[rows], qvel_all[rows]
        z = qpos[:, 2]
        finite = np.isfinite(qpos).all(axis=1) & np.isfinite(qvel).all(axis=1)
        return finite & (min_z <= z) & (z <= max_z)

    return healthy


def z_inside(s: dict[str, Any], qpos_all: np.ndarray, qvel_all: np.ndarray):
    """HumanoidEnv.is_healthy: qpos[2] (the torso's z) strictly inside healthy_z_range."""
    min_z, max_z = s["healthy_z_range"]

    def healthy(rows):
        z = qpos_all[rows, 2]
        return (min_z < z) & (z < max_z)

    return healthy


def pole_upright(s: dict[str, Any], qpos_all: np.ndarray, qvel_all: np.ndarray):
    """InvertedPendulumEnv.step's "not terminated": a finite observation (qpos, qvel) and not
    |qpos[1]| (the pole's angle) > 0.2."""

    def healthy(rows):
        qpos, qvel = qpos_all[rows], qvel_all[rows]
        finite = np.isfinite(qpos).all(axis=1) & np.isfinite(qvel).all(axis=1)
        return finite & ~(np.abs(qpos[:, 1]) > 0.2)

    return healthy


@dataclass(frozen=True)
class Contact:
    """A contact cost from cfrc_ext (all bodies): weight * the sum of its squares. AntEnv clips
    every force to the range first (and observes the clipped forces); HumanoidEnv and
    HumanoidStandupEnv clip the cost itself."""

    weight: str  # the keyword argument of the weight
    range: str  # the keyword argument of the clip range
    clip_forces: bool


# HumanoidEnv/HumanoidStandupEnv._get_obs after qpos and qvel: (include flag, MjData field, first row)
_BODY_FIELDS = (
    ("include_cinert_in_observation", "cinert", 1),
    ("include_cvel_in_observation", "cvel", 1),
    ("include_qfrc_actuator_in_observation", "qfrc_actuator", 6),
    ("include_cfrc_ext_in_observation", "cfrc_ext", 1),
)


@dataclass(frozen=True)
class Task:
    """One task's recipe. Reward ("forward"): forward (weight * x velocity) + healthy_reward where
    `health` is set, minus the control cost and, with `contact`, the contact cost; termination
    (with terminate_when_unhealthy) where `health` says unhealthy. Reward "standup":
    HumanoidStandupEnv's (qpos[2] / timestep - control cost - impact cost + 1), never terminating.
    Reward "alive": InvertedPendulumEnv's, 1 while `health` says healthy, else 0 and terminated.
    Reward and observation "double_pendulum", "reacher", "pusher": InvertedDoublePendulumEnv's,
    ReacherEnv's and PusherEnv's own formulas (and reset "reacher", "pusher": their reset_model's)."""

    env_class: str  # "module:Class" under gymnasium.envs.mujoco
    reads: frozenset[str]  # the keyword arguments whose values MujocoSims reads from `settings`
    skipped_qpos: int  # the observation leaves out qpos's first entries: x (1) or x and y (2)
    clip_qvel: bool  # the observation clips qvel to [-10, 10]
    normal_qvel: bool  # reset: qvel noise drawn from a normal (else uniform, like qpos's)
    health: Health | None = None  # None: always healthy, no healthy reward, never terminates
    # cfrc_ext in the contact cost; only mj_rnePostConstraint on an MjData computes them, so a
    # task with `contact`, `fields`, `x_body` or `x_mass_center` steps one MjData per slot
    contact: Contact | None = None
    # the observation's parts after qpos and qvel, each an MjData field from a first row on, where
    # its flag is True (Ant's cfrc_ext is clipped to its contact range)
    fields: tuple[tuple[str, str, int], ...] = ()
    x_body: int | None = None  # the body whose xpos x the forward reward follows; None: qpos[0]
    x_mass_center: bool = False  # the forward reward follows humanoid_v5.mass_center's x
    reward: str = "forward"  # or "standup", "alive", "double_pendulum", "reacher", "pusher"
    observe: str = "generic"  # qpos[skipped_qpos:], qvel, `fields`; or "double_pendulum", "reacher", "pusher"
    gathers: tuple[str, ...] = ()  # other MjData fields the reward or observation reads
    reset: str = "noise"  # qpos, qvel noise of reset_noise_scale (normal_qvel says which); or "reacher", "pusher"
    # keyword arguments the fast path honours only at this value
    requires: tuple[tuple[str, Any], ...] = (("exclude_current_positions_from_observation", True),)

    @property
    def kwargs(self) -> frozenset[str]:
        """The keyword arguments the fast path reproduces (frame_skip is read as env.frame_skip;
        default_camera_config only moves the camera); any other makes the task step through gymnasium."""
        return self.reads | {key for key, _ in self.requires} | {"frame_skip", "default_camera_config"}

    @property
    def per_data(self) -> bool:
        """The task reads MjData fields that mujoco.batch does not give: one MjData per slot."""
        return (
            self.contact is not None
            or bool(self.fields)
            or bool(self.gathers)
            or self.x_body is not None
            or self.x_mass_center
        )


_COMMON = frozenset({"forward_reward_weight", "ctrl_cost_weight", "reset_noise_scale"})
_HEALTH = frozenset({"healthy_reward", "terminate_when_unhealthy", "healthy_z_range"})
_INCLUDES = frozenset(flag for flag, _, _ in _BODY_FIELDS)
_ANT_CONTACT = Contact("contact_cost_weight", "contact_force_range", clip_forces=True)

TASKS: dict[str, Task] = {
    "half_cheetah": Task("half_cheetah_v5:HalfCheetahEnv", _COMMON, skipped_qpos=1, clip_qvel=False, normal_qvel=True),
    "swimmer": Task("swimmer_v5:SwimmerEnv", _COMMON, skipped_qpos=2, clip_qvel=False, normal_qvel=False),
    "hopper": Task(
        "hopper_v5:HopperEnv",
        _COMMON | _HEALTH | {"healthy_angle_range", "healthy_state_range"},
        skipped_qpos=1,
        clip_qvel=True,
        normal_qvel=False,
        health=upright_and_bounded,
    ),
    "walker2d": Task(
        "walker2d_v5:Walker2dEnv",
        _COMMON | _HEALTH | {"healthy_angle_range"},
        skipped_qpos=1,
        clip_qvel=True,
        normal_qvel=False,
        health=upright,
    ),
    "ant": Task(
        "ant_v5:AntEnv",
        _COMMON | _HEALTH | {"contact_cost_weight", "contact_force_range", "include_cfrc_ext_in_observation"},
        skipped_qpos=2,
        clip_qvel=False,
        normal_qvel=True,
        health=finite_and_high,
        contact=_ANT_CONTACT,
        fields=(("include_cfrc_ext_in_observation", "cfrc_ext", 1),),
        x_body=1,
        requires=(("exclude_current_positions_from_observation", True), ("main_body", 1)),
    ),
    "humanoid": Task(
        "humanoid_v5:HumanoidEnv",
        _COMMON | _HEALTH | _INCLUDES | {"contact_cost_weight", "contact_cost_range"},
        skipped_qpos=2,
        clip_qvel=False,
        normal_qvel=False,
        health=z_inside,
        contact=Contact("contact_cost_weight", "contact_cost_range", clip_forces=False),
        fields=_BODY_FIELDS,
        x_mass_center=True,
    ),
    # NOTE: HumanoidStandupEnv takes uph_cost_weight but its reward never reads it; so neither does this
    "humanoid_standup": Task(
        "humanoidstandup_v5:HumanoidStandupEnv",
        _INCLUDES
        | {"ctrl_cost_weight", "impact_cost_weight", "impact_cost_range", "reset_noise_scale", "uph_cost_weight"},
        skipped_qpos=2,
        clip_qvel=False,
        normal_qvel=False,
        contact=Contact("impact_cost_weight", "impact_cost_range", clip_forces=False),
        fields=_BODY_FIELDS,
        reward="standup",
    ),
    "inverted_pendulum": Task(
        "inverted_pendulum_v5:InvertedPendulumEnv",
        frozenset({"reset_noise_scale"}),
        skipped_qpos=0,
        clip_qvel=False,
        normal_qvel=False,
        health=pole_upright,
        reward="alive",
        requires=(),
    ),
    "inverted_double_pendulum": Task(
        "inverted_double_pendulum_v5:InvertedDoublePendulumEnv",
        frozenset({"healthy_reward", "reset_noise_scale"}),
        skipped_qpos=0,
        clip_qvel=True,
        normal_qvel=True,
        reward="double_pendulum",
        observe="double_pendulum",
        gathers=("site_xpos", "qfrc_constraint"),
        requires=(),
    ),
    "reacher": Task(
        "reacher_v5:ReacherEnv",
        frozenset({"reward_dist_weight", "reward_control_weight"}),
        skipped_qpos=0,
        clip_qvel=False,
        normal_qvel=False,
        reward="reacher",
        observe="reacher",
        gathers=("xpos",),
        reset="reacher",
        requires=(),
    ),
    "pusher": Task(
        "pusher_v5:PusherEnv",
        frozenset({"reward_near_weight", "reward_dist_weight", "reward_control_weight"}),
        skipped_qpos=0,
        clip_qvel=False,
        normal_qvel=False,
        reward="pusher",
        observe="pusher",
        gathers=("xpos",),
        reset="pusher",
        requires=(),
    ),
}


@cache
def _kinds_by_class() -> dict[type, str]:
    kinds = {}
    for kind, task in TASKS.items():
        module, name = task.env_class.split(":")
        kinds[getattr(importlib.import_module(f"gymnasium.envs.mujoco.{module}"), name)] = kind
    return kinds


def kind_of(env: gym.Env) -> str | None:
    """The table's kind for this environment's class, or None."""
    return _kinds_by_class().get(type(env.unwrapped))


def settings(env: gym.Env) -> dict[str, Any] | None:
    """The keyword arguments the task was made with: its constructor's defaults, overridden by
    env.spec.kwargs (gymnasium.make records there what it passed). None without a spec."""
    u = env.unwrapped
    if u.spec is None:
        return None
    params = inspect.signature(type(u).__init__).parameters.values()
    values = {p.name: p.default for p in params if p.default is not p.empty}
    values.update(u.spec.kwargs)
    return values
