"""From command-line choices to validated configs: preset first, then --set overrides."""

from __future__ import annotations

import dataclasses
import platform
from importlib import metadata
from typing import Any, Sequence

from meps_dist.algorithms import ALGORITHMS
from meps_dist.config import RUN_SETTABLE, RunConfig, env_kwargs_to_json, parse_overrides, split_overrides
from meps_dist.core.envs import TaskInfo
from meps_dist.errors import ConfigError
from meps_dist.presets import preset_values

DEFAULT_TIMESTEPS = 1_000_000


def build_configs(
    algo: str, env_id: str, preset: str | None = None, overrides: Sequence[str] = (), **run_fields: Any
) -> tuple[RunConfig, Any]:
    """(RunConfig, algorithm config), validated. Without --iterations or --timesteps a run stops
    at DEFAULT_TIMESTEPS environment steps."""
    if algo not in ALGORITHMS:
        raise ConfigError(f"unknown algorithm {algo!r}; choose one of {', '.join(ALGORITHMS)}")
    config_cls = ALGORITHMS[algo][0]
    values = preset_values(preset, algo, env_id) if preset else {}
    # a preset may hold run settings too (e.g. the authors' obs_std_floor)
    preset_run = {k: values.pop(k) for k in list(values) if k in RUN_SETTABLE}
    algo_overrides, run_overrides = split_overrides(config_cls, parse_overrides(list(overrides)))
    values.update(algo_overrides)
    algo_config = config_cls(**values)
    run_overrides = {**preset_run, **run_overrides}
    run_fields = {k: v for k, v in run_fields.items() if v is not None}
    if "iterations" not in run_fields and "timesteps" not in run_fields:
        run_fields["timesteps"] = DEFAULT_TIMESTEPS
    run = RunConfig(env_id=env_id, algo=algo, preset=preset, **run_fields, **run_overrides)
    return run, algo_config


def _version(package: str) -> str | None:
    try:
        return metadata.version(package)
    except metadata.PackageNotFoundError:
        return None


def run_json(run: RunConfig) -> dict[str, Any]:
    """config.json's `run` block (the task's keyword arguments in their JSON form)."""
    return {**dataclasses.asdict(run), "env_kwargs": env_kwargs_to_json(run.env_kwargs)}


def resolved_config(run: RunConfig, algo_config: Any, task: TaskInfo) -> dict[str, Any]:
    """The fully resolved configuration written to config.json."""
    return {
        "run": run_json(run),
        "algo": dataclasses.asdict(algo_config),
        "task": {
            "env_id": task.env_id,
            "obs_dim": task.obs_dim,
            "act_dim": task.act_dim,
            "max_episode_steps": run.max_episode_steps or task.max_episode_steps,
        },
        "versions": {
            name: _version(name) for name in ("meps-dist", "gymnasium", "mujoco", "numpy", "cma", "ray")
        }
        | {"python": platform.python_version()},
    }
