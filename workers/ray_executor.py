"""The Ray executor: rollout jobs on Ray actors, one CPU each, anywhere in a cluster.

Per iteration the context (mu and the frozen normaliser) goes into the object store once; jobs
go out in chunks: a worker with nothing to do gets its share of what is left (the queue over the
workers with nothing to do, at most MAX_CHUNK_JOBS), so a call of J jobs on W workers is dealt
as one chunk of J/W per worker. A worker steps a chunk's episodes in lockstep (core/rollout.py),
where the Python cost of a step is shared by all the chunk's episodes, so one large chunk per
worker beats many small ones even where episode lengths vary (Hopper): holding back a tail of
small chunks for balance cut the idle time from 13% to 5% there but lowered the throughput by
10%, the extra lockstep steps costing more than the idling. A second chunk is queued on a
worker only while the queue holds more than a full chunk for every worker (a call of more than
W * MAX_CHUNK_JOBS jobs), so no worker waits on a round trip then. Results
come back keyed by job id, so completion order, worker count and retries never change a number.

A worker that dies (killed, crashed, its node gone) has its unfinished chunks put back in the
queue for the live workers, and is replaced by a new actor that starts when a CPU is free. When
no worker has answered for `worker_timeout_s`, evaluate raises WorkersLostError, before the
learner applies anything of that iteration.
"""

from __future__ import annotations

import math
import os
import pickle
import socket
import time
from collections import deque
from dataclasses import dataclass, field
from typing import Any, Callable, Sequence

import ray
from ray import exceptions as ray_errors

from meps_dist.core.messages import RolloutContext, RolloutJob, RolloutResult
from meps_dist.core.rollout import JobFailure
from meps_dist.engine.executor import Executor, WorkerSpec
from meps_dist.errors import MepsError, RolloutError, WorkersLostError
from workers.actor import RemoteRolloutWorker

# Errors that mean "the worker is gone", after which its chunk runs again elsewhere.
WORKER_LOST = (
    ray_errors.RayActorError,
    ray_errors.WorkerCrashedError,
    ray_errors.ObjectLostError,
    ray_errors.OwnerDiedError,
    ray_errors.NodeDiedError,
    ray_errors.OutOfMemoryError,
    ray_errors.ActorUnschedulableError,
)
# A chunk holds at most this many jobs: as many as a worker steps in lockstep (sims.MAX_SLOTS),
# and few enough that a healthy chunk always answers well within worker_timeout_s (64 Ant
# episodes take about 25 s on one core), whatever N and M are.
MAX_CHUNK_JOBS = 64
# A worker slot whose replacement fails to start this many times in a row gives up.
MAX_FAILED_STARTS = 3
# Workers get at least this long to start (a loaded machine, a cluster still adding nodes).
STARTUP_TIMEOUT_S = 120.0
# A job whose worker died this many times is taken to be what kills it.
MAX_ATTEMPTS_PER_JOB = 3
IN_FLIGHT_PER_WORKER = 2


def _check_reachable(address: str, timeout_s: float = 3.0) -> None:
    host, _, port = address.removeprefix("ray://").rpartition(":")
    try:
        with socket.create_connection((host or "127.0.0.1", int(port)), timeout=timeout_s):
            pass
    except (OSError, ValueError) as exc:
        raise MepsError(
            f"cannot reach the Ray cluster at {address!r} ({exc}); start one with `ray start --head`, "
            f"check the address (host:port of the head's GCS, default port 6379), or drop --ray-address "
            f"and unset RAY_ADDRESS to run on a local cluster"
        ) from None


def connect(address: str | None, workers: int) -> bool:
    """Join the cluster at `address` (or RAY_ADDRESS); else start a local one with `workers` CPUs on
    loopback. Returns True when this call started Ray (and so must shut it down)."""
    if ray.is_initialized():
        return False
    address = address or os.environ.get("RAY_ADDRESS") or None
    if address and address.startswith(("http://", "https://")):
        raise MepsError(
            f"Ray address {address!r} is the dashboard / job-submission address; meps-dist joins a cluster "
            f"at its GCS address, HOST:6379 (--ray-address HOST:6379), or is submitted with `ray job submit`"
        )
    if address and address not in ("auto", "local"):
        _check_reachable(address)
    if address and address != "local":
        try:
            ray.init(address=address, log_to_driver=False, configure_logging=False)
        except (ConnectionError, RuntimeError, ValueError) as exc:
            raise MepsError(
                f"could not join the Ray cluster at {address!r}: {exc}. Is a Ray head (`ray start --head`) "
                f"running there, with the same Ray version ({ray.__version__})?"
            ) from None
        return False
    # NOTE: makes Ray use 127.0.0.1 instead of the machine's interface address (DESIGN.md). Ray
    # reads it when it is imported, so the CLI sets it before importing this module; a library
    # user who imported ray earlier sets RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER=0 themselves.
    os.environ.setdefault("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0")
    ray.init(num_cpus=workers, include_dashboard=False, log_to_driver=False, configure_logging=False)
    return True


@dataclass
class _Slot:
    index: int
    handle: Any
    ready: bool = False
    info: dict = field(default_factory=dict)
    failed_starts: int = 0  # replacements in a row that died before answering
    retired: bool = False  # given up after MAX_FAILED_STARTS


class RayExecutor(Executor):
    def __init__(
        self,
        spec: WorkerSpec,
        workers: int,
        address: str | None = None,
        worker_timeout_s: float = 120.0,
        log: Callable[[str], None] = print,
    ):
        self.spec = spec
        self.worker_timeout_s = worker_timeout_s
        self.log = log
        self._started_ray = connect(address, workers)
        cpus = int(ray.cluster_resources().get("CPU", 0))
        if cpus < 1:
            self.close()
            raise MepsError("the Ray cluster has no CPUs for rollout workers; add a worker node (`ray start --address ...`)")
        if workers > cpus:
            log(f"meps-dist: --workers {workers} is more than the cluster's {cpus} CPUs; using {cpus} workers")
            workers = cpus
        self.workers = workers
        self.bytes_sent = 0
        self.bytes_received = 0
        self.busy_s = 0.0
        self.workers_replaced = 0
        self._call = 0  # evaluate() calls so far: a chunk left over from a failed call is ignored
        self._pending: dict[Any, tuple] = {}  # object ref -> ("ping", slot, handle) | ("chunk", slot, handle, jobs, call)
        self._slots = [self._spawn(i) for i in range(workers)]
        self._wait_until_ready()

    # --- workers --------------------------------------------------------------------------
    def _spawn(self, index: int) -> _Slot:
        handle = RemoteRolloutWorker.remote(self.spec, index)
        slot = _Slot(index, handle)
        self._pending[handle.info.remote()] = ("ping", slot, handle)
        return slot

    def _replace(self, slot: _Slot) -> None:
        try:
            ray.kill(slot.handle, no_restart=True)
        except Exception:  # noqa: BLE001 - it is already gone
            pass
        fresh = RemoteRolloutWorker.remote(self.spec, slot.index)
        slot.handle, slot.ready, slot.info = fresh, False, {}
        self._pending[fresh.info.remote()] = ("ping", slot, fresh)
        self.workers_replaced += 1

    def _wait_until_ready(self) -> None:
        limit = max(self.worker_timeout_s, STARTUP_TIMEOUT_S)
        deadline = time.monotonic() + limit
        while not all(s.ready or s.retired for s in self._slots) and time.monotonic() < deadline:
            self._collect(timeout_s=1.0, on_chunk=None)
        if not any(s.ready for s in self._slots):
            self.close()
            raise WorkersLostError(f"no Ray worker started within {limit:.0f} s; check the cluster's free CPUs (`ray status`)")

    def call_workers(self, method: str, *args) -> list:
        """Call `method` on every ready worker at once and return their answers (meps-dist bench)."""
        return ray.get([getattr(s.handle, method).remote(*args) for s in self._slots if s.ready])

    def worker_info(self) -> list[dict]:
        """name, pid and node id of every ready worker."""
        return [dict(s.info) for s in self._slots if s.ready]

    def _in_flight(self, slot: _Slot) -> int:
        return sum(1 for entry in self._pending.values() if entry[0] == "chunk" and entry[2] is slot.handle)

    def _collect(self, timeout_s: float, on_chunk) -> bool:
        """Handle one finished call, if any within `timeout_s`; True if a worker answered."""
        if not self._pending:
            time.sleep(min(timeout_s, 0.05))
            return False
        ready, _ = ray.wait(list(self._pending), num_returns=1, timeout=timeout_s)
        if not ready:
            return False
        ref = ready[0]
        entry = self._pending.pop(ref)
        kind, slot, handle = entry[:3]
        try:
            value = ray.get(ref)
        except WORKER_LOST as exc:
            if kind == "chunk" and on_chunk is not None and entry[4] == self._call:
                on_chunk(entry[3], None)
            if handle is slot.handle:
                name = slot.info.get("name", f"worker {slot.index}")
                if kind == "ping":
                    slot.failed_starts += 1
                    if slot.failed_starts >= MAX_FAILED_STARTS:
                        # NOTE: the slot is given up, not the run: the other workers carry on
                        slot.retired = True
                        self.log(f"meps-dist: worker {slot.index} failed to start {MAX_FAILED_STARTS} times in a row; "
                                 f"giving it up. The last error: {str(exc)[-1500:]}")
                        if all(s.retired for s in self._slots):
                            raise WorkersLostError(f"no Ray worker could be started; the last error: {str(exc)[-1500:]}") from None
                        return False
                self.log(f"meps-dist: {name} lost ({type(exc).__name__}); its jobs run again on the other workers, "
                         f"and a replacement starts when a CPU is free")
                self._replace(slot)
            return False
        except ray_errors.RayError as exc:  # not a lost worker: a message that could not be (de)serialised, say
            detail = f"{type(exc).__name__}: {str(exc)[-3000:]}"
            raise RolloutError(f"a Ray call to {slot.info.get('name', f'worker {slot.index}')} failed: {detail}") from None
        if kind == "ping":
            slot.ready, slot.info, slot.failed_starts = True, value, 0
        elif on_chunk is not None and entry[4] == self._call:
            on_chunk(entry[3], value)
        return True

    # --- the executor interface ---------------------------------------------------------------
    def evaluate(self, context: RolloutContext, jobs: Sequence[RolloutJob]) -> list[RolloutResult]:
        self._call += 1
        context_ref = ray.put(context)
        self.bytes_sent += len(pickle.dumps(context, protocol=pickle.HIGHEST_PROTOCOL))
        queue = deque(jobs)
        attempts: dict[int, int] = {}
        results: dict[int, RolloutResult] = {}
        failure: list[JobFailure] = []

        def on_chunk(chunk, value):
            if value is None:  # the worker died: the chunk goes back to the front of the queue
                for job in chunk:
                    attempts[job.job_id] = attempts.get(job.job_id, 0) + 1
                    if attempts[job.job_id] >= MAX_ATTEMPTS_PER_JOB:
                        raise RolloutError(
                            f"iteration {context.iteration + 1}: the worker running job {job.job_id} died "
                            f"{MAX_ATTEMPTS_PER_JOB} times; the job itself probably crashes the worker process "
                            f"(env seed {job.seeds(context.run_seed, context.iteration)[0]}, noise offset {job.noise_offset}, sign {job.sign:+d})"
                        )
                queue.extendleft(reversed(chunk))
                return
            out, busy_s = value
            self.busy_s += busy_s
            if isinstance(out, JobFailure):
                failure.append(out)
                return
            self.bytes_received += len(pickle.dumps(out, protocol=pickle.HIGHEST_PROTOCOL))
            for result in out:
                results[result.job_id] = result

        last_answer = time.monotonic()
        while len(results) < len(jobs):
            if failure:
                raise RolloutError(failure[0].message(context.iteration))
            ready_slots = [s for s in self._slots if s.ready]
            idle = [s for s in ready_slots if self._in_flight(s) == 0]
            for slot in ready_slots:
                while queue and self._in_flight(slot) < (
                    IN_FLIGHT_PER_WORKER if len(queue) > MAX_CHUNK_JOBS * len(ready_slots) else 1
                ):
                    share = math.ceil(len(queue) / max(1, len(idle)))
                    if slot in idle:
                        idle.remove(slot)
                    size = min(MAX_CHUNK_JOBS, share)
                    chunk = [queue.popleft() for _ in range(min(size, len(queue)))]
                    self.bytes_sent += len(pickle.dumps(chunk, protocol=pickle.HIGHEST_PROTOCOL))
                    self._pending[slot.handle.run.remote(context_ref, chunk)] = ("chunk", slot, slot.handle, chunk, self._call)
            if self._collect(timeout_s=1.0, on_chunk=on_chunk):
                last_answer = time.monotonic()
            elif time.monotonic() - last_answer > self.worker_timeout_s:
                live = sum(s.ready for s in self._slots)
                raise WorkersLostError(
                    f"iteration {context.iteration + 1}: no Ray worker answered for {self.worker_timeout_s:.0f} s "
                    f"({live} of {len(self._slots)} workers ready, {self.workers_replaced} replaced so far, "
                    f"{len(jobs) - len(results)} jobs unfinished). The iteration was not applied. Check the "
                    f"cluster (`ray status`); raise the limit with --set worker_timeout_s=..."
                )
        if failure:
            raise RolloutError(failure[0].message(context.iteration))
        return [results[job.job_id] for job in jobs]

    def close(self) -> None:
        for slot in getattr(self, "_slots", []):
            try:
                ray.kill(slot.handle, no_restart=True)
            except Exception:  # noqa: BLE001
                pass
        self._slots = []
        self._pending = {}
        if self._started_ray and ray.is_initialized():
            ray.shutdown()
            self._started_ray = False
