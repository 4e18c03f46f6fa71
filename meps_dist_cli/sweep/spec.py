"""Experiment specs: what a sweep runs and a report shows.

A spec is a small TOML file (experiments/specs/*.toml):

    name = "fig2"                       # runs go to ROOT/NAME/<run name>
    seeds = [1, 2, 3, 4, 5]
    preset = "paper"                    # optional
    set = { eval_episodes = 10 }        # optional: --set overrides of every run (an entry's `set` wins)
    [budget]                            # environment steps per task, in the order to run them
    "Swimmer-v5" = 1_000_000
    [[runs]]                            # one entry per algorithm setting
    algo = "meps"
    set = { max_episode_steps = 500 }   # optional fixed --set overrides
    grid = { alpha = [0, 0.1] }         # optional: one run per value (per combination)
    preset = "authors"                  # optional: this entry's preset instead of the spec's
    tasks = ["Hopper-v5"]               # optional: only these of the budget's tasks
    [[include]]                         # optional: runs of another spec that belong here too
    spec = "fig2.toml"                  # (relative to this spec), e.g. a grid value that is the
    only = ["HalfCheetah-v5__meps__*"]  # preset, run once there; they keep their own logdirs
    [plot]                              # optional: how `meps-dist report` draws it
    smooth = 50                         # moving average over iterations; x = "episodes" or "timesteps"
    [search]                            # optional, for `meps-dist tune`: a distribution per --set key
    alpha = { log_uniform = [0.001, 1.0] }   # also uniform = [lo, hi], integer = [lo, hi], choice = [...]
    [tune]                              # optional, for `meps-dist tune`: how many trials and ASHA's rungs
    samples = 16                        # configurations drawn (default 8)
    grace_timesteps = 50_000            # steps every trial gets before ASHA may stop it (default: budget / 9)
    reduction_factor = 3                # ASHA keeps the best 1/reduction_factor at each rung (default 3)

A spec's runs include its [[include]]d ones (the other spec's own runs, with that spec's budget):
the sweep runs those not finished yet, into the other spec's logdirs, and the report tabulates and
draws them with this spec's.
"""

from __future__ import annotations

import dataclasses
import fnmatch
import functools
import itertools
import json
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from meps_dist.errors import ConfigError, MepsError

SPEC_KEYS = {
    "name",
    "description",
    "seeds",
    "preset",
    "set",
    "budget",
    "runs",
    "include",
    "plot",
    "root",
    "search",
    "tune",
}
SEARCH_KINDS = {"log_uniform", "uniform", "integer", "choice"}
TUNE_KEYS = {"samples", "grace_timesteps", "reduction_factor"}
INCLUDE_KEYS = {"spec", "only"}
PLOT_KEYS = {"x", "smooth", "title"}
RUN_KEYS = {"algo", "set", "grid", "label", "preset", "tasks"}


def _format_value(value: Any) -> str:
    """A TOML value as `--set` takes it: booleans as true/false, strings as they are."""
    return str(value).lower() if isinstance(value, bool) else str(value)


def _set_overrides(values: dict[str, Any]) -> list[str]:
    """A [[runs]] `set` table as --set pairs. The task's keyword arguments may be written
    `"env.KEY" = VALUE` or, TOML's dotted key, `env.KEY = VALUE` (a nested `env` table)."""
    out = []
    for key, value in values.items():
        if key == "env" and isinstance(value, dict):
            out += [f"env.{k}={json.dumps(v)}" for k, v in value.items()]
        elif key.startswith("env."):
            out.append(f"{key}={json.dumps(value)}")
        else:
            out.append(f"{key}={_format_value(value)}")
    return out


@dataclass(frozen=True)
class RunSpec:
    """One training run of a spec."""

    name: str
    env_id: str
    algo: str
    seed: int
    timesteps: int
    overrides: tuple[str, ...]  # "key=value", fixed ones then the grid's
    grid: tuple[tuple[str, Any], ...]  # the grid values of this run
    preset: str | None
    logdir: Path
    spec: str = ""  # the spec that defines the run
    label: str = ""  # the report's group: the entry's label or algorithm, and the grid values
    included: bool = False  # a run of another spec, [[include]]d

    @property
    def display(self) -> str:
        """The run's name, prefixed by its spec's for an included run."""
        return f"{self.spec}/{self.name}" if self.included else self.name

    def train_args(self) -> list[str]:
        args = [
            "--algo",
            self.algo,
            "--env",
            self.env_id,
            "--seed",
            str(self.seed),
            "--timesteps",
            str(self.timesteps),
            "--logdir",
            str(self.logdir),
        ]
        if self.preset:
            args += ["--preset", self.preset]
        for override in self.overrides:
            args += ["--set", override]
        return args


@dataclass
class Spec:
    name: str
    path: Path
    description: str
    seeds: list[int]
    preset: str | None
    budget: dict[str, int]
    entries: list[dict[str, Any]]
    plot: dict[str, Any] = field(default_factory=dict)
    includes: list[tuple["Spec", list[str]]] = field(default_factory=list)  # (spec, name globs)
    search: dict[str, dict[str, list]] = field(default_factory=dict)  # key -> {kind: values}, for `meps-dist tune`
    tune: dict[str, int] = field(default_factory=dict)
    settings: dict[str, Any] = field(default_factory=dict)  # the spec's own `set`, for every run

    def runs(self, root: Path) -> list[RunSpec]:
        """Every run: its own (tasks in the budget's order, then entries, grid values and seeds),
        then the included ones, labelled with the values they take for this spec's grid keys."""
        out = self.own_runs(root)
        seen = {r.logdir for r in out}
        for other, patterns in self.includes:
            for run in other.own_runs(root):
                if run.logdir in seen or not any(fnmatch.fnmatch(run.name, p) for p in patterns):
                    continue
                seen.add(run.logdir)
                own = {k for k, _ in run.grid}  # already in its label
                keys = [k for e in self.entries if e["algo"] == run.algo for k in e.get("grid", {}) if k not in own]
                values = [(k, _planned_value(run, k)) for k in dict.fromkeys(keys)]
                label = " ".join([run.label, *(f"{k}={v}" for k, v in values if v is not None)])
                out.append(dataclasses.replace(run, label=label, included=True))
        return out

    def own_runs(self, root: Path) -> list[RunSpec]:
        out = []
        for env_id, timesteps in self.budget.items():
            for entry in self.entries:
                if env_id not in entry.get("tasks", [env_id]):
                    continue
                preset = entry.get("preset", self.preset)
                fixed = _set_overrides({**self.settings, **entry.get("set", {})})
                grid = entry.get("grid", {})
                keys = list(grid)
                for values in itertools.product(*(grid[k] for k in keys)) if keys else [()]:
                    combo = tuple(zip(keys, values))
                    tag = ",".join(f"{k}={v}" for k, v in combo)
                    label = entry.get("label")
                    for seed in self.seeds:
                        parts = [env_id.replace("/", "-"), label or entry["algo"], *([tag] if tag else []), f"s{seed}"]
                        name = "__".join(parts)
                        out.append(
                            RunSpec(
                                name=name,
                                env_id=env_id,
                                algo=entry["algo"],
                                seed=seed,
                                timesteps=timesteps,
                                overrides=tuple(fixed + [f"{k}={_format_value(v)}" for k, v in combo]),
                                grid=combo,
                                preset=preset,
                                logdir=root / self.name / name,
                                spec=self.name,
                                label=" ".join([label or entry["algo"], *(f"{k}={v}" for k, v in combo)]),
                            )
                        )
        return out


@functools.lru_cache(maxsize=None)
def _planned_value(run: RunSpec, key: str) -> Any:
    """The value a run's resolved configuration gives `key` (an algorithm or run field, or the
    paper's symbol for one, as --set takes it), or None."""
    from meps_dist.config import field_name
    from meps_dist.config.resolve import resolve

    run_config, algo_config = resolve(run.algo, run.env_id, run.preset, run.overrides, timesteps=run.timesteps)
    name = field_name(type(algo_config), key)
    return getattr(algo_config, name, getattr(run_config, name, None))


def _bad(path: Path, message: str) -> ConfigError:
    return ConfigError(f"{path}: {message}")


def _check_entries(path: Path, budget: dict[str, Any], entries: list[dict[str, Any]]) -> None:
    for entry in entries:
        if set(entry) - RUN_KEYS or "algo" not in entry:
            raise _bad(
                path, f"a [[runs]] entry has `algo` and optionally {sorted(RUN_KEYS - {'algo'})}; got {sorted(entry)}"
            )
        if "label" in entry and not (
            isinstance(entry["label"], str)
            and entry["label"].strip()
            and "__" not in entry["label"]
            and "/" not in entry["label"]
        ):
            raise _bad(path, f"a [[runs]] `label` is a non-empty name without '__' or '/', got {entry['label']!r}")
        grid = entry.get("grid", {})
        if not all(isinstance(v, list) and v for v in grid.values()):
            raise _bad(path, f"`grid` values must be non-empty lists, got {grid}")
        tasks = entry.get("tasks", list(budget))
        if not isinstance(tasks, list) or not tasks or set(tasks) - set(budget):
            raise _bad(
                path,
                f"a [[runs]] `tasks` is a non-empty list of the [budget]'s tasks ({', '.join(budget)}), got {tasks!r}",
            )
        if not isinstance(entry.get("preset", ""), str):
            raise _bad(path, f"a [[runs]] `preset` is a preset's name, got {entry['preset']!r}")


def _check_top(path: Path, data: dict[str, Any]) -> None:
    """The spec's keys, seeds, budget, [[runs]] entries and [plot]."""
    unknown = set(data) - SPEC_KEYS
    if unknown:
        raise _bad(path, f"unknown keys {sorted(unknown)}; a spec has {sorted(SPEC_KEYS)}")
    seeds = data.get("seeds")
    if not isinstance(seeds, list) or not seeds or not all(isinstance(s, int) and s >= 0 for s in seeds):
        raise _bad(path, "`seeds` must be a non-empty list of integers >= 0")
    budget = data.get("budget")
    if not isinstance(budget, dict) or not budget or not all(isinstance(v, int) and v >= 1 for v in budget.values()):
        raise _bad(path, "`[budget]` must map each task id to its environment steps (an integer >= 1)")
    entries = data.get("runs")
    if not isinstance(entries, list) or not entries:
        raise _bad(path, "a spec needs at least one [[runs]] entry with an `algo`")
    _check_entries(path, budget, entries)
    if not isinstance(data.get("set", {}), dict):
        raise _bad(path, f"`set` maps --set keys to values, e.g. set = {{ eval_episodes = 10 }}; got {data['set']!r}")
    plot = data.get("plot", {})
    if not isinstance(plot, dict) or set(plot) - PLOT_KEYS:
        raise _bad(path, f"[plot] takes {sorted(PLOT_KEYS)}; got {sorted(plot) if isinstance(plot, dict) else plot!r}")
    if plot.get("x", "episodes") not in ("episodes", "timesteps"):
        raise _bad(path, f"[plot] x is 'episodes' or 'timesteps', got {plot['x']!r}")
    _check_search(path, data.get("search", {}), data.get("tune", {}))


def _check_search(path: Path, search: Any, tune: Any) -> None:
    """[search]: one distribution per --set key; [tune]: positive integers."""
    if not isinstance(search, dict):
        raise _bad(path, f"[search] maps --set keys to distributions, got {search!r}")
    for key, dist in search.items():
        if not (isinstance(dist, dict) and len(dist) == 1 and set(dist) <= SEARCH_KINDS):
            raise _bad(
                path,
                f"[search] {key}: one of {sorted(SEARCH_KINDS)}, e.g. {key} = {{ log_uniform = [0.001, 1.0] }}; "
                f"got {dist!r}",
            )
        ((kind, values),) = dist.items()
        if not isinstance(values, list) or not values:
            raise _bad(path, f"[search] {key}: {kind} takes a non-empty list, got {values!r}")
        if kind != "choice":
            numbers = len(values) == 2 and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in values)
            if (
                not numbers
                or not values[0] < values[1]
                or (kind == "log_uniform" and values[0] <= 0)
                or (kind == "integer" and not all(isinstance(v, int) for v in values))
            ):
                what = {
                    "log_uniform": "[low, high] with 0 < low < high",
                    "uniform": "[low, high] with low < high",
                    "integer": "[low, high], integers with low < high (both included)",
                }[kind]
                raise _bad(path, f"[search] {key}: {kind} takes {what}, got {values!r}")
    if (
        not isinstance(tune, dict)
        or set(tune) - TUNE_KEYS
        or not all(isinstance(v, int) and not isinstance(v, bool) and v >= 1 for v in tune.values())
    ):
        raise _bad(path, f"[tune] takes {sorted(TUNE_KEYS)}, each an integer >= 1; got {tune!r}")
    if tune.get("reduction_factor", 3) < 2:
        raise _bad(path, f"[tune] reduction_factor must be >= 2, got {tune['reduction_factor']}")


def _load_include(path: Path, name: str, item: Any, including: bool) -> tuple[Spec, list[str]]:
    """An [[include]] entry: the other spec, checked, and its run-name globs."""
    if not isinstance(item, dict) or set(item) - INCLUDE_KEYS or "spec" not in item:
        raise _bad(
            path,
            f"an [[include]] entry has `spec` (a path relative to this spec) and optionally `only` "
            f"(a list of run-name globs); got {item}",
        )
    only = item.get("only", ["*"])
    if not isinstance(only, list) or not only or not all(isinstance(p, str) for p in only):
        raise _bad(path, f"[[include]] `only` must be a non-empty list of run-name globs, got {only!r}")
    if not including:
        raise _bad(path, "a spec that another includes cannot include specs itself (one level only)")
    target = path.parent / item["spec"]
    if target.resolve() == path.resolve():
        raise _bad(path, "a spec cannot include itself")
    try:
        other = load_spec(target, _including=False)
    except ConfigError as exc:
        raise _bad(path, f"[[include]] of {item['spec']}: {exc}") from None
    if other.name == name:
        raise _bad(
            path,
            f"[[include]] of {item['spec']}: it has this spec's name {other.name!r}, so their runs would "
            f"share one directory; give one of them another `name`",
        )
    if not any(fnmatch.fnmatch(r.name, p) for r in other.own_runs(Path(".")) for p in only):
        raise _bad(
            path,
            f"[[include]] of {item['spec']}: no run matches {only}; its runs look like "
            f"{other.own_runs(Path('.'))[0].name}",
        )
    return other, only


def load_spec(path: str | Path, _including: bool = True) -> Spec:
    """Read and check a spec (and the specs it includes); a ConfigError says what is wrong in it."""
    path = Path(path)
    if not path.is_file():
        specs = sorted(p.stem for p in (Path("experiments") / "specs").glob("*.toml"))
        hint = f" (experiments/specs has: {', '.join(specs)})" if specs else ""
        raise ConfigError(f"no experiment spec at {str(path)!r}{hint}")
    try:
        data = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: not valid TOML: {exc}") from None
    _check_top(path, data)
    name = str(data.get("name") or path.stem)
    includes = [_load_include(path, name, item, _including) for item in data.get("include", [])]
    spec = Spec(
        name=name,
        path=path,
        description=str(data.get("description", "")),
        seeds=data["seeds"],
        preset=data.get("preset"),
        budget=dict(data["budget"]),
        entries=data["runs"],
        plot=dict(data.get("plot", {})),
        includes=includes,
        search=dict(data.get("search", {})),
        tune=dict(data.get("tune", {})),
        settings=dict(data.get("set", {})),
    )
    names = [r.name for r in spec.own_runs(Path("."))]
    twice = sorted({n for n in names if names.count(n) > 1})
    if twice:
        raise _bad(
            path,
            f"two [[runs]] entries give runs the same name, so they would share a logdir "
            f"({', '.join(twice[:3])}{', ...' if len(twice) > 3 else ''}); give one of them a `label`",
        )
    check_runs(spec)
    return spec


def check_runs(spec: Spec) -> None:
    """Build every run's config (no rollout), so a bad task, key or value fails before any run starts."""
    from meps_dist.core.envs import task_info
    from meps_dist.config.resolve import resolve

    for env_id in spec.budget:
        task_info(env_id)
    seen = set()
    for run in spec.own_runs(Path(".")):  # (an included spec checked its own)
        key = (run.env_id, run.algo, run.preset, run.overrides)
        if key in seen:
            continue
        seen.add(key)
        try:
            run_config, _ = resolve(run.algo, run.env_id, run.preset, run.overrides, timesteps=run.timesteps)
            if run_config.env_kwargs:
                task_info(run.env_id, run_config.max_episode_steps, run_config.env_kwargs)
        except MepsError as exc:
            raise ConfigError(f"{spec.path}: run {run.name}: {exc}") from None
