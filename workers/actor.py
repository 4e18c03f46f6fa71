"""The Ray actor that runs rollouts on a worker node.

It holds the task's simulations (core/sims/) and the noise table, which it rebuilds locally from the table's seed:
only the seed crosses the network, and a worker never depends on the object store holding a
100 MB table (see the README's network section for the measurement behind this choice).
"""

from __future__ import annotations

import os
import pickle
import socket
import time

import ray

from meps_dist.core.machine import cpu_info
from meps_dist.core.noise import NoiseTable
from meps_dist.core.rollout import JobFailure, run_jobs
from workers.ceiling import RecordingSims, raw_ceiling


# A take from the job feed that has not answered in this long counts as "the feed is empty".
FEED_TIMEOUT_S = 60.0


class RolloutWorker:
    """Evaluates chunks of jobs against their call's context (sent with each chunk, or put in the
    object store once: workers/ray_executor.py)."""

    def __init__(self, spec, worker_index: int, scorer: bool = False):
        self.spec = spec
        node_ip = ray.util.get_node_ip_address()
        role = "scorer" if scorer else f"worker {worker_index}"
        self.name = f"{role} ({socket.gethostname()} {node_ip}, pid {os.getpid()})"
        # (the scorer runs only the mean policy's episodes, which read no noise: a one-number
        # table stands in for the workers' 100 MB one)
        self.table = NoiseTable(spec.noise_seed, 1 if scorer else spec.noise_table_size)
        self.sims = spec.make_sims()
        self.busy_s = 0.0

    def info(self) -> dict:
        """Who and where this worker is (its pid lets tests kill it), and its CPU."""
        return {"name": self.name, "pid": os.getpid(), "node_id": ray.get_runtime_context().get_node_id(), "cpu": cpu_info()}

    def run(self, context, jobs, feed=None):
        """(results or a JobFailure, seconds spent computing, the results' pickled size in bytes).
        The size is counted here, on the worker, so that the driver does not serialise every
        result a second time only to count it (experiments/bench_scale.py). `feed`: (the job
        feed's handle, the executor call, this chunk's token, its lanes, whether the feed's jobs
        may collect observation statistics), to take more jobs from whenever slots are free
        (workers/feed.py). The seconds computing include those waiting on the feed's answers."""
        more, lanes, more_collect = None, 0, False
        if feed is not None:
            handle, call, token, lanes, more_collect = feed

            def more(k: int) -> list:
                try:
                    return ray.get(handle.take.remote(call, token, k), timeout=FEED_TIMEOUT_S)
                except ray.exceptions.RayError:  # the feed is gone (or hangs): the executor deals what it held
                    return []
        start = time.perf_counter()
        out = run_jobs(self.sims, self.table, context, jobs, worker=self.name, more=more, lanes=lanes,
                       more_collect=more_collect)
        busy = time.perf_counter() - start
        self.busy_s += busy
        return out, busy, len(pickle.dumps(out, protocol=pickle.HIGHEST_PROTOCOL))

    @ray.method(concurrency_group="alive")
    def alive(self) -> bool:
        """Answers while a chunk runs (its own thread): the executor asks before it takes a worker
        that has been silent for worker_timeout_s to be lost, so that a slow one is waited for."""
        return True

    def counters(self) -> dict:
        """Cumulative seconds computing and inside the simulator, the backend and the niceness."""
        return {"busy_s": self.busy_s, "physics_s": self.sims.physics_s, "backend": self.sims.backend, "niceness": os.nice(0)}

    def record(self) -> None:
        """Record from now on every episode (first state, actions), for ceiling(replay=True)."""
        self.sims = RecordingSims(self.sims)

    def ceiling(self, seconds: float, replay: bool = False) -> dict:
        """The raw simulator rate of the task on this worker's core (workers/ceiling.py):
        replaying the recorded episodes, or with random actions."""
        episodes = self.sims.recorded() if replay and isinstance(self.sims, RecordingSims) else None
        return raw_ceiling(self.spec.env_id, seconds, max_episode_steps=self.spec.max_episode_steps, episodes=episodes,
                           env_kwargs=self.spec.env_kwargs)


# NOTE: the "alive" group is one thread beside the default one, which runs the chunks one at a time
RemoteRolloutWorker = ray.remote(num_cpus=1, max_restarts=0, max_task_retries=0,
                                 concurrency_groups={"alive": 1})(RolloutWorker)

__all__ = ["RolloutWorker", "RemoteRolloutWorker", "JobFailure"]
