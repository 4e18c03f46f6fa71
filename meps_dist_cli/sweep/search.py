"""`meps-dist tune`: a hyperparameter search over a spec's [search] space on Ray Tune.

Each trial is a real training run of the spec's one [[runs]] entry on its one task and seed, with
one draw of the [search] values on top of the entry's fixed `set`, into ROOT/NAME/RUN like a
sweep's runs (trials.py: same learner, same placement). Tune's own random search draws the
configurations (seeded by the spec's seed, so a rerun draws the same ones and finds their run
directories: finished trials are read back, interrupted ones resume), and ASHA stops the trials
whose evaluation return (the mean of their last 10 evaluations) trails at its rungs (in
environment steps). The best configuration among
the trials that spent the whole budget, by the mean of their last 10 evaluations (the report's
`final`), is printed as a `meps-dist train` command and written as a spec (best.toml) that runs it
on 5 seeds with `meps-dist sweep`.

Optuna's samplers (TPE) would need the optuna package; with searches of tens of trials Tune's
random search with ASHA is the standard baseline (Li et al. 2020) and needs nothing more.
"""

from __future__ import annotations

import csv
import dataclasses
import hashlib
import json
import math
import time
from pathlib import Path
from typing import Any, Callable

from meps_dist_cli.sweep import trials
from meps_dist_cli.sweep.runner import (
    StopFile,
    _cluster,
    _concurrency,
    _stopper,
    run_trials,
    trial_resources,
    tune_callback,
    tune_error,
)
from meps_dist_cli.sweep.spec import RunSpec, Spec, _format_value
from meps_dist_cli.sweep.status import run_status
from meps_dist.errors import ConfigError, MepsError

FINAL_EVALS = 10  # the report's `final`: the mean of the last 10 evaluations
REPORT_EVERY_S = 30.0  # a trial's progress report between ASHA's rungs
METRIC, TIME_ATTR = "eval_return", "env_steps"
CUT, CUT_OUTCOME = "asha_cut.json", "cut"  # the file in a run directory that says ASHA stopped it, and where


def check_search(spec: Spec) -> RunSpec:
    """The spec's base run (one task, one entry, one seed), every [search] key and bound checked
    against the algorithm's configuration before anything runs."""
    from meps_dist.config.resolve import resolve

    if not spec.search:
        raise ConfigError(
            f"{spec.path}: `meps-dist tune` needs a [search] table, e.g. [search] alpha = "
            f"{{ log_uniform = [0.001, 1.0] }}"
        )
    if len(spec.budget) != 1 or len(spec.entries) != 1 or len(spec.seeds) != 1 or spec.includes:
        raise ConfigError(
            f"{spec.path}: a search trains one [[runs]] entry on one task and one seed (it has "
            f"{len(spec.entries)} entries, {len(spec.budget)} tasks, {len(spec.seeds)} seeds"
            f"{', includes' if spec.includes else ''}); run the best configuration on more seeds "
            f"with `meps-dist sweep` on the best.toml it writes"
        )
    (base,) = spec.own_runs(Path("."))
    for key, dist in spec.search.items():
        ((kind, values),) = dist.items()
        for value in values if kind == "choice" else values[:2]:
            try:
                resolve(
                    base.algo,
                    base.env_id,
                    base.preset,
                    [*base.overrides, f"{key}={_format_value(value)}"],
                    timesteps=base.timesteps,
                )
            except MepsError as exc:
                raise ConfigError(f"{spec.path}: [search] {key} = {value!r}: {exc}") from None
    return base


def param_space(search: dict[str, dict[str, list]]) -> dict[str, Any]:
    from ray import tune

    make = {
        "log_uniform": lambda v: tune.loguniform(v[0], v[1]),
        "uniform": lambda v: tune.uniform(v[0], v[1]),
        "integer": lambda v: tune.randint(v[0], v[1] + 1),
        "choice": lambda v: tune.choice(v),
    }
    return {key: make[kind](values) for key, dist in search.items() for kind, values in dist.items()}


def _rounded(value: Any) -> Any:
    """A drawn float to 4 significant digits (what a command line and a table carry)."""
    return float(f"{value:.4g}") if isinstance(value, float) else value


def trial_run(base: RunSpec, root: Path, spec_name: str, index: int, drawn: dict[str, Any]) -> RunSpec:
    """The run of trial `index`: the base run with the drawn values, named by index and values."""
    values = tuple((k, _rounded(v)) for k, v in drawn.items())
    tag = hashlib.sha1(json.dumps(values).encode()).hexdigest()[:6]
    name = "__".join([base.env_id.replace("/", "-"), base.algo, f"trial{index:03d}-{tag}", f"s{base.seed}"])
    return dataclasses.replace(
        base,
        name=name,
        logdir=root / spec_name / name,
        grid=values,
        overrides=(*base.overrides, *(f"{k}={_format_value(v)}" for k, v in values)),
        label=" ".join(f"{k}={v}" for k, v in values),
    )


def rung_levels(grace: int, factor: int, budget: int) -> list[int]:
    """ASHA's rungs in environment steps: grace * factor**k below the budget (one bracket)."""
    return [grace * factor**k for k in range(64) if grace * factor**k < budget]


def search_trial(
    config: dict, base: RunSpec, root: str, spec_name: str, workers: int, stop_file: str, rungs: list[int]
) -> dict:
    """The search's Tune trainable: train one drawn configuration, reporting its evaluations.

    A report is a round trip to Tune's driver that the training waits on (Tune's function API),
    so a trial reports at ASHA's rungs, where a decision is taken, and otherwise at most every
    REPORT_EVERY_S for the progress table: reporting every iteration made a trial on a cheap task
    (InvertedDoublePendulum-v5, a few hundred iterations) take 3 times as long. The metric is the
    mean of the last 10 evaluations, the report's `final`, less noisy than one evaluation."""
    from meps_dist.engine.run_dir import RunDir
    from ray import tune

    index = int(tune.get_context().get_trial_id().rsplit("_", 1)[-1])
    run = trial_run(base, Path(root), spec_name, index, config)
    evals: dict[int, float] = {}  # by iteration: a resumed run trains again the rows after its checkpoint
    due = list(rungs)
    last = [time.monotonic()]
    status = run_status(run)

    def report(row: dict, replay: bool = False) -> None:
        if row.get("eval_return") is None:
            return
        evals[row["iteration"]] = row["eval_return"]
        # NOTE: not the budget's last row: a STOP from ASHA there would end the trial before its
        # final checkpoint and evaluation; the trial's return value reports it instead
        if row["timesteps"] >= run.timesteps:
            return
        at_rung = bool(due) and row["timesteps"] >= due[0]
        while due and row["timesteps"] >= due[0]:
            due.pop(0)
        if at_rung or (not replay and time.monotonic() - last[0] >= REPORT_EVERY_S):
            recent = [evals[i] for i in sorted(evals)[-FINAL_EVALS:]]
            tune.report({TIME_ATTR: row["timesteps"], METRIC: _mean(recent), "run": run.name})
            last[0] = time.monotonic()

    if status == "finished" or (run.logdir / CUT).is_file():
        # a rerun: what the trial reported then, for ASHA to rank again; a trial ASHA cut stays cut
        # (trained on, it would be judged only at a later rung, and might finish)
        for row in RunDir(run.logdir).metrics():
            report(row, replay=True)
        outcome = {"outcome": trials.DONE if status == "finished" else CUT_OUTCOME}
    else:
        if status in ("resume", "extend"):  # the rows so far count towards the metric and the rungs passed
            for row in RunDir(run.logdir).metrics():
                report(row, replay=True)
        outcome = trials.train_run(run, workers, stop_file, on_row=report, command_note=f"tune {spec_name}")
    info = final_of(run)
    result = {**outcome, "run": run.name, TIME_ATTR: info["timesteps"]}
    if info["final"] is not None:  # (ASHA takes a result without the metric as no news)
        result[METRIC] = info["final"]
    return result


def _mean(values: list[float]) -> float:
    return sum(values) / len(values)


def final_of(run: RunSpec) -> dict[str, Any]:
    """A trial's steps, last evaluation and final (the mean of its last 10 evaluations)."""
    from meps_dist.engine.run_dir import RunDir

    try:
        rows = RunDir(run.logdir).metrics()
    except (OSError, ValueError):
        rows = []
    evals = [r["eval_return"] for r in rows if r.get("eval_return") is not None]
    return {
        "timesteps": rows[-1]["timesteps"] if rows else 0,
        "last_eval": evals[-1] if evals else None,
        "final": _mean(evals[-FINAL_EVALS:]) if evals else None,
        "finished": RunDir(run.logdir).finished(),
    }


def _score(row: dict[str, Any]) -> float:
    final = row["final"]
    return final if final is not None and math.isfinite(final) else -math.inf


def write_results(
    spec: Spec, base: RunSpec, rows: list[dict[str, Any]], out: Path, command: str, incomplete: str | None = None
) -> tuple[dict | None, str]:
    """results.csv, results.md and best.toml in `out`; returns the best row and its train command.
    An incomplete search (`incomplete` says why) gets its table and no best."""
    out.mkdir(parents=True, exist_ok=True)
    keys = list(spec.search)
    rows = sorted(rows, key=lambda r: (not r["finished"], -_score(r)))
    with open(out / "results.csv", "w", newline="") as fh:
        writer = csv.DictWriter(fh, ["trial", *keys, "timesteps", "finished", "last_eval", "final", "run"])
        writer.writeheader()
        for r in rows:
            writer.writerow({k: r[k] for k in writer.fieldnames})
    best = None if incomplete else next((r for r in rows if r["finished"] and _score(r) > -math.inf), None)
    fmt = lambda v: "-" if v is None else f"{v:,.1f}"  # noqa: E731
    lines = [
        f"# {spec.name}: {base.algo} on {base.env_id}, {len(rows)} trials",
        "",
        f"Written by `{command}`. Each trial is a training run of {base.timesteps:,} steps (seed {base.seed}) "
        f"with the values drawn; ASHA stopped the trials that trailed at its rungs (`finished` no). `final` is "
        f"the mean of a run's last {FINAL_EVALS} evaluations, as in `meps-dist report`; the best is the finished "
        f"trial with the highest. Fixed settings: preset {base.preset or 'none'}"
        f"{', ' + ', '.join(base.overrides) if base.overrides else ''}.",
        "",
        "| trial | " + " | ".join(keys) + " | steps | finished | last eval | final |",
        "|---:|" + "---:|" * len(keys) + "---:|---|---:|---:|",
    ]
    for r in rows:
        lines.append(
            f"| {r['trial']} | "
            + " | ".join(str(r[k]) for k in keys)
            + f" | {r['timesteps']:,} | {'yes' if r['finished'] else 'no'} | {fmt(r['last_eval'])} | {fmt(r['final'])} "
            "|"
        )
    train = ""
    if best is not None:
        sets = " ".join(f"--set {k}={_format_value(best[k])}" for k in keys)
        fixed = " ".join(f"--set {o}" for o in base.overrides)
        train = (
            f"meps-dist train --algo {base.algo} --env {base.env_id}"
            + (f" --preset {base.preset}" if base.preset else "")
            + f" --timesteps {base.timesteps}"
            + (f" {fixed}" if fixed else "")
            + f" {sets}"
        )
        lines += [
            "",
            f"Best: trial {best['trial']}, final {fmt(best['final'])}:",
            "",
            f"    {train}",
            "",
            "On 5 seeds: `meps-dist sweep best.toml` (written beside this file).",
        ]
        entry_set = {**{o.split("=", 1)[0]: o.split("=", 1)[1] for o in base.overrides}, **{k: best[k] for k in keys}}
        toml = (
            [
                f"# The best of {len(rows)} trials of `{command}`: trial {best['trial']}, final {fmt(best['final'])}",
                f"# at {base.timesteps:,} steps on seed {base.seed}. A spec: `meps-dist sweep best.toml` runs it on 5 "
                "seeds.",
                f'name = "{spec.name}-best"',
                f'description = "the best configuration of {spec.name}"',
                "seeds = [1, 2, 3, 4, 5]",
            ]
            + ([f'preset = "{base.preset}"'] if base.preset else [])
            + [
                "",
                "[budget]",
                f'"{base.env_id}" = {base.timesteps}',
                "",
                "[[runs]]",
                f'algo = "{base.algo}"',
                "set = { "
                + ", ".join(
                    f"{k} = {json.dumps(v) if not isinstance(v, str) else _toml_value(v)}" for k, v in entry_set.items()
                )
                + " }",
            ]
        )
        (out / "best.toml").write_text("\n".join(toml) + "\n")
    elif incomplete:
        lines += ["", f"**Incomplete** ({incomplete}): no best configuration yet; rerun the command to continue."]
    else:
        lines += ["", "No trial spent the whole budget: no best configuration."]
    (out / "results.md").write_text("\n".join(lines) + "\n")
    return best, train


def _toml_value(text: str) -> str:
    """A --set value (a string) as TOML: a number or boolean as itself, else quoted."""
    try:
        return json.dumps(json.loads(text))
    except ValueError:
        return json.dumps(text)


def search(
    spec: Spec,
    root: Path,
    out: Path | None,
    workers_per_run: int = 1,
    max_concurrent: int | None = None,
    address: str | None = None,
    say: Callable[[str], None] = print,
    command: str = "meps-dist tune",
) -> int:
    from workers.cluster import use_loopback_unless_joining

    # NOTE: before the first `import ray`, which reads it: imported first, a join of a head on
    # 127.0.0.1 looked for the GCS at this host's network address and waited there forever
    use_loopback_unless_joining(address)
    from ray import tune
    from ray.tune.schedulers import ASHAScheduler
    from ray.tune.search.basic_variant import BasicVariantGenerator

    base = check_search(spec)
    root = root.resolve()  # a trial's cwd is Tune's
    samples = spec.tune.get("samples", 8)
    grace = spec.tune.get("grace_timesteps", max(1, base.timesteps // 9))
    factor = spec.tune.get("reduction_factor", 3)
    if grace > base.timesteps:
        raise ConfigError(f"{spec.path}: [tune] grace_timesteps {grace:,} is more than the budget {base.timesteps:,}")
    say(
        f"tune {spec.name}: {samples} trials of {base.algo} on {base.env_id} ({base.timesteps:,} steps, seed "
        f"{base.seed}) "
        f"over {', '.join(spec.search)}; ASHA on {METRIC} from {grace:,} steps, keeping 1/{factor} at each rung; "
        f"logdirs under {root / spec.name}"
    )
    _, cpus, started = _cluster(address, say, "tune")
    try:
        concurrent = _concurrency(cpus, workers_per_run, max_concurrent, say, "tune", "trial(s)")
        with StopFile(say, "tune") as stop:
            reporter = _SearchReporter(base, root, spec.name, say, stop)
            trainable = tune.with_parameters(
                search_trial,
                base=base,
                root=str(root),
                spec_name=spec.name,
                workers=workers_per_run,
                stop_file=stop.path,
                rungs=rung_levels(grace, factor, base.timesteps),
            )
            scheduler = ASHAScheduler(
                time_attr=TIME_ATTR,
                metric=METRIC,
                mode="max",
                max_t=base.timesteps,
                grace_period=grace,
                reduction_factor=factor,
            )
            try:
                run_trials(
                    trainable,
                    trial_resources(workers_per_run),
                    param_space(spec.search),
                    concurrent,
                    # NOTE: no actor reuse: a trial ASHA cuts unwinds (its stop checkpoint)
                    # while Tune would already hand its actor to the next trial
                    [tune_callback(reporter)],
                    _stopper(reporter),
                    f"tune-{spec.name}",
                    reuse_actors=False,
                    num_samples=samples,
                    scheduler=scheduler,
                    search_alg=BasicVariantGenerator(max_concurrent=concurrent, random_state=base.seed),
                )
            except KeyboardInterrupt:
                say("tune: stopped at once; each trial's last checkpoint stands; rerun the same command to continue")
    finally:
        if started:
            from workers.cluster import shutdown

            shutdown()
    rows = [
        dict(trial=i, **{k: v for k, v in run.grid}, run=run.name, **final_of(run))
        for i, run in sorted(reporter.runs.items())
    ]
    where = out or root / spec.name
    missing = [] if stop.set else [f"trial {i}: {why}" for i, why in sorted(reporter.failed.items())]
    if len(rows) < samples and not stop.set:
        missing.append(f"{samples - len(rows)} trial(s) never started")
    if stop.set or missing:  # a partial search: its table, but no best that the rest could beat
        write_results(spec, base, rows, where, command, incomplete="; ".join(missing) or "stopped by a signal")
        say(
            f"tune {spec.name}: incomplete ({'; '.join(missing) or 'stopped by a signal'}); {len(rows)} trials in "
            f"{where / 'results.md'}, no best.toml; rerun the same command to continue"
        )
        return 128 + stop.signals[0] if stop.set else 1
    best, train = write_results(spec, base, rows, where, command)
    say(
        f"tune {spec.name}: {len(rows)} trials, {sum(r['finished'] for r in rows)} spent the whole budget; "
        f"results in {where / 'results.md'}"
    )
    if best is None:
        say("tune: no trial spent the whole budget, so there is no best configuration; rerun to continue the trials")
        return 1
    say(
        f"tune: best: trial {best['trial']}, final eval return {best['final']:,.1f}:\n  {train}\n"
        f"  (and on 5 seeds: meps-dist sweep {where / 'best.toml'})"
    )
    return 0


class _SearchReporter:
    """The search's lines as trials start and end; the runs the trials trained, by trial index."""

    def __init__(self, base: RunSpec, root: Path, spec_name: str, say: Callable[[str], None], stop: StopFile):
        self.base, self.root, self.spec_name, self.say, self.stop = base, root, spec_name, say, stop
        self.runs: dict[int, RunSpec] = {}
        self.started: set[int] = set()  # the trials training now (the stop rule waits for them)
        self.failed: dict[int, str] = {}  # trial -> why

    def run_of(self, trial) -> tuple[int, RunSpec]:
        index = int(trial.trial_id.rsplit("_", 1)[-1])
        run = trial_run(self.base, self.root, self.spec_name, index, trial.config)
        self.runs[index] = run
        return index, run

    def on_trial_start(self, trial) -> None:
        index, run = self.run_of(trial)
        self.started.add(index)
        if not self.stop.set:
            self.say(f"start     trial {index:3d} {run.label} ({run_status(run)})")

    def on_trial_complete(self, trial) -> None:
        index, run = self.run_of(trial)
        if index not in self.started:  # a trial the stop rule dropped before it started
            return
        self.started.discard(index)
        info, outcome = final_of(run), (trial.last_result or {}).get("outcome")
        if outcome == trials.BUSY:
            self.failed[index] = f"{run.logdir} was held by {(trial.last_result or {}).get('holder')}"
            self.say(f"busy      trial {index:3d} {run.label} ({self.failed[index]}; left alone)")
            return
        if outcome == trials.NOT_STARTED:
            return
        state = "done" if info["finished"] else "stopped" if self.stop.set else "cut"  # cut: by ASHA at a rung
        if state == "cut":  # (written here, on the driver's node, where the run directories are)
            (run.logdir / CUT).write_text(json.dumps({"timesteps": info["timesteps"]}) + "\n")
        last = f"{info['last_eval']:10.1f}" if info["last_eval"] is not None else f"{'-':>10s}"
        self.say(f"{state:9s} trial {index:3d} {run.label:60s} {info['timesteps']:11,d} steps  eval {last}")

    def on_trial_error(self, trial) -> None:
        index, run = self.run_of(trial)
        self.started.discard(index)
        log = run.logdir / "train.log"
        try:
            tail = " / ".join(log.read_text().strip().splitlines()[-3:])
        except OSError:
            tail = f"no train.log; Tune's error: {tune_error(trial)}"
        self.failed[index] = f"failed ({log})"
        self.say(f"failed    trial {index:3d} {run.label}  ({log}: {tail})")
