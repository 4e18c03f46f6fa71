"""From a user's choices to validated configs, for a new run, a resumed one and a sweep's plan:
`resolve` is the one pipeline (a preset first, then --set overrides; or a run's saved config.json
with the few settings a resume may change)."""

from __future__ import annotations

import dataclasses
import platform
import subprocess
from pathlib import Path
from importlib import metadata
from typing import Any, Sequence

from meps_dist.algorithms import ALGORITHMS
from meps_dist.config import (
    RESUME_SETTABLE,
    RUN_SETTABLE,
    RunConfig,
    coerce,
    env_kwargs_from_json,
    env_kwargs_to_json,
    parse_overrides,
    saved_config,
    split_overrides,
)
from meps_dist.core.envs import TaskInfo
from meps_dist.errors import ConfigError
from meps_dist.config.presets import preset_values

DEFAULT_TIMESTEPS = 1_000_000
# What a resumed run may be told anew: its budget and where it runs (and RESUME_SETTABLE by --set).
RESUME_RUN_FIELDS = ("iterations", "timesteps", "executor", "workers", "ray_address")


def resolve(
    algo: str | None,
    env_id: str | None,
    preset: str | None = None,
    overrides: Sequence[str] = (),
    saved: dict[str, Any] | None = None,
    **run_fields: Any,
) -> tuple[RunConfig, Any]:
    """(RunConfig, algorithm config), validated. A new run: `preset`'s values, then `overrides`
    (--set KEY=VALUE), then `run_fields` (seed, budget, executor, ...); without a budget it stops
    at DEFAULT_TIMESTEPS environment steps. With `saved` (a run's config.json) the run as it was
    configured, less what a resume may change: RESUME_RUN_FIELDS and --set RESUME_SETTABLE."""
    if saved is not None:
        return _resolve_saved(saved, algo, env_id, overrides, run_fields)
    if algo not in ALGORITHMS:
        raise ConfigError(f"unknown algorithm {algo!r}; choose one of {', '.join(ALGORITHMS)}")
    config_cls = ALGORITHMS[algo][0]
    values = preset_values(preset, algo, env_id) if preset else {}
    # a preset may hold run settings too (e.g. the authors' obs_std_floor)
    preset_run = {k: values.pop(k) for k in list(values) if k in RUN_SETTABLE}
    others = {name: cls for name, (cls, _) in ALGORITHMS.items() if cls is not config_cls}
    algo_overrides, run_overrides = split_overrides(config_cls, parse_overrides(list(overrides)), others)
    values.update(algo_overrides)
    algo_config = config_cls(**values)
    run_overrides = {**preset_run, **run_overrides}
    run_fields = {k: v for k, v in run_fields.items() if v is not None}
    if "iterations" not in run_fields and "timesteps" not in run_fields:
        run_fields["timesteps"] = DEFAULT_TIMESTEPS
    run = RunConfig(env_id=env_id, algo=algo, preset=preset, **run_fields, **run_overrides)
    return run, algo_config


def _resolve_saved(saved, algo, env_id, overrides, run_fields) -> tuple[RunConfig, Any]:
    overrides = parse_overrides(list(overrides))
    fields = dict(saved["run"])
    if set(overrides) - set(RESUME_SETTABLE) or set(run_fields) - set(RESUME_RUN_FIELDS):
        raise ConfigError(
            "--resume continues a run as it was configured: only --iterations/--timesteps, --executor, --workers, "
            f"--ray-address, --quiet and --set {'/'.join(RESUME_SETTABLE)} may be given with it"
        )
    if (algo and algo != fields["algo"]) or (env_id and env_id != fields["env_id"]):
        raise ConfigError(
            f"the run is a {fields['algo']} run on {fields['env_id']}, not {algo or fields['algo']} on "
            f"{env_id or fields['env_id']}; drop --algo/--env or choose another run"
        )
    if run_fields.get("iterations") is not None or run_fields.get("timesteps") is not None:
        fields.update(iterations=run_fields.get("iterations"), timesteps=run_fields.get("timesteps"))
    fields.update({k: run_fields[k] for k in ("executor", "workers", "ray_address") if k in run_fields})
    fields.update({key: coerce(RunConfig, key, text) for key, text in overrides.items()})
    fields["env_kwargs"] = env_kwargs_from_json(fields.get("env_kwargs"))
    try:
        return RunConfig(**fields), saved_config(ALGORITHMS[fields["algo"]][0], saved["algo"])
    except TypeError as exc:
        raise ConfigError(f"config.json does not match this version of meps-dist ({exc})") from None


def _version(package: str) -> str | None:
    try:
        return metadata.version(package)
    except metadata.PackageNotFoundError:
        return None


def source_commit() -> dict[str, Any] | None:
    """The git commit of the meps-dist checkout this code runs from, and whether its tracked files
    differ from it (an editable install: what a reproduction's runs record), or None elsewhere."""
    top = Path(__file__).resolve().parents[2]

    def git(*args: str) -> str:
        return subprocess.run(
            ["git", "-C", str(top), *args], capture_output=True, text=True, timeout=10, check=True
        ).stdout.strip()

    try:
        if not (top / ".git").exists():
            return None
        return {"commit": git("rev-parse", "HEAD"), "dirty": bool(git("status", "--porcelain", "--untracked-files=no"))}
    except (OSError, subprocess.SubprocessError):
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
        "versions": {name: _version(name) for name in ("meps-dist", "gymnasium", "mujoco", "numpy", "cma", "ray")}
        | {"python": platform.python_version()},
        "source": source_commit(),
    }
