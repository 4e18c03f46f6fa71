"""Combine the finished seeds of several `meps-dist report` outputs (their per_seed.csv) into one
table with intervals, for a spec whose seeds ran in different sessions or on different machines
(the run directories of the earlier ones gone, their per_seed.csv committed).

    python experiments/reproduction/combine_seeds.py -o experiments/results/entropy-ant10m/seeds.md \
        experiments/results/entropy-ant10m/per_seed.csv experiments/results/entropy-ant10m/seeds3-5/per_seed.csv \
        --machine 'Intel Xeon, 2 cores (seeds 1-2)' --machine 'AMD EPYC, 2 cores (seeds 3-5)'

A run named in more than one file is taken from the last file where it finished. Per task and
label: each seed's final return (mean eval return of its last 10 iterations) and where it ran,
the mean with its 95% bootstrap interval, and, against the first label, the probability that a
seed of each other label ends above one of it (meps_dist_cli/intervals.py: seed 0, 20,000 reps).
"""

from __future__ import annotations

import argparse
import csv
import sys
from pathlib import Path

import numpy as np

from meps_dist_cli.intervals import mean_and_iqm, probability_of_improvement, std_ratio, two_sample_interval


def load(paths: list[Path], machines: list[str]) -> dict[str, dict]:
    runs: dict[str, dict] = {}
    for index, path in enumerate(paths):
        with open(path, newline="") as fh:
            for row in csv.DictReader(fh):
                if row["finished"] == "True" and row["final"]:
                    runs[row["run"]] = {**row, "source": machines[index] if index < len(machines) else str(path)}
    return runs


def select(runs: dict[str, dict], task: str | None, labels: list[str]) -> dict[str, dict]:
    """The runs of `task` (all where None) and `labels` (all where empty), in the labels' order."""
    kept = {
        name: row
        for name, row in runs.items()
        if task in (None, row["task"]) and (not labels or row["label"] in labels)
    }
    order = {label: i for i, label in enumerate(labels)}
    return dict(sorted(kept.items(), key=lambda item: order.get(item[1]["label"], len(order))))


def markdown(runs: dict[str, dict], command: str) -> str:
    lines = [
        f"# Combined seeds\n\nWritten by `{command}`.\n",
        "| task | run | seed | final | best | steps | ran on |",
        "|---|---|---:|---:|---:|---:|---|",
    ]
    groups: dict[tuple[str, str], list[dict]] = {}
    for row in runs.values():
        groups.setdefault((row["task"], row["label"]), []).append(row)
    for (task, label), rows in groups.items():
        for row in sorted(rows, key=lambda r: int(r["seed"])):
            lines.append(
                f"| {task} | {label} | {row['seed']} | {float(row['final']):,.1f} | {float(row['best']):,.1f} "
                f"| {int(row['timesteps']):,} | {row['source']} |"
            )
    lines += [
        "",
        "| task | run | seeds | final mean [95% CI] | std over seeds (as the report: population std) |",
        "|---|---|---:|---|---:|",
    ]
    finals = {key: np.array([float(r["final"]) for r in rows]) for key, rows in groups.items()}
    for (task, label), x in finals.items():
        stats = mean_and_iqm(x)
        lines.append(
            f"| {task} | {label} | {len(x)} | {stats['mean']:,.1f} [{stats['mean_lo']:,.1f}, "
            f"{stats['mean_hi']:,.1f}] | {x.std() if len(x) > 1 else float('nan'):,.1f} |"
        )
    lines += [
        "",
        "| task | comparison | P(a seed of the first ends above one of the second) [95% CI] | std ratio [95% CI] |",
        "|---|---|---|---|",
    ]
    tasks = sorted({task for task, _ in finals})
    for task in tasks:
        labels = [label for t, label in finals if t == task]
        for other in labels[1:]:
            x, y = finals[(task, labels[0])], finals[(task, other)]
            p = two_sample_interval(x, y, probability_of_improvement)
            r = two_sample_interval(x, y, std_ratio) if min(len(x), len(y)) > 1 else (float("nan"),) * 3
            lines.append(
                f"| {task} | {labels[0]} vs {other} | {p[0]:.2f} [{p[1]:.2f}, {p[2]:.2f}] "
                f"| {r[0]:.2f} [{r[1]:.2f}, {r[2]:.2f}] |"
            )
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("per_seed", nargs="+", type=Path, help="per_seed.csv files, earliest first")
    parser.add_argument("-o", "--out", type=Path, required=True, help="the markdown file to write")
    parser.add_argument("--machine", action="append", default=[], help="where each file's runs ran, in order")
    parser.add_argument("--task", help="only this task")
    parser.add_argument(
        "--label",
        action="append",
        default=[],
        help="only these runs (per_seed.csv's label), the first compared with each other",
    )
    args = parser.parse_args(argv)
    command = "python experiments/reproduction/combine_seeds.py " + " ".join(sys.argv[1:] if argv is None else argv)
    args.out.write_text(markdown(select(load(args.per_seed, args.machine), args.task, args.label), command))
    print(args.out.read_text())
    return 0


if __name__ == "__main__":
    sys.exit(main())
