"""How a worker gets the 25M-entry (100 MB) noise table (issue 3): rebuilt from its seed in the
worker, or fetched from Ray's object store after the driver put it. Each is timed inside two Ray
workers at once, on a local 2-CPU cluster.

    .venv/bin/python experiments/engineering/bench_noise_table.py
"""

from __future__ import annotations

import os
import time

os.environ.setdefault("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0")

import ray  # noqa: E402

from meps_dist.core.noise import NoiseTable  # noqa: E402

SEED, SIZE = 12345, 25_000_000


@ray.remote(num_cpus=1)
def rebuild() -> float:
    start = time.perf_counter()
    NoiseTable(SEED, SIZE)
    return time.perf_counter() - start


@ray.remote(num_cpus=1)
def fetch(boxed) -> float:
    start = time.perf_counter()
    table = ray.get(boxed[0])
    float(table[SIZE - 1])  # touch it
    return time.perf_counter() - start


def main() -> None:
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    start = time.perf_counter()
    in_driver = NoiseTable(SEED, SIZE)
    print(f"rebuild in the driver: {time.perf_counter() - start:.2f} s")
    start = time.perf_counter()
    ref = ray.put(in_driver.table)
    print(f"put into the object store: {time.perf_counter() - start:.2f} s")
    for name, task in (
        ("rebuild in each worker", lambda: rebuild.remote()),
        ("fetch in each worker", lambda: fetch.remote([ref])),
    ):
        times = ray.get([task() for _ in range(2)])
        print(f"{name}: " + ", ".join(f"{t:.2f} s" for t in times))
    ray.shutdown()


if __name__ == "__main__":
    main()
