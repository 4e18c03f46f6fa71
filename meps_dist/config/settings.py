"""Configuration: one frozen dataclass per algorithm plus the run's own settings.

Every field has a docstring (its `doc` metadata) and is validated on construction with an error
that names the field and the allowed range. `--set key=value` overrides reach both the
algorithm's config and the run's; the paper's symbols (N, b, M, v, ...) are accepted as aliases.
"""

from __future__ import annotations

import ast
import dataclasses
import difflib
import json
import math
import re
import types
import typing
from dataclasses import dataclass, field
from typing import Any

from meps_dist.errors import ConfigError
from meps_dist.core.policy import ACTIVATIONS, POLICIES, PolicyShape
from meps_dist.fields import doc_field, require, require_choice


# The paper's symbols, accepted by --set wherever the field exists.
ALIASES = {
    "N": "n_directions",
    "b": "top_b",
    "M": "n_draws",  # n_rollouts for vanilla ES (Table III's M)
    "v": "policy_std",
    "nu": "sigma",
    "step_size": "lr",
    "learning_rate": "lr",
    "popsize": "population",
}


@dataclass(frozen=True)
class RunConfig:
    """Settings of a training run that do not belong to one algorithm."""

    env_id: str = doc_field("HalfCheetah-v5", "gymnasium task id (continuous actions)")
    algo: str = doc_field("meps", "algorithm: meps, ars, ves or cmaes")
    preset: str | None = doc_field(None, "hyperparameter preset applied before --set overrides")
    seed: int = doc_field(
        1,
        "run seed: fixes every random number of the run, at any worker count (the seed plan: "
        "meps_dist/core/seeding.py)",
    )
    iterations: int | None = doc_field(None, "stop after this many iterations")
    timesteps: int | None = doc_field(None, "stop once this many environment steps (training and evaluation) are done")
    eval_episodes: int = doc_field(
        1,
        "episodes of the mean policy (no noise) scored in an evaluated iteration (the mean it starts from); their "
        "steps "
        "count",
    )
    final_eval_episodes: int = doc_field(
        10,
        "episodes the final mean is scored on at the end (final_eval.json), on the run's evaluation seeds (the first "
        "eval_episodes of them are those every iteration plays); what meps-dist eval LOGDIR plays; their steps are not "
        "counted, so it changes no row",
    )
    eval_every: int = doc_field(1, "evaluate every this many iterations (the final mean is always scored)")
    eval_every_steps: int | None = doc_field(
        None,
        "evaluate whenever this many more training steps are behind the run: the first iteration that starts at "
        "or past each multiple scores the mean it starts from (iteration 0 too); in place of eval_every",
    )
    eval_seeds: str = doc_field(
        "fixed",
        "the evaluation episodes' environment seeds: 'fixed' (every evaluation plays the run's same seeds) or "
        "'per_evaluation' (each evaluation, the final mean's included, plays seeds of its own, keyed by its iteration)",
    )
    budget_steps: str = doc_field(
        "all",
        "what --timesteps counts: 'all' environment steps (training and evaluation) or 'training' steps only, "
        "so that how often a run evaluates does not change how long it learns",
    )
    noise_table_size: int = doc_field(25_000_000, "float32 entries in the shared noise table (100 MB)")
    noise_seed: int = doc_field(12345, "seed of the shared noise table (independent of the run seed)")
    env_kwargs: dict = field(
        default_factory=dict,
        metadata={
            "doc": "the task's own keyword arguments for gymnasium.make (--set env.KEY=VALUE or --env-kwargs JSON)"
        },
    )
    clip_actions: bool = doc_field(True, "clip actions into the task's action bounds before stepping")
    policy: str = doc_field(
        "linear",
        "the policy family: 'linear' (a = theta s on the normalised observation, the paper's; starts at "
        "zero) or 'mlp' (hidden layers of `hidden` units with `activation`; the hidden weights start "
        "N(0, 1/fan_in) from the run seed, the biases and the last layer at zero); every algorithm trains either",
    )
    hidden: str = doc_field("64,64", "mlp: the hidden layers' sizes, comma-separated (e.g. 64,64 or 256,256)")
    activation: str = doc_field("tanh", "mlp: the hidden layers' activation, tanh or relu")
    policy_bias: bool = doc_field(True, "mlp: a bias in every layer")
    obs_std_floor: float = doc_field(
        1e-8,
        "the normaliser divides by max(std, this); features whose std is below 1e-8 are constant and "
        "normalised to 0 (the MEPS authors' code floors the variance at 1e-2: 0.1)",
    )
    max_episode_steps: int | None = doc_field(None, "episode time limit; default: the task's own")
    rollout_backend: str = doc_field(
        "auto",
        "how rollouts step the task: 'auto' (the fast MuJoCo path where the task has one, else gymnasium) "
        "or 'gymnasium' (gymnasium's own step everywhere); both give bit-identical results",
    )
    nan_policy: str = doc_field(
        "stop",
        "on a NaN/inf rollout result: 'stop' the run (mu not updated), or 'skip' the affected directions",
    )
    checkpoint_every: int = doc_field(
        10, "write a checkpoint every this many iterations (and at the end and on SIGINT/SIGTERM)"
    )
    keep_checkpoints: int = doc_field(3, "checkpoints kept in LOGDIR/checkpoints, newest first")
    executor: str = doc_field("serial", "where rollouts run: serial (in process) or ray")
    workers: int = doc_field(1, "rollout workers (Ray executor)")
    ray_address: str | None = doc_field(
        None, "Ray cluster to join (host:port or 'auto'); default RAY_ADDRESS, else a local cluster"
    )
    worker_timeout_s: float = doc_field(
        120.0,
        "when no Ray worker has answered for this many seconds, ask the busy ones whether they are alive: "
        "wait on if any is, else stop the run",
    )
    dealing: str = doc_field(
        "steal",
        "how the Ray executor deals an iteration's episodes: 'steal' (one chunk per worker, and a worker "
        "that has finished takes half of the work of a chunk still running on its node, episodes in progress "
        "with their MuJoCo state included, on the fast path: idle about 1% on Hopper and Walker2d, docs/"
        "performance.md) or 'static' (one chunk per worker, nothing moved); never changes a number",
    )
    score_on: str = doc_field(
        "workers",
        "where the Ray executor runs an iteration's evaluation episodes: 'workers', or 'scorer' (a Ray "
        "actor of their own on the driver's node, taking no CPU from the cluster's count, while the workers run the "
        "training episodes, when they are at most a worker's share of the call): for a driver's node with a core "
        "that no worker uses, such as a head started with --num-cpus=0; never changes a number",
    )

    def __post_init__(self):
        require(isinstance(self.seed, int) and self.seed >= 0, "seed", self.seed, "an integer >= 0")
        if self.iterations is not None:
            require(self.iterations >= 1, "iterations", self.iterations, "an integer >= 1")
        if self.timesteps is not None:
            require(self.timesteps >= 1, "timesteps", self.timesteps, "an integer >= 1")
        require(self.eval_episodes >= 1, "eval_episodes", self.eval_episodes, "an integer >= 1")
        require(self.final_eval_episodes >= 1, "final_eval_episodes", self.final_eval_episodes, "an integer >= 1")
        require(self.eval_every >= 1, "eval_every", self.eval_every, "an integer >= 1")
        if self.eval_every_steps is not None:
            require(self.eval_every_steps >= 1, "eval_every_steps", self.eval_every_steps, "an integer >= 1")
            require(
                self.eval_every == 1,
                "eval_every",
                self.eval_every,
                "1 (the default) when eval_every_steps is set: the run evaluates by steps or by iterations, not both",
            )
        require_choice("eval_seeds", self.eval_seeds, ("fixed", "per_evaluation"))
        require_choice("budget_steps", self.budget_steps, ("all", "training"))
        require(self.noise_table_size >= 1, "noise_table_size", self.noise_table_size, "an integer >= 1")
        require(self.noise_seed >= 0, "noise_seed", self.noise_seed, "an integer >= 0")
        require(0 < self.obs_std_floor < float("inf"), "obs_std_floor", self.obs_std_floor, "a finite number > 0")
        require(
            isinstance(self.env_kwargs, dict) and all(isinstance(k, str) for k in self.env_kwargs),
            "env_kwargs",
            self.env_kwargs,
            "a mapping of keyword names to values",
        )
        if self.max_episode_steps is not None:
            require(self.max_episode_steps >= 1, "max_episode_steps", self.max_episode_steps, "an integer >= 1")
        require_choice("nan_policy", self.nan_policy, ("stop", "skip"))
        self._check_policy()
        require_choice("rollout_backend", self.rollout_backend, ("auto", "gymnasium"))
        require(self.checkpoint_every >= 1, "checkpoint_every", self.checkpoint_every, "an integer >= 1")
        require(self.keep_checkpoints >= 1, "keep_checkpoints", self.keep_checkpoints, "an integer >= 1")
        require_choice("executor", self.executor, ("serial", "ray"))
        require(self.workers >= 1, "workers", self.workers, "an integer >= 1")
        require(
            0 < self.worker_timeout_s < float("inf"),
            "worker_timeout_s",
            self.worker_timeout_s,
            "a finite number of seconds > 0",
        )
        require(
            self.dealing != "feed",
            "dealing",
            self.dealing,
            "'steal' or 'static': the job feed was removed, for stealing left less idle wherever both were "
            "measured; a run made with it continues with --resume LOGDIR --set dealing=steal (no number changes)",
        )
        require_choice("dealing", self.dealing, ("static", "steal"))
        require_choice("score_on", self.score_on, ("scorer", "workers"))

    def _check_policy(self) -> None:
        require_choice("policy", self.policy, POLICIES)
        require_choice("activation", self.activation, ACTIVATIONS)
        require(
            all(part.strip().isdecimal() and int(part) >= 1 for part in str(self.hidden).split(",")),
            "hidden",
            self.hidden,
            "layer sizes >= 1, comma-separated (e.g. 64,64)",
        )
        if self.policy == "linear":
            defaults = {f.name: f.default for f in dataclasses.fields(self)}
            for name in ("hidden", "activation", "policy_bias"):
                value, default = getattr(self, name), defaults[name]
                if name == "hidden":  # (as sizes: 64, 64 is 64,64)
                    value, default = _sizes(value), _sizes(default)
                if value != default:
                    raise ConfigError(f"{name} is a setting of the mlp policy; add --set policy=mlp")

    def policy_shape(self, obs_dim: int, act_dim: int) -> PolicyShape:
        """The policy this run trains on a task of these sizes."""
        if self.policy == "linear":
            return PolicyShape(obs_dim, act_dim)
        return PolicyShape(obs_dim, act_dim, "mlp", _sizes(self.hidden), self.activation, self.policy_bias)

    def budget_spent(self, counters: dict[str, int]) -> bool:
        """Whether a run with these counters (iteration, timesteps, train_timesteps) is at its budget."""
        steps = counters["train_timesteps"] if self.budget_steps == "training" else counters["timesteps"]
        return (self.iterations is not None and counters["iteration"] >= self.iterations) or (
            self.timesteps is not None and steps >= self.timesteps
        )


def _sizes(hidden: str) -> tuple[int, ...]:
    """`hidden` (e.g. "64,64") as layer sizes."""
    return tuple(int(part) for part in str(hidden).split(","))


# Fields of RunConfig that --set may change (the rest have their own command-line options).
RUN_SETTABLE = (
    "eval_episodes",
    "final_eval_episodes",
    "eval_every",
    "eval_every_steps",
    "eval_seeds",
    "budget_steps",
    "noise_table_size",
    "noise_seed",
    "clip_actions",
    "policy",
    "hidden",
    "activation",
    "policy_bias",
    "obs_std_floor",
    "max_episode_steps",
    "rollout_backend",
    "nan_policy",
    "worker_timeout_s",
    "dealing",
    "score_on",
    "checkpoint_every",
    "keep_checkpoints",
)


# Run settings that --resume may change: they decide what happens on errors and how often state
# is saved, how fast rollouts run, or how many episodes score the final mean (final_eval.json),
# never a metrics row, mu or the normaliser.
RESUME_SETTABLE = (
    "nan_policy",
    "worker_timeout_s",
    "checkpoint_every",
    "keep_checkpoints",
    "rollout_backend",
    "dealing",
    "score_on",
    "final_eval_episodes",
)


# What a config.json written before a field existed means by leaving it out: the behaviour of
# that time, which may differ from today's default. `saved_config` fills them in on --resume.
ABSENT_FIELD_VALUES: dict[str, dict[str, Any]] = {
    "MEPSConfig": {"entropy_baseline": "none"},
}


def saved_config(cls, values: dict[str, Any]):
    """The config a run's config.json holds, with fields added since then as the run had them."""
    return cls(**{**ABSENT_FIELD_VALUES.get(cls.__name__, {}), **values})


def field_docs(cls) -> dict[str, tuple[Any, str]]:
    """{field name: (default, doc)} of a config dataclass."""
    return {f.name: (f.default, f.metadata.get("doc", "")) for f in dataclasses.fields(cls)}


def _field_type(cls, name: str) -> Any:
    return typing.get_type_hints(cls)[name]


def coerce(cls, name: str, text: str) -> Any:
    """Parse the text of `--set name=text` into the type of `cls.name`."""
    hint = _field_type(cls, name)
    optional = False
    if typing.get_origin(hint) in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(hint) if a is not type(None)]
        optional = len(args) < len(typing.get_args(hint))
        hint = args[0]
    if optional and text.lower() in ("none", "null", ""):
        return None
    try:
        if hint is bool:
            lowered = text.lower()
            if lowered in ("1", "true", "yes", "on"):
                return True
            if lowered in ("0", "false", "no", "off"):
                return False
            raise ValueError(text)
        if hint is int:
            as_float = float(text.replace("_", ""))
            if not as_float.is_integer():
                raise ValueError(text)
            return int(as_float)
        if hint is float:
            return float(text)
        return str(text)
    except ValueError:
        raise ConfigError(f"{name} = {text!r} is not a valid {hint.__name__}") from None


ENV_PREFIX = "env."


_BARE_INF = re.compile(r"(?<![\w.'\"])(-?)inf(?![\w'\"])", re.IGNORECASE)


def parse_env_value(text: str) -> Any:
    """The value of --set env.KEY=VALUE: JSON or a Python literal (true/True, 2.5, [0.2, 1.0],
    (0.7, inf)), else the text itself (a string such as an XML file name)."""
    try:
        return json.loads(text)
    except ValueError:
        pass
    try:
        value = ast.literal_eval(text if "'" in text or '"' in text else _BARE_INF.sub(r"\g<1>1e999", text))
    except (ValueError, SyntaxError, MemoryError, RecursionError):
        return text
    return list(value) if isinstance(value, tuple) else value  # as config.json will hold it


def env_kwargs_to_json(env_kwargs: dict[str, Any]) -> dict[str, Any]:
    """config.json's form of the task's keyword arguments: +-inf as the strings "inf" and "-inf"
    (the run directory writes strict JSON, where a non-finite number would become null)."""

    def encode(value):
        if isinstance(value, float) and math.isinf(value):
            return "inf" if value > 0 else "-inf"
        return [encode(v) for v in value] if isinstance(value, (list, tuple)) else value

    return {key: encode(value) for key, value in env_kwargs.items()}


def env_kwargs_from_json(env_kwargs: dict[str, Any] | None) -> dict[str, Any]:
    """The inverse of env_kwargs_to_json, for --resume and eval."""

    def decode(value):
        if value in ("inf", "-inf"):
            return float(value)
        return [decode(v) for v in value] if isinstance(value, list) else value

    return {key: decode(value) for key, value in (env_kwargs or {}).items()}


def parse_overrides(pairs: list[str]) -> dict[str, str]:
    """['k=v', ...] -> {'k': 'v'} with aliases resolved; a malformed pair is a ConfigError."""
    out: dict[str, str] = {}
    for pair in pairs:
        key, sep, value = pair.partition("=")
        key = key.strip()
        if not sep or not key:
            raise ConfigError(f"--set expects key=value, got {pair!r}")
        out[ALIASES.get(key, key)] = value.strip()
    return out


def field_name(algo_cls, key: str) -> str:
    """The config field a --set key names: aliases resolved, and the paper's M, which is n_draws
    for MEPS, meaning the rollouts per perturbation (n_rollouts) for vanilla ES."""
    key = ALIASES.get(key, key)
    names = {f.name for f in dataclasses.fields(algo_cls)}
    return "n_rollouts" if key == "n_draws" and "n_draws" not in names and "n_rollouts" in names else key


def split_overrides(
    algo_cls, overrides: dict[str, str], other_algorithms: dict[str, type] | None = None
) -> tuple[dict[str, Any], dict[str, Any]]:
    """Typed (algorithm overrides, run overrides); an unknown key names close matches, or the
    algorithms (of `other_algorithms`, name -> config class) whose setting it is."""
    algo_fields = {f.name for f in dataclasses.fields(algo_cls)}
    algo_values, run_values = {}, {}
    for key, text in overrides.items():
        if key.startswith(ENV_PREFIX) and len(key) > len(ENV_PREFIX):
            run_values.setdefault("env_kwargs", {})[key[len(ENV_PREFIX) :]] = parse_env_value(text)
            continue
        key = field_name(algo_cls, key)
        if key in algo_fields:
            algo_values[key] = coerce(algo_cls, key, text)
        elif key in RUN_SETTABLE:
            run_values[key] = coerce(RunConfig, key, text)
        else:
            known = sorted(algo_fields) + list(RUN_SETTABLE) + ["env.KEY (the task's keyword arguments)"]
            close = difflib.get_close_matches(key, known + list(ALIASES), n=3, cutoff=0.5)
            hint = f" Did you mean {', '.join(close)}?" if close else ""
            owners = [
                name
                for name, cls in (other_algorithms or {}).items()
                if key in {f.name for f in dataclasses.fields(cls)}
            ]
            if owners:
                hint = f" {key} is a setting of {' and '.join(owners)}, not of this algorithm."
            raise ConfigError(
                f"unknown config key {key!r} for {algo_cls.__name__}.{hint} Known keys: {', '.join(known)}"
            )
    return algo_values, run_values
