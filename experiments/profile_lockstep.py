"""One worker's lockstep loop in one process, without Ray: `run_jobs` on K episodes of a run's
latest checkpoint (its mean, its normaliser, ARS-style +/- directions), repeated; prints the
best wall time, the steps and the share of it inside the simulator's step (`physics share`),
and with --profile the functions that take the rest. For A/B work on the per-step overhead: run
it with each checkout's python on the same run, alternately, and compare within one sitting.

    meps-dist train --algo ars --env Hopper-v5 --preset paper --seed 1 --iterations 61 --logdir /tmp/hopper-ars
    python experiments/profile_lockstep.py /tmp/hopper-ars --jobs 9 --profile
"""

from __future__ import annotations

import argparse
import cProfile
import json
import pstats
import sys
import time
from pathlib import Path

import numpy as np

from meps_dist.core.envs import make_env
from meps_dist.core.messages import RolloutContext, RolloutJob
from meps_dist.core.noise import NoiseTable
from meps_dist.core.rollout import run_jobs
from meps_dist.core.sims import make_sims
from meps_dist.engine.checkpoint import load_latest_checkpoint


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("logdir", type=Path, help="a run directory with a checkpoint")
    parser.add_argument("--jobs", type=int, default=9, help="episodes in the call (one worker's share)")
    parser.add_argument("--repeat", type=int, default=7)
    parser.add_argument("--sigma", type=float, default=0.025, help="the directions' scale")
    parser.add_argument("--profile", action="store_true", help="also profile one call (cProfile, by own time)")
    args = parser.parse_args(argv)

    config = json.loads((args.logdir / "config.json").read_text())
    state, path, _ = load_latest_checkpoint(args.logdir)
    run = config["run"]
    policy = state["policy"]  # the mean and normaliser the checkpoint's run rolls out with
    mu, mean, std = np.asarray(policy["mu"]), policy["obs_mean"], policy["obs_std"]
    sims = make_sims(lambda: make_env(run["env_id"], env_kwargs=run.get("env_kwargs") or None))
    table = NoiseTable(int(run["noise_seed"]), int(run["noise_table_size"]))
    ctx = RolloutContext(
        state["counters"]["iteration"], mu, args.sigma, mean, std, 0.0, "eq19_scalar", True, int(run["seed"])
    )
    jobs = [RolloutJob(i, i, 1000 * i, 1 if i % 2 else -1, None, 0.0) for i in range(args.jobs)]
    best, share, results = float("inf"), 0.0, []
    for _ in range(args.repeat):
        sims.physics_s = 0.0
        t0 = time.perf_counter()
        results = run_jobs(sims, table, ctx, jobs)
        wall = time.perf_counter() - t0
        if not isinstance(results, list):
            print(results.message(ctx.iteration), file=sys.stderr)
            return 1
        if wall < best:
            best, share = wall, sims.physics_s / wall
    steps = sum(r.steps for r in results)
    print(
        f"{run['env_id']} from {path.name}: {args.jobs} episodes, {steps} steps (lengths "
        f"{[r.steps for r in results]}), best of {args.repeat} {best:.3f} s, physics share {share:.3f}"
    )
    if args.profile:
        profile = cProfile.Profile()
        profile.enable()
        run_jobs(sims, table, ctx, jobs)
        profile.disable()
        pstats.Stats(profile).sort_stats("tottime").print_stats(15)
    return 0


if __name__ == "__main__":
    sys.exit(main())
