"""What a call's context costs on Ray when it is put in the object store and the chunks carry its
reference, against the same context inline in each chunk's message (workers/ray_executor.py,
INLINE_CONTEXT_BYTES): two actors on a local cluster whose method returns at once, so that what
is timed is Ray alone. Per policy shape and way, the median, 10th and 90th percentile of a call
(the put, if any, two remote calls, and getting both answers), alternating the ways twice.

    python experiments/bench_context_put.py --calls 200
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time

os.environ.setdefault("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0")  # local clusters on 127.0.0.1; read at Ray's import

import numpy as np
import ray

from meps_dist.core.messages import RolloutContext

SHAPES = ((4, 1), (11, 3), (348, 17))  # InvertedPendulum, Hopper, Humanoid


@ray.remote(num_cpus=1)
class Echo:
    def run(self, context, jobs):
        return [context.iteration] * len(jobs), 0.0, 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--calls", type=int, default=200)
    parser.add_argument(
        "--jobs", type=int, default=33, help="job ids per call (the jobs' own size is not the question)"
    )
    args = parser.parse_args(argv)
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False, configure_logging=False)
    try:
        workers = [Echo.remote() for _ in range(2)]
        rng = np.random.default_rng(0)
        jobs = list(range(args.jobs))
        for shape in SHAPES:
            context = RolloutContext(1, rng.random(shape), 0.03, rng.random(shape[0]), rng.random(shape[0]))
            ray.get([w.run.remote(context, jobs) for w in workers])  # (warm)
            for way in ("put", "inline", "put", "inline"):
                seconds = []
                for _ in range(args.calls):
                    t0 = time.perf_counter()
                    arg = ray.put(context) if way == "put" else context
                    ray.get([w.run.remote(arg, jobs) for w in workers])
                    seconds.append(time.perf_counter() - t0)
                seconds.sort()
                print(
                    f"policy {shape[0]} x {shape[1]}: {way:>6}  median {1e3 * statistics.median(seconds):5.2f} ms  "
                    f"p10 {1e3 * seconds[len(seconds) // 10]:5.2f}  p90 {1e3 * seconds[9 * len(seconds) // 10]:5.2f}",
                    flush=True,
                )
    finally:
        ray.shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
