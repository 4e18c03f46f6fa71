"""The Ray edge of meps-dist: the actors that host the rollout function on worker nodes
(`meps_dist.core.rollout.run_jobs`), the executor that deals them jobs, the one place that joins
or starts a cluster (cluster.py), and the simulator ceiling of `meps-dist bench` (ceiling.py).

The library (meps_dist/) never imports this package: it finds the Ray executor by name through
the `meps_dist.executors` entry point (pyproject.toml), which names `make_ray_executor` below.
"""

from __future__ import annotations

import meps_dist  # noqa: F401 - first, so that it pins the BLAS kernel before numpy loads (meps_dist/_blas.py)


def make_ray_executor(spec, run, say):
    """The executor of a run with executor = "ray": `run.workers` actors on the cluster at
    `run.ray_address` (or RAY_ADDRESS), else on a local cluster started for the run."""
    from workers.cluster import use_loopback_unless_joining

    use_loopback_unless_joining(run.ray_address)  # before Ray is imported
    from workers.ray_executor import RayExecutor

    executor = RayExecutor(
        spec, run.workers, run.ray_address, run.worker_timeout_s, log=say, dealing=run.dealing, score_on=run.score_on
    )
    say(f"meps-dist: {executor.workers} Ray workers: " + "; ".join(w["name"] for w in executor.worker_info()))
    return executor
