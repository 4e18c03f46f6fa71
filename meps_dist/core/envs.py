"""Making and checking gymnasium tasks: any registered continuous-control task id works."""

from __future__ import annotations

import difflib
import importlib
import inspect
import math
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.envs.registration import load_env_creator

from meps_dist.errors import TaskError


@dataclass(frozen=True)
class TaskInfo:
    env_id: str
    obs_dim: int
    act_dim: int
    act_low: np.ndarray
    act_high: np.ndarray
    max_episode_steps: int | None


def _registered_id(env_id: str) -> str:
    """The registry id of `env_id`. For gymnasium's "module:TaskId" form the module is imported
    first, and registers its tasks: a task of one's own reaches every Ray worker that way, as the
    id travels and each worker imports the module itself (it must be importable there)."""
    import meps_dist.envs  # noqa: F401 - the library's own small tasks register on import

    module, sep, task_id = env_id.rpartition(":")
    if not sep:
        return env_id
    try:
        importlib.import_module(module)
    except ImportError as exc:
        raise TaskError(
            f"task {env_id!r}: cannot import its module {module!r} ({exc}); it must be importable "
            f"in every process that runs the task (installed, or on PYTHONPATH)"
        ) from None
    return task_id


# Keyword arguments meps-dist passes itself: a task's --set env.KEY may not name them.
RESERVED_ENV_KWARGS = {
    "render_mode": "meps-dist eval --video renders",
    "width": "meps-dist eval --width sets it",
    "height": "meps-dist eval --height sets it",
    "camera_name": "meps-dist eval --video chooses the camera",
    "max_episode_steps": "use --set max_episode_steps=K",
    "disable_env_checker": "meps-dist sets it",
}


def _named(function) -> tuple[dict[str, inspect.Parameter], bool]:
    try:
        params = inspect.signature(function).parameters
    except (TypeError, ValueError):
        return {}, True
    named = {k: p for k, p in params.items() if p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY) and k != "self"}
    return named, any(p.kind is p.VAR_KEYWORD for p in params.values())


def task_parameters(env_id: str) -> tuple[dict[str, inspect.Parameter], set[str] | None]:
    """The named keyword arguments of a registered task's class, and the further names its
    **kwargs pass on to a base class (MuJoCo tasks: MujocoEnv's); None where that is open-ended."""
    creator = gym.registry[env_id].entry_point
    if isinstance(creator, str):
        creator = load_env_creator(creator)
    own, open_ended = _named(creator)
    if not open_ended:
        return own, set()
    if not isinstance(creator, type):
        return own, None
    passed_on: set[str] = set()
    for base in creator.__mro__[1:]:
        if "__init__" not in vars(base) or base in (gym.Env, object):
            continue
        named, open_ended = _named(base.__init__)
        passed_on |= set(named)
        if not open_ended:
            return own, passed_on
    return own, None


def _accepted(named: dict[str, inspect.Parameter]) -> str:
    """The keys a user may set, for error messages."""
    return ", ".join(k for k in named if k not in RESERVED_ENV_KWARGS) or "none"


def _matches_default(value: Any, default: Any, annotation: Any = inspect.Parameter.empty) -> bool:
    if isinstance(value, float) and math.isnan(value):
        return False
    if isinstance(value, str) and "str" in str(annotation):  # e.g. Ant's main_body: int | str
        return True
    if default is inspect.Parameter.empty or default is None:
        return True
    if isinstance(default, bool):
        return isinstance(value, bool)
    if isinstance(default, (int, float)):
        return isinstance(value, (int, float)) and not isinstance(value, bool)
    if isinstance(default, (tuple, list)):
        return isinstance(value, (tuple, list)) and len(value) == len(default)
    if isinstance(default, str):
        return isinstance(value, str)
    return True


def check_env_kwargs(env_id: str, env_kwargs: dict[str, Any]) -> None:
    """Refuse a keyword argument the task does not take, or a value unlike its default, naming
    the keys the task accepts (task_info also steps the task once with them)."""
    if not env_kwargs:
        return
    named, passed_on = task_parameters(env_id)
    accepted = _accepted(named)
    for key, value in env_kwargs.items():
        if key in RESERVED_ENV_KWARGS:
            raise TaskError(f"env.{key} cannot be set as a task keyword argument: {RESERVED_ENV_KWARGS[key]}")
        if key not in named and passed_on is not None and key not in passed_on:
            close = difflib.get_close_matches(key, list(named), n=2, cutoff=0.6)
            hint = f" Did you mean {', '.join(close)}?" if close else ""
            raise TaskError(f"{env_id!r} takes no keyword argument {key!r}.{hint} It accepts: {accepted}")
        default = named[key].default if key in named else inspect.Parameter.empty
        annotation = named[key].annotation if key in named else inspect.Parameter.empty
        if not _matches_default(value, default, annotation):
            raise TaskError(
                f"env.{key} = {value!r} does not fit {env_id!r}: its default is {default!r} "
                f"({type(default).__name__}). It accepts: {accepted}"
            )


def make_env(
    env_id: str, max_episode_steps: int | None = None, env_kwargs: dict[str, Any] | None = None, **render_kwargs
) -> gym.Env:
    """gymnasium.make with a clear error for an unknown id (with close matches). `env_kwargs` are
    the task's own keyword arguments (--set env.KEY=VALUE); `render_kwargs` go to the task too
    (render_mode, width, height, camera_name for videos)."""
    registered = _registered_id(env_id)
    if registered not in gym.registry:
        close = difflib.get_close_matches(registered, list(gym.registry.keys()), n=3, cutoff=0.6)
        hint = f" Did you mean {', '.join(repr(c) for c in close)}?" if close else ""
        raise TaskError(
            f"unknown task id {env_id!r}.{hint} Any registered gymnasium task with continuous (Box) "
            f"actions works, e.g. 'HalfCheetah-v5', 'Hopper-v5', 'Swimmer-v5', 'Ant-v5'."
        )
    check_env_kwargs(registered, env_kwargs or {})
    kwargs = {
        "disable_env_checker": True,
        **(env_kwargs or {}),
        **{k: v for k, v in render_kwargs.items() if v is not None},
    }
    if kwargs.get("render_mode") is None:
        for key in ("width", "height", "camera_name"):
            kwargs.pop(key, None)
    if max_episode_steps is not None:
        kwargs["max_episode_steps"] = max_episode_steps
    try:
        return gym.make(registered, **kwargs)
    except (gym.error.Error, ValueError, TypeError, ImportError, OSError, AttributeError, KeyError) as exc:
        if env_kwargs:
            raise TaskError(
                f"task {env_id!r} could not be made with {env_kwargs}: {type(exc).__name__}: {exc}. "
                f"It accepts: {_accepted(task_parameters(registered)[0])}"
            ) from exc
        raise TaskError(f"task {env_id!r} could not be made: {type(exc).__name__}: {exc}") from exc


def describe(env: gym.Env, env_id: str) -> TaskInfo:
    """Check that `env` has flat Box observations and Box actions; return its dimensions."""
    obs_space, act_space = env.observation_space, env.action_space
    if not isinstance(act_space, gym.spaces.Box):
        raise TaskError(
            f"task {env_id!r} has {type(act_space).__name__} actions; meps-dist trains linear policies "
            f"for continuous (Box) action spaces only"
        )
    if not isinstance(obs_space, gym.spaces.Box) or len(obs_space.shape) != 1:
        raise TaskError(f"task {env_id!r} observes {obs_space}; a linear policy needs a flat Box observation vector")
    if len(act_space.shape) != 1:
        raise TaskError(f"task {env_id!r} has actions of shape {act_space.shape}; a flat vector is needed")
    spec_steps = env.spec.max_episode_steps if env.spec is not None else None
    return TaskInfo(
        env_id=env_id,
        obs_dim=int(obs_space.shape[0]),
        act_dim=int(act_space.shape[0]),
        act_low=np.asarray(act_space.low, dtype=np.float64),
        act_high=np.asarray(act_space.high, dtype=np.float64),
        max_episode_steps=spec_steps,
    )


def task_info(env_id: str, max_episode_steps: int | None = None, env_kwargs: dict[str, Any] | None = None) -> TaskInfo:
    """Make the task once, check it, close it. With `env_kwargs`, also reset it and take one
    step, so that a value the task only reads while stepping is refused here, before any rollout."""
    env = make_env(env_id, max_episode_steps, env_kwargs)
    try:
        info = describe(env, env_id)
        if env_kwargs:
            try:
                env.reset(seed=0)
                env.step(np.zeros(info.act_dim, dtype=env.action_space.dtype))
            except Exception as exc:  # noqa: BLE001 - any failure here is the kwargs' doing
                raise TaskError(
                    f"task {env_id!r} with {env_kwargs} fails its first step: {type(exc).__name__}: {exc}"
                ) from exc
        return info
    finally:
        env.close()
