"""The context sent inline with each chunk against one object-store put per call, compared
iteration by iteration in one training run (workers/ray_executor.py, INLINE_CONTEXT_BYTES).

A fresh run of TASK (the paper preset where there is one, else the defaults, as `meps-dist bench`
starts it) goes on W Ray workers for a few untimed iterations, then its iterations alternate
between the two ways (put, inline, inline, put, ...: each pair of neighbours holds one of each,
neither always first; `--first inline` swaps them), so both see the same host and nearly the same
episodes; how the context travels never changes a number, so a second round with the ways
swapped gives each iteration the other way (a fresh run replays the same iterations). Per pair,
the inline iteration's wall time per environment step over the put one's (neighbours' episodes
differ, the more so while a run learns fast); the summary gives their
median and quartiles, how many pairs inline won, each way's steps over its total wall time (so
its long iterations weigh the most) and its median idle share.

    python experiments/context_ab.py InvertedPendulum-v5 --iterations 400 -o results.json
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time

from meps_dist.core.machine import cpu_info
from meps_dist_cli.bench import bench_learner

WAYS = ("put", "inline")


def iterations_problem(iterations: int) -> str | None:
    """What is wrong with a count of timed iterations, if anything: they must make whole pairs."""
    if iterations < 2 or iterations % 2:
        return f"--iterations {iterations}: give an even number of at least 2 (whole pairs)"
    return None


def run(
    task: str, algo: str, workers: int, iterations: int, overrides: list[str], say=print, first: str = "put"
) -> dict:
    if problem := iterations_problem(iterations):
        raise ValueError(problem)
    a, b = first, next(way for way in WAYS if way != first)
    learner = bench_learner(task, algo, workers, iterations + 5, overrides, None, say)
    inline_bytes = learner.executor.inline_context_bytes
    rows = []
    try:
        for _ in range(5):  # untimed: workers warm, the first short episodes past
            before = learner.step()["timesteps"]
        for i in range(iterations):
            way = (a, b, b, a)[i % 4]
            learner.executor.inline_context_bytes = 0 if way == "put" else inline_bytes
            row = learner.step()
            rows.append(
                {
                    "way": way,
                    "iteration_s": row["iteration_s"],
                    "idle": row["idle_fraction"],
                    "steps": row["timesteps"] - before,
                    "bytes_sent": row["bytes_sent"],
                }
            )
            before = row["timesteps"]
    finally:
        learner.executor.close()
    return {
        "task": task,
        "algo": algo,
        "workers": workers,
        "overrides": overrides,
        "first": first,
        "summary": summarise(rows, say),
        "rows": rows,
        "date": time.strftime("%Y-%m-%d %H:%M:%S"),
        "machine": {"cpu": cpu_info().get("model"), "cores": os.cpu_count()},
    }


def summarise(rows: list[dict], say=print) -> dict:
    ratios = []
    for a, b in zip(rows[0::2], rows[1::2]):
        put, inline = (a, b) if a["way"] == "put" else (b, a)
        ratios.append((inline["iteration_s"] / inline["steps"]) / (put["iteration_s"] / put["steps"]))
    q = statistics.quantiles(ratios, n=4) if len(ratios) > 1 else ratios * 3
    out = {
        "pairs": len(ratios),
        "inline_won": sum(r < 1 for r in ratios),
        "pair_ratio_median": statistics.median(ratios),
        "pair_ratio_quartiles": [q[0], q[2]],
        **{
            f"{way}_steps_per_s": sum(r["steps"] for r in rows if r["way"] == way)
            / sum(r["iteration_s"] for r in rows if r["way"] == way)
            for way in WAYS
        },
        **{f"{way}_median_idle": statistics.median(r["idle"] for r in rows if r["way"] == way) for way in WAYS},
        **{
            f"{way}_median_iteration_s": statistics.median(r["iteration_s"] for r in rows if r["way"] == way)
            for way in WAYS
        },
    }
    say(
        f"inline / put, seconds per step over {out['pairs']} pairs: median {out['pair_ratio_median']:.3f} "
        f"({q[0]:.3f}-{q[2]:.3f}), inline won {out['inline_won']}; steps/s {out['put_steps_per_s']:,.0f} put, "
        f"{out['inline_steps_per_s']:,.0f} inline ({out['inline_steps_per_s'] / out['put_steps_per_s'] - 1:+.1%}); "
        f"median idle {out['put_median_idle']:.1%} put, {out['inline_median_idle']:.1%} inline; median iteration "
        f"{1e3 * out['put_median_iteration_s']:.1f} ms put, {1e3 * out['inline_median_iteration_s']:.1f} ms inline"
    )
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("task")
    parser.add_argument("--algo", default="meps")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--iterations", type=int, default=200, help="timed iterations (an even number: whole pairs)")
    parser.add_argument("--first", choices=WAYS, default="put", help="the way of the first timed iteration")
    parser.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE")
    parser.add_argument("-o", "--output", help="write the rows and the summary here (JSON)")
    args = parser.parse_args(argv)
    if problem := iterations_problem(args.iterations):
        parser.error(problem)
    result = run(args.task, args.algo, args.workers, args.iterations, args.overrides, first=args.first)
    if args.output:
        with open(args.output, "w") as f:
            json.dump(result, f, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
