"""The Ray actor that runs rollouts on a worker node.

It holds the task's simulations (core/sims/) and the noise table, which it rebuilds locally from the table's seed:
only the seed crosses the network, and a worker never depends on the object store holding a
100 MB table (experiments/results/network.md has the measurement behind this choice).
"""

from __future__ import annotations

import os
import pickle
import queue
import socket
import time

import ray

from meps_dist.core.machine import cpu_info
from meps_dist.core.noise import NoiseTable
from meps_dist.core.handover import Giving
from meps_dist.core.rollout import JobFailure, run_jobs
from workers.ceiling import RecordingSims, raw_ceiling


# What another chunk gave (dealing = "steal"), from this node's object store: if it cannot be
# had in this long, its jobs run from their start instead.
GIVEN_TIMEOUT_S = 30.0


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
        self._giving = Giving()
        self._giving_call = None  # the executor call of the chunk running now, where it may give work away
        self.can_give = self.sims.can_export

    def info(self) -> dict:
        """Who and where this worker is (its pid lets tests kill it), its CPU, and whether its
        chunks can give episodes away (dealing = "steal": on the fast MuJoCo path)."""
        return {
            "name": self.name,
            "pid": os.getpid(),
            "node_id": ray.get_runtime_context().get_node_id(),
            "cpu": cpu_info(),
            "can_give": self.can_give,
        }

    def run(self, context, jobs, given=None, steal=None):
        """(results or a JobFailure, seconds spent computing, the results' pickled size in bytes).
        The size is counted here, on the worker, so that the driver does not serialise every
        result a second time only to count it (experiments/engineering/bench_scale.py). `given`: [the
        reference of] episodes another worker's chunk gave (`give`), to go on with, `jobs` being
        those episodes' jobs; `steal`: the executor call's number, where this chunk may give some
        of its work away while it runs."""
        give = self._giving if steal is not None and self.can_give else None
        if give is not None:  # (from here on a request waits for the loop, which answers it)
            with give.lock:
                self._giving_call = steal
        start = time.perf_counter()
        try:
            given_jobs = jobs
            if given is not None:
                try:  # `jobs` are those given: run from their start if what they need cannot be had
                    given, jobs = ray.get(given[0], timeout=GIVEN_TIMEOUT_S), []
                except (ray.exceptions.RayError, ray.exceptions.GetTimeoutError):
                    given = None  # (its giver died with it: the same numbers, from the episodes' start)
            out = run_jobs(
                self.sims,
                self.table,
                context,
                jobs,
                worker=self.name,
                give=give,
                given=given,
            )
            if given is not None and isinstance(out, JobFailure):
                # NOTE: going on with what was given failed: the same jobs once more from their
                # start, where a failure is the jobs' own (and is reported as such), not the hand-over's
                out = run_jobs(self.sims, self.table, context, given_jobs, worker=self.name, give=give)
        finally:
            if give is not None:
                with give.lock:  # a request the loop did not see: nothing given
                    self._giving_call, unanswered, give.request = None, give.request, None
                if unanswered is not None:
                    unanswered.put(None)
        busy = time.perf_counter() - start
        self.busy_s += busy
        return out, busy, len(pickle.dumps(out, protocol=pickle.HIGHEST_PROTOCOL))

    @ray.method(concurrency_group="give")
    def give(self, call: int):
        """(the jobs given, the bytes of their arrays, [the object-store reference of what a chunk
        elsewhere needs to go on with them: `run`'s `given`]), asked of the chunk of executor call
        `call` that runs now (its own thread, as `alive`): it answers at its next step
        (core/rollout.py, `run_jobs`'s `give`); ([], 0, None) where it gives nothing, None where
        no such chunk runs (yet). NOTE: what is given is put in this node's object store and only
        its reference goes back, so that it never passes through the driver: the worker that
        takes it is on this node (the executor's `_steal`). Without the reference (the store
        failed) the jobs are to run from their start."""
        answer: queue.Queue = queue.Queue(maxsize=1)
        with self._giving.lock:
            if self._giving_call != call or self._giving.request is not None:
                return None  # (no chunk of the call runs here yet, or another worker asks now: ask again later)
            self._giving.request = answer
        # NOTE: no timeout: the loop answers every request it takes, and the chunk's end answers one it did not
        out = answer.get()
        if out is None:
            return [], 0, None
        jobs = list(out["fresh"]) + list(out["running"]["jobs"])
        try:
            boxed = [ray.put(out)]
        except Exception:  # noqa: BLE001 - the object store failed: the jobs go, to be run from their start
            return jobs, 0, None
        return jobs, out["nbytes"], boxed

    @ray.method(concurrency_group="alive")
    def alive(self) -> bool:
        """Answers while a chunk runs (its own thread): the executor asks before it takes a worker
        that has been silent for worker_timeout_s to be lost, so that a slow one is waited for."""
        return True

    def counters(self) -> dict:
        """Cumulative seconds computing and inside the simulator, the backend and the niceness."""
        return {
            "busy_s": self.busy_s,
            "physics_s": self.sims.physics_s,
            "backend": self.sims.backend,
            "niceness": os.nice(0),
        }

    def record(self) -> None:
        """Record from now on every episode (first state, actions), for ceiling(replay=True)."""
        self.sims = RecordingSims(self.sims)

    def ceiling(self, seconds: float, replay: bool = False) -> dict:
        """The raw simulator rate of the task on this worker's core (workers/ceiling.py):
        replaying the recorded episodes, or with random actions."""
        episodes = self.sims.recorded() if replay and isinstance(self.sims, RecordingSims) else None
        return raw_ceiling(
            self.spec.env_id,
            seconds,
            max_episode_steps=self.spec.max_episode_steps,
            episodes=episodes,
            env_kwargs=self.spec.env_kwargs,
        )


# NOTE: the "alive" and "give" groups are a thread each beside the default one, which runs the
# chunks one at a time
RemoteRolloutWorker = ray.remote(
    num_cpus=1, max_restarts=0, max_task_retries=0, concurrency_groups={"alive": 1, "give": 1}
)(RolloutWorker)

__all__ = ["RolloutWorker", "RemoteRolloutWorker", "JobFailure"]
