"""Two dealings of the Ray executor compared iteration by iteration on one run: a benchmark for a
host whose speed drifts by a fifth within minutes, where two `meps-dist bench` commands a few
minutes apart differ more than the dealings do.

The run in LOGDIR continues from its latest checkpoint on W Ray workers (the run directory is not
written), and its iterations alternate between the dealings (A B B A A B B A ...: each pair of
neighbours holds one of each, and neither always goes first), so both see the same host, the same
policy and similar episodes (neighbours' mean lengths differed by a median of 4% on Walker2d and
12% on Hopper here). Dealing never changes a number, so the iterations are those the run would
make with either, and a second round with --a and --b swapped gives each iteration the other
dealing. Per iteration: environment steps per second of wall time (the learner's own row) and
the workers' idle share; the summary gives, for each dealing, the median idle and its steps
over its wall time, and over neighbouring pairs the median and quartiles of the ratio B / A of
steps per second, and how many pairs B won.

    python experiments/dealing_ab.py LOGDIR --workers 2 --iterations 40 -o results.json
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

from meps_dist.engine.checkpoint import restore
from meps_dist.engine.run import build_learner, resume
from workers.dealing import DEALINGS


def order(iterations: int, a: str, b: str) -> list[str]:
    """A B B A A B B A ...: every two neighbours (0-1, 2-3, ...) hold one of each."""
    return [(a, b, b, a)[i % 4] for i in range(iterations)]


def run(logdir: str, workers: int, iterations: int, a: str, b: str, say=print) -> dict:
    session = resume(logdir, iterations=10**9, executor="ray", workers=workers)  # its dealing switched per call
    learner = build_learner(session.run, session.algo_config, session.task, say=say)
    restore(learner, session.state)
    rows = []
    with learner.executor as executor:
        before = learner.step()["timesteps"]  # untimed: workers warm
        for i, dealing in enumerate(order(iterations, a, b)):
            executor.dealing = dealing
            given, given_bytes = executor.jobs_given, executor.bytes_given
            row = learner.step()
            rows.append(
                {
                    "dealing": dealing,
                    "steps": row["timesteps"] - before,
                    "wall_s": row["iteration_s"],
                    "steps_per_s": row["steps_per_s"],
                    "idle": row["idle_fraction"],
                    "given": executor.jobs_given - given,
                    "given_bytes": executor.bytes_given - given_bytes,
                    "train_episode_length": row["train_episode_length"],
                }
            )
            before = row["timesteps"]
            say(
                f"{i:3d} {dealing:>6} {row['steps_per_s']:9,.0f} steps/s  idle {row['idle_fraction']:6.1%}  "
                f"given {rows[-1]['given']}"
            )
    return {
        "logdir": str(logdir),
        "task": session.run.env_id,
        "algo": session.run.algo,
        "workers": workers,
        "a": a,
        "b": b,
        "summary": summarise(rows, a, b, say),
        "rows": rows,
        "date": time.strftime("%Y-%m-%d %H:%M:%S"),
    }


def summarise(rows: list[dict], a: str, b: str, say=print) -> dict:
    """Per dealing: its iterations, their median idle, and all their steps over all their wall
    time; over neighbouring pairs (0-1, 2-3, ...): the median and quartiles of b's steps/s over
    a's, and how many pairs favour b."""
    pairs = [(rows[i], rows[i + 1]) for i in range(0, len(rows) - 1, 2)]
    kept = [r for pair in pairs for r in pair]
    summary: dict = {}
    for d in (a, b):
        mine = [r for r in kept if r["dealing"] == d]
        summary[d] = {
            "iterations": len(mine),
            "median_idle": statistics.median(r["idle"] for r in mine),
            "steps_per_s": sum(r["steps"] for r in mine) / sum(r["wall_s"] for r in mine),
        }
    ratios = []
    for first, second in pairs:
        by = {first["dealing"]: first, second["dealing"]: second}
        ratios.append(by[b]["steps_per_s"] / by[a]["steps_per_s"])
    summary["median_pair_ratio"] = statistics.median(ratios) if ratios else None
    summary["pair_ratio_quartiles"] = statistics.quantiles(ratios, n=4) if len(ratios) >= 2 else None
    summary["pairs_b_faster"] = sum(r > 1 for r in ratios)
    summary["pairs"] = len(ratios)
    return summary


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("logdir", help="a run directory with a checkpoint (a policy that walks or hops)")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--iterations", type=int, default=40, help="timed iterations, half each (default 40)")
    parser.add_argument("--a", default="static", help="the first dealing (default static)")
    parser.add_argument("--b", default="steal", help="the second dealing (default steal)")
    parser.add_argument("-o", "--out", type=Path, help="write the rows and the summary here (JSON)")
    args = parser.parse_args(argv)
    if args.iterations < 2 or args.a == args.b or not {args.a, args.b} <= set(DEALINGS):
        parser.error(f"--iterations must be >= 2, and --a and --b two different dealings of {', '.join(DEALINGS)}")
    result = run(args.logdir, args.workers, args.iterations, args.a, args.b)
    s = result["summary"]
    for d in (args.a, args.b):
        print(
            f"{d:>6}: {s[d]['iterations']} iterations, {s[d]['steps_per_s']:,.0f} steps/s, median idle "
            f"{s[d]['median_idle']:.1%}"
        )
    print(
        f"{args.b} / {args.a}, steps/s of neighbouring iterations: median {s['median_pair_ratio']:.3f}"
        + (
            f" (quartiles {s['pair_ratio_quartiles'][0]:.3f}-{s['pair_ratio_quartiles'][2]:.3f})"
            if s["pair_ratio_quartiles"]
            else ""
        )
        + f"; {args.b} faster in {s['pairs_b_faster']} of {s['pairs']} pairs"
    )
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(result, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
