"""Two dealings of the Ray executor compared iteration by iteration on one run: a benchmark for a
host whose speed drifts by a fifth within minutes, where two `meps-dist bench` commands a few
minutes apart differ more than the dealings do.

The run in LOGDIR continues from its latest checkpoint on W Ray workers (the run directory is not
written), and its iterations alternate between the dealings (A B B A A B B A ...: each pair of
neighbours holds one of each, and neither always goes first), so both see the same host, the same
policy and nearly the same episodes. Dealing never changes a number, so the iterations are those
the run would make with either. Per iteration: environment steps per second of wall time (the
learner's own row) and the workers' idle share; the summary gives, for each dealing, the median
idle and the steps per second over all its iterations, and the median over neighbouring pairs of
the ratio B / A of steps per second.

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


def order(iterations: int, a: str, b: str) -> list[str]:
    """A B B A A B B A ...: every two neighbours (0-1, 2-3, ...) hold one of each."""
    return [(a, b, b, a)[i % 4] for i in range(iterations)]


def run(logdir: str, workers: int, iterations: int, a: str, b: str, say=print) -> dict:
    # NOTE: made with dealing = "feed", so that its job feed is started, and then switched per call
    session = resume(logdir, overrides=["dealing=feed"], iterations=10**9, executor="ray", workers=workers)
    learner = build_learner(session.run, session.algo_config, session.task, say=say)
    restore(learner, session.state)
    rows = []
    with learner.executor as executor:
        learner.step()  # untimed: workers warm, the normaliser and the first call's episode lengths known
        for i, dealing in enumerate(order(iterations, a, b)):
            executor.dealing = dealing
            fed = executor.jobs_fed
            row = learner.step()
            rows.append({"dealing": dealing, "steps_per_s": row["steps_per_s"], "idle": row["idle_fraction"],
                         "timesteps": row["train_timesteps"] + row["eval_timesteps"], "fed": executor.jobs_fed - fed,
                         "train_episode_length": row["train_episode_length"]})
            say(f"{i:3d} {dealing:>6} {row['steps_per_s']:9,.0f} steps/s  idle {row['idle_fraction']:6.1%}  "
                f"fed {rows[-1]['fed']}")
    summary = {}
    for d in (a, b):
        mine = [r for r in rows if r["dealing"] == d]
        summary[d] = {"iterations": len(mine), "median_idle": statistics.median(r["idle"] for r in mine),
                      "steps_per_s": sum(r["timesteps"] for r in mine) / sum(r["timesteps"] / r["steps_per_s"] for r in mine)}
    pairs = []
    for i in range(0, len(rows) - 1, 2):
        by = {rows[i]["dealing"]: rows[i], rows[i + 1]["dealing"]: rows[i + 1]}
        pairs.append(by[b]["steps_per_s"] / by[a]["steps_per_s"])
    summary["median_pair_ratio"] = statistics.median(pairs) if pairs else None
    summary["pair_ratio_quartiles"] = statistics.quantiles(pairs, n=4) if len(pairs) >= 2 else None
    return {"logdir": str(logdir), "task": session.run.env_id, "algo": session.run.algo, "workers": workers,
            "a": a, "b": b, "summary": summary, "rows": rows, "date": time.strftime("%Y-%m-%d %H:%M:%S")}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("logdir", help="a run directory with a checkpoint (a policy that walks or hops)")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--iterations", type=int, default=40, help="timed iterations, half each (default 40)")
    parser.add_argument("--a", default="static", help="the first dealing (default static)")
    parser.add_argument("--b", default="feed", help="the second dealing (default feed)")
    parser.add_argument("-o", "--out", type=Path, help="write the rows and the summary here (JSON)")
    args = parser.parse_args(argv)
    if args.iterations < 2 or args.a == args.b or args.a not in ("static", "feed") or args.b not in ("static", "feed"):
        parser.error("--iterations must be >= 2, and --a and --b two different dealings of static and feed")
    result = run(args.logdir, args.workers, args.iterations, args.a, args.b)
    s = result["summary"]
    for d in (args.a, args.b):
        print(f"{d:>6}: {s[d]['iterations']} iterations, {s[d]['steps_per_s']:,.0f} steps/s, median idle {s[d]['median_idle']:.1%}")
    print(f"{args.b} / {args.a}, steps/s of neighbouring iterations: median {s['median_pair_ratio']:.3f}"
          + (f" (quartiles {s['pair_ratio_quartiles'][0]:.3f}-{s['pair_ratio_quartiles'][2]:.3f})" if s["pair_ratio_quartiles"] else ""))
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(result, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
