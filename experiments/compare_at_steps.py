"""Runs compared at the same number of environment steps, finished or not: for every run
directory given, the mean evaluation return of its last 10 iterations up to each budget (the
final return's definition, cut at that step count), the mean training-episode length over the
same iterations, and how far the run has gone. For a screen stopped before its budget.

    python experiments/compare_at_steps.py --steps 1750000 --steps 3250000 \\
        -o experiments/results/entropy-ant10m-sigma/screen.md \\
        experiments/runs/entropy-ant10m-sigma/* experiments/runs/entropy-ant10m/Ant-v5__*
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path


def rows_of(run: Path) -> list[dict]:
    rows = []
    with open(run / "metrics.jsonl") as fh:
        for line in fh:
            try:
                rows.append(json.loads(line))
            except json.JSONDecodeError:  # a torn last line of a run still going
                break
    return rows


def at(rows: list[dict], steps: int) -> tuple[float, float, int] | None:
    """(mean eval return, mean training-episode length, the last row's steps) of the last 10
    iterations up to `steps`; None if the run had not got to within 3% of `steps`."""
    kept = [r for r in rows if r["timesteps"] <= steps]
    if not kept or rows[-1]["timesteps"] < 0.97 * steps:
        return None
    last = kept[-10:]
    return (sum(r["eval_return"] for r in last) / len(last),
            sum(r["train_episode_length"] for r in last) / len(last), kept[-1]["timesteps"])


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("runs", nargs="+", type=Path, help="run directories")
    parser.add_argument("--steps", type=int, action="append", required=True, help="a step count (repeatable)")
    parser.add_argument("-o", "--out", type=Path, required=True, help="the markdown file to write")
    args = parser.parse_args(argv)
    command = "python experiments/compare_at_steps.py " + " ".join(sys.argv[1:] if argv is None else argv)
    lines = [f"# Runs at the same step counts\n\nWritten by `{command}`.\n",
             "Per run and step count: the mean evaluation return of the last 10 iterations up to it, the mean "
             "training-episode length over them, and the last of those iterations' step count; '-' where the "
             "run had not got there.\n",
             "| run | " + " | ".join(f"at {s:,} steps: return / episode length" for s in args.steps) + " | run so far |",
             "|---|" + "---:|" * (len(args.steps) + 1)]
    for run in sorted(args.runs, key=lambda p: (p.parent.name, p.name)):
        if not (run / "metrics.jsonl").exists():
            continue
        rows = rows_of(run)
        cells = []
        for s in args.steps:
            got = at(rows, s)
            cells.append("-" if got is None else f"{got[0]:,.1f} / {got[1]:,.0f}")
        lines.append(f"| {run.parent.name}/{run.name} | " + " | ".join(cells) + f" | {rows[-1]['timesteps']:,} steps |")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text("\n".join(lines) + "\n")
    print(args.out.read_text())
    return 0


if __name__ == "__main__":
    sys.exit(main())
