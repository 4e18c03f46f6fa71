"""Runs compared at the same number of environment steps, finished or not: for every run
given, the mean evaluation return of its last 10 evaluation episodes up to each budget (for a
run of this package, its last 10 iterations: the final return's definition, cut at that step
count), the mean training-episode length over the same rows, and how far the run has gone. For
a screen stopped before its budget.

A run is a run directory (its metrics.jsonl) or a CSV with the columns `timesteps`,
`eval_return` and `train_episode_length`, one row per evaluation: a run's committed curve
(experiments/reproduction/humanoid_summary.py's curve.csv), or experiments/reproduction/ars_authors_code.py's output,
whose `eval_episodes` column says how many episodes a row's return is the mean of (100 there, so
its last row up to a budget is taken alone).

    python experiments/reproduction/compare_at_steps.py --steps 1750000 --steps 3250000 \\
        -o experiments/results/entropy-ant10m-sigma/screen.md \\
        experiments/runs/entropy-ant10m-sigma/* experiments/runs/entropy-ant10m/Ant-v5__*
"""

from __future__ import annotations

import argparse
import csv
import json
import sys
from pathlib import Path


def rows_of(run: Path) -> list[dict]:
    """The run's evaluation rows (an iteration that did not evaluate, eval_every > 1, is left out)."""
    if run.suffix == ".csv":
        with open(run, newline="") as fh:
            rows = [{key: float(value) for key, value in row.items() if value != ""} for row in csv.DictReader(fh)]
    else:
        rows = []
        with open(run / "metrics.jsonl") as fh:
            for line in fh:
                try:
                    rows.append(json.loads(line))
                except json.JSONDecodeError:  # a torn last line of a run still going
                    break
    return [r for r in rows if r.get("eval_return") is not None]


def at(rows: list[dict], steps: int, episodes: int = 10) -> tuple[float, float, int] | None:
    """(mean eval return, mean training-episode length, the last row's steps) of the last rows up
    to `steps` that hold `episodes` evaluation episodes (a row holds `eval_episodes`, else 1),
    each row's return weighted by its episodes; None if the run had not got to within 3% of
    `steps`."""
    kept = [r for r in rows if r["timesteps"] <= steps]
    if not kept or rows[-1]["timesteps"] < 0.97 * steps:
        return None
    last, weights = [], []
    for row in reversed(kept):
        if sum(weights) >= episodes:
            break
        last.append(row)
        weights.append(int(row.get("eval_episodes", 1)))
    return (
        sum(w * r["eval_return"] for w, r in zip(weights, last)) / sum(weights),
        sum(r["train_episode_length"] for r in last) / len(last),
        int(kept[-1]["timesteps"]),
    )


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("runs", nargs="+", type=Path, help="run directories or curve CSVs")
    parser.add_argument("--steps", type=int, action="append", required=True, help="a step count (repeatable)")
    parser.add_argument("-o", "--out", type=Path, required=True, help="the markdown file to write")
    parser.add_argument(
        "--png",
        type=Path,
        help="also plot each run's curve up to the largest step count: "
        "at each evaluation, the mean return of the last 10 evaluation episodes, as in the table",
    )
    args = parser.parse_args(argv)
    command = "python experiments/reproduction/compare_at_steps.py " + " ".join(sys.argv[1:] if argv is None else argv)
    lines = [
        f"# Runs at the same step counts\n\nWritten by `{command}`.\n",
        "Per run and step count: the mean evaluation return of the last 10 evaluation episodes up to it "
        "(a run of this package: its last 10 iterations, one episode each; a CSV row of 100 episodes: that "
        "row), the mean training-episode length over the same rows, and the last of those rows' step "
        "count; '-' where the run had not got there.\n",
        "| run | "
        + " | ".join(f"at {s:,} steps: return / episode length (last row's steps)" for s in args.steps)
        + " | run so far |",
        "|---|" + "---:|" * (len(args.steps) + 1),
    ]
    curves = {}
    for run in sorted(args.runs, key=lambda p: (p.parent.name, p.name)):
        if run.suffix != ".csv" and not (run / "metrics.jsonl").exists():
            continue
        rows = rows_of(run)
        curves[f"{run.parent.name}/{run.name}"] = rows
        cells = []
        for s in args.steps:
            got = at(rows, s)
            cells.append("-" if got is None else f"{got[0]:,.1f} / {got[1]:,.0f} ({got[2] / 1e6:.2f}M)")
        lines.append(
            f"| {run.parent.name}/{run.name} | " + " | ".join(cells) + f" | {int(rows[-1]['timesteps']):,} steps |"
        )
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text("\n".join(lines) + "\n")
    print(args.out.read_text())
    if args.png:
        plot(curves, max(args.steps), args.png)
    return 0


def plot(curves: dict[str, list[dict]], steps: int, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4.2))
    for name, rows in curves.items():
        points = [(r["timesteps"], at(rows, r["timesteps"])) for r in rows if r["timesteps"] <= steps]
        points = [(x, got[0]) for x, got in points if got is not None]
        ax.plot([x / 1e6 for x, _ in points], [y for _, y in points], label=name, linewidth=1.4)
    ax.set_xlabel("environment steps (millions)")
    ax.set_ylabel("evaluation return (mean of the last 10 episodes)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


if __name__ == "__main__":
    sys.exit(main())
