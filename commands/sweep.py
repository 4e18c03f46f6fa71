"""Experiment specs and the sweep runner: every (task, algorithm, override, seed) of a spec as a
`meps-dist train` run on one Ray cluster, as many at once as its CPUs allow.

A spec is a small TOML file (experiments/specs/*.toml):

    name = "fig2"                       # runs go to ROOT/NAME/<run name>
    seeds = [1, 2, 3, 4, 5]
    preset = "paper"                    # optional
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

Each run is a child process `meps-dist train --executor ray --workers W --ray-address ADDR`,
logging to LOGDIR/train.log. Resumable: a finished run with at least the spec's budget is
skipped, a run with a checkpoint resumes from it (and a finished one with a smaller budget is
extended), anything else starts afresh. A spec's runs include its [[include]]d ones (the other
spec's own runs, with that spec's budget): the sweep runs those not finished yet, into the other
spec's logdirs, and the report tabulates and draws them with this spec's.
"""

from __future__ import annotations

import argparse
import dataclasses
import fnmatch
import functools
import itertools
import json
import os
import signal
import subprocess
import sys
import time
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Sequence

from meps_dist.errors import ConfigError, MepsError

SPEC_KEYS = {"name", "description", "seeds", "preset", "budget", "runs", "include", "plot", "root"}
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
        args = ["--algo", self.algo, "--env", self.env_id, "--seed", str(self.seed), "--timesteps", str(self.timesteps),
                "--logdir", str(self.logdir)]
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
                fixed = _set_overrides(entry.get("set", {}))
                grid = entry.get("grid", {})
                keys = list(grid)
                for values in itertools.product(*(grid[k] for k in keys)) if keys else [()]:
                    combo = tuple(zip(keys, values))
                    tag = ",".join(f"{k}={v}" for k, v in combo)
                    label = entry.get("label")
                    for seed in self.seeds:
                        parts = [env_id.replace("/", "-"), label or entry["algo"], *([tag] if tag else []), f"s{seed}"]
                        name = "__".join(parts)
                        out.append(RunSpec(
                            name=name, env_id=env_id, algo=entry["algo"], seed=seed, timesteps=timesteps,
                            overrides=tuple(fixed + [f"{k}={_format_value(v)}" for k, v in combo]), grid=combo,
                            preset=preset, logdir=root / self.name / name, spec=self.name,
                            label=" ".join([label or entry["algo"], *(f"{k}={v}" for k, v in combo)]),
                        ))
        return out


@functools.lru_cache(maxsize=None)
def _planned_value(run: RunSpec, key: str) -> Any:
    """The value a run's resolved configuration gives `key` (an algorithm or run field, or the
    paper's symbol for one, as --set takes it), or None."""
    from meps_dist.config import ALIASES
    from meps_dist.engine.configure import resolve

    run_config, algo_config = resolve(run.algo, run.env_id, run.preset, run.overrides, timesteps=run.timesteps)
    field_name = ALIASES.get(key, key)
    if field_name == "n_draws" and not hasattr(algo_config, "n_draws"):
        field_name = "n_rollouts"  # vanilla ES's M (config.split_overrides does the same)
    return getattr(algo_config, field_name, getattr(run_config, field_name, None))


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

    def bad(message: str) -> ConfigError:
        return ConfigError(f"{path}: {message}")

    unknown = set(data) - SPEC_KEYS
    if unknown:
        raise bad(f"unknown keys {sorted(unknown)}; a spec has {sorted(SPEC_KEYS)}")
    seeds = data.get("seeds")
    if not isinstance(seeds, list) or not seeds or not all(isinstance(s, int) and s >= 0 for s in seeds):
        raise bad("`seeds` must be a non-empty list of integers >= 0")
    budget = data.get("budget")
    if not isinstance(budget, dict) or not budget or not all(isinstance(v, int) and v >= 1 for v in budget.values()):
        raise bad("`[budget]` must map each task id to its environment steps (an integer >= 1)")
    entries = data.get("runs")
    if not isinstance(entries, list) or not entries:
        raise bad("a spec needs at least one [[runs]] entry with an `algo`")
    for entry in entries:
        if set(entry) - RUN_KEYS or "algo" not in entry:
            raise bad(f"a [[runs]] entry has `algo` and optionally {sorted(RUN_KEYS - {'algo'})}; got {sorted(entry)}")
        if "label" in entry and not (isinstance(entry["label"], str) and entry["label"].strip()
                                     and "__" not in entry["label"] and "/" not in entry["label"]):
            raise bad(f"a [[runs]] `label` is a non-empty name without '__' or '/', got {entry['label']!r}")
        grid = entry.get("grid", {})
        if not all(isinstance(v, list) and v for v in grid.values()):
            raise bad(f"`grid` values must be non-empty lists, got {grid}")
        tasks = entry.get("tasks", list(budget))
        if not isinstance(tasks, list) or not tasks or set(tasks) - set(budget):
            raise bad(f"a [[runs]] `tasks` is a non-empty list of the [budget]'s tasks ({', '.join(budget)}), got {tasks!r}")
        if not isinstance(entry.get("preset", ""), str):
            raise bad(f"a [[runs]] `preset` is a preset's name, got {entry['preset']!r}")
    plot = data.get("plot", {})
    if not isinstance(plot, dict) or set(plot) - PLOT_KEYS:
        raise bad(f"[plot] takes {sorted(PLOT_KEYS)}; got {sorted(plot) if isinstance(plot, dict) else plot!r}")
    if plot.get("x", "episodes") not in ("episodes", "timesteps"):
        raise bad(f"[plot] x is 'episodes' or 'timesteps', got {plot['x']!r}")
    name = str(data.get("name") or path.stem)
    includes = []
    for item in data.get("include", []):
        if not isinstance(item, dict) or set(item) - INCLUDE_KEYS or "spec" not in item:
            raise bad(f"an [[include]] entry has `spec` (a path relative to this spec) and optionally `only` "
                      f"(a list of run-name globs); got {item}")
        only = item.get("only", ["*"])
        if not isinstance(only, list) or not only or not all(isinstance(p, str) for p in only):
            raise bad(f"[[include]] `only` must be a non-empty list of run-name globs, got {only!r}")
        if not _including:
            raise bad("a spec that another includes cannot include specs itself (one level only)")
        target = path.parent / item["spec"]
        if target.resolve() == path.resolve():
            raise bad("a spec cannot include itself")
        try:
            other = load_spec(target, _including=False)
        except ConfigError as exc:
            raise bad(f"[[include]] of {item['spec']}: {exc}") from None
        if other.name == name:
            raise bad(f"[[include]] of {item['spec']}: it has this spec's name {other.name!r}, so their runs would "
                      f"share one directory; give one of them another `name`")
        if not any(fnmatch.fnmatch(r.name, p) for r in other.own_runs(Path(".")) for p in only):
            raise bad(f"[[include]] of {item['spec']}: no run matches {only}; its runs look like "
                      f"{other.own_runs(Path('.'))[0].name}")
        includes.append((other, only))
    spec = Spec(
        name=name, path=path, description=str(data.get("description", "")),
        seeds=seeds, preset=data.get("preset"), budget=dict(budget), entries=entries, plot=dict(plot),
        includes=includes,
    )
    names = [r.name for r in spec.own_runs(Path("."))]
    twice = sorted({n for n in names if names.count(n) > 1})
    if twice:
        raise bad(f"two [[runs]] entries give runs the same name, so they would share a logdir ({', '.join(twice[:3])}"
                  f"{', ...' if len(twice) > 3 else ''}); give one of them a `label`")
    check_runs(spec)
    return spec


def check_runs(spec: Spec) -> None:
    """Build every run's config (no rollout), so a bad task, key or value fails before any run starts."""
    from meps_dist.core.envs import task_info
    from meps_dist.engine.configure import resolve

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


# --- the state of a run on disk ------------------------------------------------------------------


def run_status(run: RunSpec) -> str:
    """'finished', 'extend' (finished with a smaller budget), 'resume' (has a checkpoint) or 'new'."""
    from meps_dist.engine.checkpoint import checkpoint_files
    from meps_dist.engine.run_dir import CONFIG, POLICY_FINAL

    logdir = run.logdir
    if not (logdir / CONFIG).is_file():
        return "new"
    try:
        config = json.loads((logdir / CONFIG).read_text())
        budget = config["run"].get("timesteps")
    except (OSError, ValueError, KeyError, TypeError):
        return "new"
    has_checkpoint = bool(checkpoint_files(logdir))
    if (logdir / POLICY_FINAL).exists():
        if budget is not None and budget >= run.timesteps:
            return "finished"
        return "extend" if has_checkpoint else "new"
    return "resume" if has_checkpoint else "new"


def config_drift(run: RunSpec) -> list[str]:
    """'key=saved (spec: planned)' for each algorithm setting in which the run's config.json
    differs from what its spec entry resolves to today (a preset whose values changed since the
    run started, say); [] where they agree or config.json cannot be read."""
    from meps_dist.algorithms import ALGORITHMS
    from meps_dist.config import saved_config
    from meps_dist.engine.configure import resolve

    try:
        config = json.loads((run.logdir / "config.json").read_text())
        saved = dataclasses.asdict(saved_config(ALGORITHMS[run.algo][0], config["algo"]))
    except (OSError, ValueError, KeyError, TypeError, MepsError):
        return []
    _, planned = resolve(run.algo, run.env_id, run.preset, run.overrides, timesteps=run.timesteps)
    planned = dataclasses.asdict(planned)
    return [f"{k}={saved[k]!r} (spec: {planned[k]!r})" for k in planned if saved.get(k) != planned[k]]


def run_summary(run: RunSpec) -> dict[str, Any]:
    """What the run's files say: iterations, steps, the last evaluation and the final one."""
    from meps_dist.engine.run_dir import FINAL_EVAL, read_metrics

    out: dict[str, Any] = {"iterations": 0, "timesteps": 0, "eval_return": None, "final_eval": None, "wall_time_s": None}
    try:
        rows = read_metrics(run.logdir)
    except (OSError, ValueError):
        rows = []
    if rows:
        evals = [r["eval_return"] for r in rows if r.get("eval_return") is not None]
        out.update(iterations=rows[-1]["iteration"], timesteps=rows[-1]["timesteps"], wall_time_s=rows[-1].get("wall_time_s"),
                   eval_return=evals[-1] if evals else None)
    final = run.logdir / FINAL_EVAL
    if final.is_file():
        try:
            out["final_eval"] = json.loads(final.read_text())["eval_return"]
        except (OSError, ValueError, KeyError):
            pass
    return out


# --- the runner ------------------------------------------------------------------------------------


def _cluster(address: str | None, say: Callable[[str], None]) -> tuple[str, int, bool]:
    """(address, CPUs, started here): join `address`/RAY_ADDRESS, else start a local cluster."""
    from workers.cluster import connect

    started = connect(address, os.cpu_count() or 1)
    import ray

    cpus = int(ray.cluster_resources().get("CPU", 0))
    gcs = ray.get_runtime_context().gcs_address
    say(f"sweep: Ray cluster at {gcs} with {cpus} CPUs ({'started here' if started else 'joined'})")
    return gcs, cpus, started


@dataclass
class _Running:
    run: RunSpec
    process: subprocess.Popen
    log: Any
    started: float
    status: str
    start_steps: int = 0
    signalled: bool = False


def _duration(seconds: float) -> str:
    if seconds < 60:
        return "under a minute"
    if seconds < 5400:
        return f"about {seconds / 60:.0f} min"
    return f"about {seconds / 3600:.1f} h"


def time_left(left: Sequence[tuple[str, str, int]], timed: dict[tuple[str, str], Sequence[float]], concurrent: int) -> str:
    """How long the runs in `left` (task, algorithm, steps still to run) take at the pace of the
    runs this sweep finished, `timed` ((task, algorithm) -> their total wall seconds and steps, with
    `concurrent` runs sharing the CPUs as they will): the total over `concurrent` slots, and at
    least the longest run, which no slot shares. A run's pace is its algorithm's on its task (CMA-ES
    steps Ant-v5 a third slower than ARS), else its task's over the algorithms timed. Tasks with no
    finished run yet are named, not guessed: a task's steps can cost several times another's
    (Ant-v5 about 6 times HalfCheetah-v5's)."""
    per_task: dict[str, list[float]] = {}
    for (task, _), (seconds, steps) in timed.items():
        total = per_task.setdefault(task, [0.0, 0.0])
        total[0] += seconds
        total[1] += steps
    pace = {key: seconds / steps for key, (seconds, steps) in [*timed.items(), *per_task.items()]}
    untimed = list(dict.fromkeys(task for task, _, steps in left if steps > 0 and task not in pace))
    each = [max(0, steps) * pace.get((task, algo), pace[task]) for task, algo, steps in left if task in pace]
    seconds = max(sum(each) / max(1, concurrent), max(each, default=0.0))
    if not untimed:
        return f"{_duration(seconds)} left at this sweep's pace"
    known = f"{_duration(seconds)} for the timed tasks, plus " if seconds > 0 else ""
    them = "it" if len(untimed) == 1 else "them"
    return f"{known}{', '.join(untimed)}, not timed yet (no run of {them} finished in this sweep)"


def _format_row(run: RunSpec, status: str, info: dict[str, Any], seconds: float | None) -> str:
    final = info["final_eval"] if info["final_eval"] is not None else info["eval_return"]
    final_text = f"{final:10.1f}" if final is not None else f"{'-':>10s}"
    took = f"{seconds:7.0f} s" if seconds is not None else f"{'':9s}"
    return f"{status:9s} {run.display:52s} {info['iterations']:6d} it. {info['timesteps']:11,d} steps  eval {final_text}  {took}"


def sweep(spec: Spec, root: Path, only: Sequence[str] = (), max_concurrent: int | None = None, workers_per_run: int = 1,
          address: str | None = None, dry_run: bool = False, say: Callable[[str], None] = print) -> int:
    """Run the spec's runs; returns 0 when every selected run finished, 1 if some failed or were
    being trained by another process (their logdir's lock), 128+n on a signal."""
    runs = [r for r in spec.runs(root) if not only or any(fnmatch.fnmatch(r.name, p) or fnmatch.fnmatch(r.display, p) for p in only)]
    if not runs:
        raise ConfigError(f"no run of {spec.name} matches --only {' '.join(only)}; names look like {spec.runs(root)[0].name}")
    statuses = {r.logdir: run_status(r) for r in runs}
    todo = [r for r in runs if statuses[r.logdir] != "finished"]
    included = sum(r.included for r in runs)
    say(f"sweep {spec.name}: {len(runs)} runs selected{f' ({included} included from other specs)' if included else ''}, "
        f"{len(runs) - len(todo)} finished, {len(todo)} to run "
        f"({sum(statuses[r.logdir] in ('resume', 'extend') for r in todo)} resume from a checkpoint); logdirs under {root / spec.name}"
        + (f" (included runs: under {root}/<their spec>)" if included else ""))
    for r in runs:
        if statuses[r.logdir] != "new":
            drift = config_drift(r)
            if drift:
                say(f"sweep: note: {r.display} was configured with {', '.join(drift)}, not as the spec resolves it today; "
                    f"it {'stays' if statuses[r.logdir] == 'finished' else 'continues'} as configured (remove its logdir to run it anew)")
    if dry_run:
        for r in runs:
            say(f"  {statuses[r.logdir]:9s} {r.display}   meps-dist train {' '.join(r.train_args())}")
        return 0
    if not todo:
        return 0
    if workers_per_run < 1:
        raise ConfigError(f"--workers-per-run must be >= 1, got {workers_per_run}")
    gcs, cpus, started = _cluster(address, say)
    if cpus < workers_per_run:
        raise MepsError(f"the cluster has {cpus} CPUs, fewer than --workers-per-run {workers_per_run}")
    limit = max(1, cpus // workers_per_run)
    concurrent = min(max_concurrent or limit, limit)
    if max_concurrent and max_concurrent > limit:
        say(f"sweep: --max-concurrent {max_concurrent} would oversubscribe {cpus} CPUs at {workers_per_run} worker(s) a run; using {limit}")
    say(f"sweep: {concurrent} run(s) at a time, {workers_per_run} Ray worker(s) each")

    from meps_dist.engine.run_dir import lock_holder

    env = dict(os.environ)
    env.pop("RAY_ADDRESS", None)  # the children join through --ray-address
    cli = [sys.executable, "-m", "commands.cli"]
    pending = list(todo)
    running: dict[int, _Running] = {}
    done: list[str] = []
    failed: list[str] = []
    busy: list[str] = []
    stop: list[int] = []
    previous = {}
    timed: dict[tuple[str, str], list[float]] = {}  # (task, algo) -> [wall seconds, steps] of the runs finished here

    def progress() -> str:
        left = [(j.run.env_id, j.run.algo, j.run.timesteps - run_summary(j.run)["timesteps"]) for j in running.values()]
        left += [(r.env_id, r.algo, r.timesteps - (run_summary(r)["timesteps"] if statuses[r.logdir] in ("resume", "extend") else 0))
                 for r in pending]
        return (f"sweep: {len(done)} of {len(todo)} done{f', {len(failed)} failed' if failed else ''}"
                f"{f', {len(busy)} busy' if busy else ''}, {len(running)} running, {len(pending)} waiting; "
                f"{time_left(left, timed, concurrent)}")

    def on_signal(signum, _frame):
        if not stop:
            say(f"sweep: {signal.Signals(signum).name}: stopping the running runs (they checkpoint); rerun the same "
                f"command to resume")
        stop.append(signum)
        for job in running.values():
            if job.process.poll() is None and not job.signalled:
                job.process.send_signal(signal.SIGTERM)
                job.signalled = True

    for sig in (signal.SIGINT, signal.SIGTERM):
        previous[sig] = signal.signal(sig, on_signal)
    try:
        while (pending and not stop) or running:  # after a signal: wait for the running runs, start no more
            while pending and len(running) < concurrent and not stop:
                run = pending.pop(0)
                holder = lock_holder(run.logdir)
                if holder:  # another sweep or train has it (an included run, say): leave it be
                    busy.append(run.display)
                    say(f"busy      {run.display} ({holder} is training it; left alone)")
                    continue
                status = run_status(run)
                if status == "finished":  # another process finished it since the sweep looked: keep it
                    done.append(run.display)
                    say(f"finished  {run.display} (by another process since this sweep started; left alone)")
                    continue
                run.logdir.mkdir(parents=True, exist_ok=True)
                start_steps = 0
                if status in ("resume", "extend"):
                    args = ["train", "--resume", str(run.logdir), "--timesteps", str(run.timesteps)]
                    start_steps = run_summary(run)["timesteps"]
                else:
                    args = ["train", *run.train_args(), "--overwrite"]
                args += ["--executor", "ray", "--workers", str(workers_per_run), "--ray-address", gcs, "--quiet"]
                log = open(run.logdir / "train.log", "a")
                log.write(f"\n# {time.strftime('%Y-%m-%d %H:%M:%S')} sweep {spec.name}: meps-dist {' '.join(args)}\n")
                log.flush()
                process = subprocess.Popen(cli + args, stdout=log, stderr=subprocess.STDOUT, env=env, start_new_session=True)
                running[process.pid] = _Running(run, process, log, time.monotonic(), status, start_steps)
                say(f"start     {run.display} ({status})")
            time.sleep(0.5)
            for pid, job in list(running.items()):
                rc = job.process.poll()
                if rc is None:
                    if stop and not job.signalled:  # started as the signal came
                        job.process.send_signal(signal.SIGTERM)
                        job.signalled = True
                    continue
                job.log.close()
                del running[pid]
                info = run_summary(job.run)
                seconds = time.monotonic() - job.started
                if rc == 0:
                    done.append(job.run.display)
                    say(_format_row(job.run, "done", info, seconds))
                    if info["timesteps"] > job.start_steps:  # the pace: total seconds over total steps
                        total = timed.setdefault((job.run.env_id, job.run.algo), [0.0, 0])
                        total[0] += seconds
                        total[1] += info["timesteps"] - job.start_steps
                elif stop:
                    say(_format_row(job.run, "stopped", info, seconds))
                else:
                    failed.append(job.run.display)
                    tail = (job.run.logdir / "train.log").read_text().strip().splitlines()[-3:]
                    say(_format_row(job.run, "failed", info, seconds) + f"  (exit {rc}; {job.run.logdir / 'train.log'}: "
                        + " / ".join(tail) + ")")
                if not stop and (pending or running):
                    say(progress())
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
        for job in running.values():  # only on an exception here: end the children we started
            if job.process.poll() is None:
                job.process.terminate()
                job.process.wait(timeout=60)
        if started:
            from workers.cluster import shutdown

            shutdown()
    say(summary_table(spec, runs))
    if stop:
        return 128 + stop[0]
    if failed:
        say(f"sweep: {len(failed)} run(s) failed: {', '.join(failed)}; their train.log says why; rerun to retry them")
    if busy:
        say(f"sweep: {len(busy)} run(s) were being trained by another process: {', '.join(busy)}; rerun once it ends")
    return 1 if failed or busy else 0


def summary_table(spec: Spec, runs: Sequence[RunSpec]) -> str:
    lines = [f"sweep {spec.name}: {len(runs)} runs (eval: the final mean's evaluation, else the last one)"]
    for run in runs:
        info = run_summary(run)
        status = run_status(run)
        status = {"new": "not run", "resume": "partial", "extend": "partial"}.get(status, status)
        lines.append(_format_row(run, status, info, None))
    return "\n".join(lines)


def add_parser(sub) -> None:
    sweep = sub.add_parser(
        "sweep", help="run every run of an experiment spec on a Ray cluster",
        description="Run every (task, algorithm, override, seed) of an experiment spec (experiments/specs/*.toml) as "
        "`meps-dist train` runs on one Ray cluster (RAY_ADDRESS or --ray-address, else a local one), as many at once as "
        "its CPUs allow, each into ROOT/SPEC/RUN. Rerunning resumes: finished runs are skipped, interrupted ones "
        "continue from their checkpoint.",
    )
    sweep.add_argument("spec", metavar="SPEC", help="an experiment spec, e.g. experiments/specs/fig2.toml")
    sweep.add_argument("--only", action="append", default=[], metavar="PATTERN", help="only runs whose name matches this glob, e.g. 'Swimmer-v5__*' (repeatable)")
    sweep.add_argument("--max-concurrent", type=int, default=None, metavar="K", help="runs at a time (default: the cluster's CPUs / --workers-per-run)")
    sweep.add_argument("--workers-per-run", type=int, default=1, metavar="W", help="Ray workers of each run (default 1)")
    sweep.add_argument("--root", default="experiments/runs", metavar="DIR", help="where run directories go (default experiments/runs)")
    sweep.add_argument("--ray-address", default=None, metavar="HOST:PORT", help="the cluster to use (default RAY_ADDRESS, else a local cluster)")
    sweep.add_argument("--dry-run", action="store_true", help="list the runs, their state and their commands; run nothing")


def cmd_sweep(args: argparse.Namespace) -> int:
    if args.max_concurrent is not None and args.max_concurrent < 1:
        raise MepsError(f"--max-concurrent must be >= 1, got {args.max_concurrent}")
    spec = load_spec(args.spec)
    return sweep(spec, Path(args.root), args.only, args.max_concurrent, args.workers_per_run, args.ray_address,
                 args.dry_run, say=lambda m: print(m, flush=True))
