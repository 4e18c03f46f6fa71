"""`meps-dist report SPEC -o DIR`: the spec's figure and tables, from the runs' logs.

Per spec it writes into DIR:

- `<name>.png`: one panel per task with finished runs, one line per algorithm (and grid value), the mean over seeds
  with a band of one std, each seed's eval return smoothed by a moving average over 50
  iterations, against episodes (the paper's Fig. 2 and 3);
- `curves.csv`: the figure's lines as numbers: per task and group, the x grid, the mean and the
  std over seeds of the smoothed curves;
- `per_seed.csv`: one row per run: how far it got, its final return (the mean eval return of
  its last 10 iterations), its best eval return and the episodes it took to reach the ARS
  paper's threshold for the task, and at its start and end (first and last 10 iterations) the
  mean training episode length and, for MEPS, the entropy bonus per step (alpha times the
  per-step entropy term): falling, standing still and hopping tell themselves apart there;
- `summary.csv` and `summary.md`: per task and algorithm (and grid value), over the seeds whose
  runs finished: the final return's mean and std (the std across seeds is the stability measure the paper
  argues about), the best, and the episodes to the threshold (median over the seeds that got
  there, and how many did);
- `intervals.md` / `.csv`, `comparisons.csv` and `profile.png`: the final returns with 95%
  bootstrap intervals (mean, IQM), the spec's first run against the others (probability of
  improvement, std ratio) and a performance profile across tasks (intervals.py).

Every number comes from metrics.jsonl; runs not started yet are counted, not invented.
"""

from __future__ import annotations

import argparse
import csv
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from meps_dist_cli.sweep.spec import RunSpec, Spec
from meps_dist.engine.run_dir import RunDir

# The ARS paper's reward thresholds (Mania et al. 2018, Table 1), by task family.
THRESHOLDS = {"Swimmer": 325.0, "Hopper": 3120.0, "HalfCheetah": 3430.0, "Ant": 3580.0}
FINAL_ITERATIONS = 10


@dataclass
class RunResult:
    run: RunSpec
    label: str
    iterations: int
    timesteps: int
    episodes: int
    finished: bool
    final: float | None  # mean eval return over the last FINAL_ITERATIONS evaluated iterations
    best: float | None
    episodes_to_threshold: int | None
    rows: list  # the run's metrics, read once for the tables and the figure
    length_start: float | None = None  # mean training episode length, first FINAL_ITERATIONS iterations
    length_end: float | None = None  # ... and last
    bonus_start: float | None = None  # MEPS: alpha * the entropy term per step, first iterations
    bonus_end: float | None = None


def _window_mean(rows: Sequence[dict], value) -> float | None:
    values = [v for v in (value(r) for r in rows) if v is not None and math.isfinite(v)]
    return float(np.mean(values)) if values else None


def _bonus_per_step(row: dict) -> float | None:
    if "entropy_bonus_per_step" in row:
        return row["entropy_bonus_per_step"]
    # runs from before that metric: the mean bonus over the mean length is the same ratio
    if "entropy_bonus_mean" in row and row.get("train_episode_length"):
        return row["entropy_bonus_mean"] / row["train_episode_length"]
    return None


def threshold_of(env_id: str) -> float | None:
    from meps_dist.config.presets import task_family

    return THRESHOLDS.get(task_family(env_id))


def collect(spec: Spec, root: Path) -> list[RunResult]:
    from meps_dist_cli.sweep.status import run_status

    out = []
    for run in spec.runs(root):
        try:
            rows = RunDir(run.logdir).metrics() if (run.logdir / "metrics.jsonl").is_file() else []
        except (OSError, ValueError):
            rows = []
        evaluated = [r for r in rows if r.get("eval_return") is not None]
        returns = [r["eval_return"] for r in evaluated]
        threshold = threshold_of(run.env_id)
        reached = next(
            (r["episodes"] for r in evaluated if threshold is not None and r["eval_return"] >= threshold), None
        )
        out.append(
            RunResult(
                run=run,
                label=run.label + (f" ({run.spec})" if run.included else ""),
                iterations=rows[-1]["iteration"] if rows else 0,
                timesteps=rows[-1]["timesteps"] if rows else 0,
                episodes=rows[-1]["episodes"] if rows else 0,
                finished=run_status(run) == "finished" and bool(rows) and rows[-1]["timesteps"] >= run.timesteps,
                final=float(np.mean(returns[-FINAL_ITERATIONS:])) if returns else None,
                best=float(max(returns)) if returns else None,
                episodes_to_threshold=reached,
                rows=rows,
                length_start=_window_mean(rows[:FINAL_ITERATIONS], lambda r: r.get("train_episode_length")),
                length_end=_window_mean(rows[-FINAL_ITERATIONS:], lambda r: r.get("train_episode_length")),
                bonus_start=_window_mean(rows[:FINAL_ITERATIONS], _bonus_per_step),
                bonus_end=_window_mean(rows[-FINAL_ITERATIONS:], _bonus_per_step),
            )
        )
    return out


def _value_order(label: str) -> tuple:
    """'meps n_draws=2' sorts before 'meps n_draws=10': grid values compare as numbers."""
    out = []
    for part in label.split()[1:]:
        value = part.partition("=")[2]
        try:
            out.append((0, float(value), ""))
        except ValueError:
            out.append((1, 0.0, part))
    return tuple(out)


def summarize(results: Sequence[RunResult]) -> list[dict[str, Any]]:
    """One row per task and group, tasks and algorithms in the spec's order, grid values ascending."""
    groups: dict[tuple[str, str], list[RunResult]] = {}
    for r in results:
        groups.setdefault((r.run.env_id, r.label), []).append(r)
    tasks = list(dict.fromkeys(env_id for env_id, _ in groups))
    bases = list(dict.fromkeys(label.split()[0] for _, label in groups))
    order = sorted(groups, key=lambda g: (tasks.index(g[0]), bases.index(g[1].split()[0]), _value_order(g[1])))
    rows = []
    for env_id, label in order:
        members = groups[(env_id, label)]
        # NOTE: only finished runs enter the statistics: a run halfway through its budget is not
        # comparable; per_seed.csv lists every run with how far it got
        ran = [m for m in members if m.finished and m.final is not None]
        finals = np.array([m.final for m in ran], dtype=np.float64)
        reached = [m.episodes_to_threshold for m in ran if m.episodes_to_threshold is not None]
        rows.append(
            {
                "task": env_id,
                "run": label,
                "seeds": len(members),
                "seeds_finished": len(ran),
                "seeds_partial": sum(m.final is not None and not m.finished for m in members),
                "budget_steps": members[0].run.timesteps,
                "mean_steps": int(np.mean([m.timesteps for m in ran])) if ran else None,
                "final_mean": float(finals.mean()) if ran else None,
                # across seeds (numpy's population std); one seed has no spread to measure, not a spread of 0
                "final_std": float(finals.std()) if len(ran) >= 2 else None,
                "final_min": float(finals.min()) if ran else None,
                "final_max": float(finals.max()) if ran else None,
                "best": float(max(m.best for m in ran)) if ran else None,
                "threshold": threshold_of(env_id),
                "seeds_reaching_threshold": len(reached),
                "median_episodes_to_threshold": float(np.median(reached)) if reached else None,
                "episode_length_start": _window_mean(ran, lambda m: m.length_start),
                "episode_length_end": _window_mean(ran, lambda m: m.length_end),
                "entropy_bonus_per_step_start": _window_mean(ran, lambda m: m.bonus_start),
                "entropy_bonus_per_step_end": _window_mean(ran, lambda m: m.bonus_end),
            }
        )
    return rows


def _fmt(value: Any, digits: int = 1) -> str:
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "-"
    if isinstance(value, float):
        return f"{value:,.{digits}f}"
    if isinstance(value, int):
        return f"{value:,d}"
    return str(value)


def _write_csv(path: Path, rows: Sequence[dict[str, Any]]) -> None:
    with open(path, "w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=list(rows[0]))
        writer.writeheader()
        for row in rows:
            writer.writerow({k: ("" if v is None else v) for k, v in row.items()})


def markdown(spec: Spec, summary: Sequence[dict[str, Any]], command: str) -> str:
    lines = [
        f"# {spec.name}: {spec.description}".rstrip(": "),
        "",
        f"Written by `{command}` from the runs' metrics.jsonl, over the seeds whose runs finished their "
        f"budget (partial runs are counted, not used). *final*: mean eval return of a seed's last "
        f"{FINAL_ITERATIONS} iterations, then mean and std over seeds (the std across seeds is the stability "
        "measure; none for one seed); *best*: the highest eval return of any seed at any iteration; *threshold*: the "
        "ARS paper's, "
        f"with the median episodes the seeds that reached it took; *episode length* and *bonus per step*: the "
        f"mean training episode length and MEPS's entropy bonus per step (alpha times the per-step term, before any "
        f"baseline) over the first and the last {FINAL_ITERATIONS} iterations, averaged over seeds. Per-run numbers: "
        "per_seed.csv."
        + "".join(
            f" Rows marked ({other.name}) are runs of {other.path.name}, which this spec includes ({', '.join(only)})."
            for other, only in spec.includes
        ),
        "",
        "| task | run | seeds finished / all (partial) | steps per run (budget) | final mean | final std | final min "
        ".. "
        "max | best | threshold | reached | median episodes to it | episode length start -> end | bonus per step "
        "start -> end |",
        "|---|---|---|---|---:|---:|---|---:|---:|---|---:|---|---|",
    ]
    for r in summary:
        lines.append(
            f"| {r['task']} | {r['run']} | {r['seeds_finished']} / {r['seeds']} ({r['seeds_partial']}) | "
            f"{_fmt(r['mean_steps'])} ({_fmt(r['budget_steps'])}) | {_fmt(r['final_mean'])} | {_fmt(r['final_std'])} | "
            f"{_fmt(r['final_min'])} .. {_fmt(r['final_max'])} | {_fmt(r['best'])} | {_fmt(r['threshold'], 0)} | "
            f"{r['seeds_reaching_threshold']}/{r['seeds_finished']} | {_fmt(r['median_episodes_to_threshold'], 0)} | "
            f"{_fmt(r['episode_length_start'], 0)} -> {_fmt(r['episode_length_end'], 0)} | "
            f"{_fmt(r['entropy_bonus_per_step_start'], 2)} -> {_fmt(r['entropy_bonus_per_step_end'], 2)} |"
        )
    return "\n".join(lines) + "\n"


def report(spec: Spec, root: Path, out: Path, command: str, say=print) -> dict[str, Path]:
    from meps_dist.errors import LogdirError
    from meps_dist_cli.plots import RunData, mean_curves, plot_runs

    results = collect(spec, root)
    ran = [r for r in results if r.finished and r.final is not None]
    if not ran:
        raise LogdirError(
            f"no run of {spec.name} has finished yet under {root / spec.name}; run `meps-dist sweep {spec.path}` first"
        )
    out.mkdir(parents=True, exist_ok=True)
    per_seed = [
        {
            "run": r.run.name,
            "spec": r.run.spec,
            "task": r.run.env_id,
            "algo": r.run.algo,
            "label": r.label,
            "seed": r.run.seed,
            "finished": r.finished,
            "iterations": r.iterations,
            "timesteps": r.timesteps,
            "budget_steps": r.run.timesteps,
            "episodes": r.episodes,
            "final": r.final,
            "best": r.best,
            "threshold": threshold_of(r.run.env_id),
            "episodes_to_threshold": r.episodes_to_threshold,
            "episode_length_start": r.length_start,
            "episode_length_end": r.length_end,
            "entropy_bonus_per_step_start": r.bonus_start,
            "entropy_bonus_per_step_end": r.bonus_end,
        }
        for r in results
    ]
    summary = summarize(results)
    paths = {
        "per_seed": out / "per_seed.csv",
        "summary_csv": out / "summary.csv",
        "summary_md": out / "summary.md",
        "figure": out / f"{spec.name}.png",
    }
    _write_csv(paths["per_seed"], per_seed)
    _write_csv(paths["summary_csv"], summary)
    paths["summary_md"].write_text(markdown(spec, summary, command))
    order = [(row["task"], row["run"]) for row in summary]
    ran.sort(key=lambda r: order.index((r.run.env_id, r.label)))  # panels and legends in the table's order
    runs = []
    for r in ran:
        runs.append(RunData(r.run.logdir, RunDir(r.run.logdir).read_config(), r.rows))
    smooth = int(spec.plot.get("smooth", 50))
    x = str(spec.plot.get("x", "episodes"))
    labels = [r.label for r in ran]
    plot_runs(
        runs,
        paths["figure"],
        x=x,
        smooth=smooth,
        labels=labels,
        title=spec.plot.get("title") or f"{spec.name}: mean over seeds, band = 1 std, moving average {smooth} it.",
    )
    paths["curves"] = out / "curves.csv"
    _write_csv(
        paths["curves"],
        [
            {
                "task": c.task,
                "run": c.label,
                x: round(float(cx)),
                "mean": round(float(m), 1),
                "std": round(float(sd), 1),
                "seeds": c.runs,
            }
            for c in mean_curves(runs, labels, x, smooth)
            for cx, m, sd in zip(c.x, c.mean, c.std)
        ],
    )
    paths.update(_write_intervals(spec, results, out, command))
    say(
        f"report {spec.name}: {len(ran)} of {len(results)} runs finished; wrote "
        + ", ".join(str(p) for p in paths.values())
    )
    return paths


def _write_intervals(spec: Spec, results: Sequence[RunResult], out: Path, command: str) -> dict[str, Path]:
    """intervals.csv / .md (mean and IQM with bootstrap intervals, P(improvement), std ratios) and
    profile.png (the performance profile across tasks): meps_dist_cli/intervals.py."""
    from meps_dist_cli import intervals

    rows, comparisons = intervals.interval_rows(results), intervals.comparison_rows(results)
    if not rows:  # no task and run with intervals.MIN_SEEDS finished seeds: nothing has an interval
        return {}
    paths = {"intervals_csv": out / "intervals.csv", "intervals_md": out / "intervals.md"}
    _write_csv(paths["intervals_csv"], rows)
    if comparisons:
        paths["comparisons_csv"] = out / "comparisons.csv"
        _write_csv(paths["comparisons_csv"], comparisons)
    paths["intervals_md"].write_text(intervals.markdown(spec.name, rows, comparisons, command))
    thresholds = {r.run.env_id: threshold_of(r.run.env_id) for r in results}
    profile = intervals.profile_plot(
        results, thresholds, out / "profile.png", f"{spec.name}: performance profile, 95% bands"
    )
    if profile is not None:
        paths["profile"] = profile
    return paths


def add_parser(sub) -> None:
    report = sub.add_parser(
        "report",
        help="figures and tables of an experiment spec's runs",
        description="From the runs' logs: the Fig. 2/3-style plot, per_seed.csv, and summary.csv/.md per task and "
        "algorithm (final return mean and std over seeds, best, episodes to the ARS paper's thresholds).",
    )
    report.add_argument("spec", metavar="SPEC", help="an experiment spec")
    report.add_argument("-o", "--out", required=True, metavar="DIR", help="output directory")
    report.add_argument(
        "--root",
        default="experiments/runs",
        metavar="DIR",
        help="where the run directories are (default experiments/runs)",
    )


def cmd_report(args: argparse.Namespace) -> int:
    from meps_dist_cli.sweep.spec import load_spec

    spec = load_spec(args.spec)
    command = f"meps-dist report {args.spec} -o {args.out}" + (
        f" --root {args.root}" if args.root != "experiments/runs" else ""
    )
    report(spec, Path(args.root), Path(args.out), command)
    return 0
