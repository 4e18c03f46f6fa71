"""Which `Sims` a task gets: `fast_path_for` (MujocoSims, or why not) and `make_sims`."""

from __future__ import annotations

import warnings
from typing import Callable

import gymnasium as gym

from meps_dist.core.sims.base import Sims
from meps_dist.core.sims.gym_sims import GymSims
from meps_dist.core.sims.mujoco_sims import MujocoSims
from meps_dist.core.sims.tasks import TASKS, kind_of, settings

BACKENDS = ("auto", "gymnasium")

# The task keyword arguments MujocoSims reproduces, per kind (the table's Task.kwargs); any other
# one makes the task step through gymnasium.
FAST_PATH_KWARGS = {kind: set(task.kwargs) for kind, task in TASKS.items()}
_RENDER_KWARGS = {"render_mode", "width", "height", "camera_name"}
_NAMES = [task.env_class.split(":")[1].removesuffix("Env") for task in TASKS.values()]
_WITH_FAST_PATH = ", ".join(_NAMES[:-1]) + " and " + _NAMES[-1]
# tasks the table could take but does not yet: what their fast path would need (every MuJoCo v5
# task of gymnasium has one now; a task outside the table gets "it is not in the fast path's table")
_NOT_YET: dict[str, str] = {}


def _wrappers_are_plain(env: gym.Env) -> bool:
    """True when `env` is gymnasium.make's own stack (TimeLimit, OrderEnforcing, the env checker)."""
    from gymnasium.wrappers import OrderEnforcing, PassiveEnvChecker, TimeLimit

    while isinstance(env, gym.Wrapper):
        if type(env) not in (TimeLimit, OrderEnforcing, PassiveEnvChecker):
            return False
        env = env.env
    return True


def fast_path_for(env: gym.Env) -> tuple[str | None, str]:
    """(kind, why): the MujocoSims kind for this environment, or None and the reason it has none."""
    kind = kind_of(env)
    if kind is None:
        name = type(env.unwrapped).__name__
        why = _NOT_YET.get(name, "it is not in the fast path's table")
        return None, f"{name} has no fast path yet ({why}; {_WITH_FAST_PATH} v5 have one); it steps through gymnasium"
    if not _wrappers_are_plain(env):
        return None, "the environment has wrappers of its own, which only gymnasium's step applies"
    u, task, values = env.unwrapped, TASKS[kind], settings(env)
    if values is None:
        return None, (
            "the environment was not made by gymnasium.make, so its settings are unknown; it steps through gymnasium"
        )
    foreign = sorted(set(u.spec.kwargs) - task.kwargs - _RENDER_KWARGS)
    if foreign:
        return None, (
            f"the fast path does not reproduce {', '.join('env.' + k for k in foreign)}, so the task steps "
            f"through gymnasium (bit-identical, slower)"
        )
    if u.render_mode is not None:
        return None, "rendering goes through gymnasium"
    missing = sorted(task.reads - set(values))
    if missing:
        return None, f"this gymnasium's {type(u).__name__} takes no {', '.join(missing)}, which the fast path reads"
    for key, value in task.requires:
        if values.get(key) != value:
            return None, f"the fast path reproduces only env.{key}={value!r}; this task steps through gymnasium"
    return kind, ""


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
                warnings.warn(
                    f"the fast MuJoCo path does not know this gymnasium's {type(env.unwrapped).__name__} "
                    f"({exc}); stepping through gymnasium",
                    stacklevel=2,
                )
            else:
                env.close()
                return sims
    elif backend != "gymnasium":
        raise ValueError(f"unknown rollout backend {backend!r}; choose one of {BACKENDS}")
    return GymSims(make, first=env)
