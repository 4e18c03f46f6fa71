"""The Ray executor: rollout jobs on Ray actors, one CPU each, anywhere in a cluster.

Its rooms: the workers, their calls in flight and their loss (pool.py); how a call's jobs are
dealt to them, statically or with work stealing (dealing.py); the evaluation episodes' own actor
(scorer.py). This file composes them: per call, the context goes with the chunks, the dealing
deals, the pool collects the answers, and the results come back keyed by job id, so completion
order, worker count, dealing and retries never change a number.

The context (mu and the frozen normaliser) travels inline with each chunk where the copies its
first dealing needs come to at most `inline_context_bytes` (a small policy on a few workers),
else it goes into the object store once and the chunks carry its reference.

A worker that dies (killed, crashed, its node gone) has its unfinished jobs run again on the
live workers, each alone, and is replaced by a new actor that starts when a CPU is free; a job
whose worker dies MAX_ATTEMPTS_PER_JOB times while it runs alone is taken to be the cause. When
no worker has answered for `worker_timeout_s`, the workers running the call's chunks are asked
whether they are alive (a method with a thread of its own, which answers while a chunk runs): if
any answers, the executor says so and waits on (a loaded machine made healthy Ant chunks take
over 120 s here, and runs failed); if none does, evaluate raises WorkersLostError, before the
learner applies anything of that iteration.
"""

from __future__ import annotations

import contextlib
import pickle
import time
from dataclasses import dataclass
from typing import Any, Callable, Sequence

import ray

from meps_dist.core.messages import RolloutContext, RolloutJob, RolloutResult
from meps_dist.engine.executor import Executor, WorkerSpec
from meps_dist.errors import MepsError, WorkersLostError
from workers.cluster import cluster
from workers.dealing import DEALINGS, Call, chunk_sizes
from workers.pool import WorkerPool
from workers.scorer import SCORE_ON, Scorer

# A call's context goes inline with each of its chunks (and the scorer's) while the copies of its
# first dealing come to at most this many bytes, and into the object store once otherwise: a put
# and its reference cost about 4 ms more per call than the same context inline (2 workers,
# experiments/results/bench/issue16/inline-context/), a tenth of an InvertedPendulum iteration
# from scratch. The limit itself is a judgement, not a measurement: past it, copies of a large
# policy or to many workers would cost the driver's network more than a put (Ray itself puts any
# argument over 100 KiB). On 2 workers the Humanoids' contexts (53 KB) are put, Ant's (8.8 KB)
# past 384 jobs a call (8 chunks), and from 8 workers on Ant's always.
INLINE_CONTEXT_BYTES = 64 * 1024


@dataclass(frozen=True)
class ContextArg:
    """A call's context as its remote calls take it: the context itself (`per_send`: the bytes
    each call carries) or its object-store reference (`per_send` 0: put once, counted once)."""

    value: Any
    per_send: int = 0


class RayExecutor(Executor):
    def __init__(
        self,
        spec: WorkerSpec,
        workers: int,
        address: str | None = None,
        worker_timeout_s: float = 120.0,
        log: Callable[[str], None] = print,
        dealing: str = "steal",
        score_on: str = "workers",
    ):
        if dealing not in DEALINGS:
            raise MepsError(f"unknown dealing {dealing!r}; choose one of {', '.join(DEALINGS)}")
        if score_on not in SCORE_ON:
            raise MepsError(f"unknown score_on {score_on!r}; choose one of {', '.join(SCORE_ON)}")
        self.spec, self.worker_timeout_s, self.log = spec, worker_timeout_s, log
        self.dealing = dealing  # the dealing of the next call (read per call: it may be switched between calls)
        self.inline_context_bytes = INLINE_CONTEXT_BYTES
        self.pool = WorkerPool(spec, log, worker_timeout_s)
        self.dealings = {name: kind(self.pool, log) for name, kind in DEALINGS.items()}
        self.scorer = Scorer(spec, log, worker_timeout_s, score_on)
        self._context_bytes = 0  # the context's copies and puts
        self.bytes_received = 0
        self.busy_s = 0.0
        self._call = 0  # evaluate() calls so far: a chunk left over from a failed call is ignored
        self._current: Call | None = None  # the evaluate() call in progress (or the last)
        self._cluster = contextlib.ExitStack()
        try:
            cpus = self._cluster.enter_context(cluster(address, workers))
            if cpus < 1:
                raise MepsError(
                    "the Ray cluster has no CPUs for rollout workers; add a worker node (`ray start --address ...`)"
                )
            if workers > cpus:
                # NOTE: the others are Ray actors waiting for a CPU: a node that joins mid-run (or that
                # an autoscaler adds for them) starts them, and the run uses them from then on
                log(
                    f"meps-dist: --workers {workers} is more than the cluster's {cpus} CPUs; using {cpus} workers "
                    f"now, the other {workers - cpus} when nodes with free CPUs join"
                )
            self.pool.start(workers, cpus)
        except BaseException:
            self.close()
            raise

    # --- what the learner, the bench and the experiments read ----------------------------------
    @property
    def workers(self) -> int:
        """Workers ready now (results never depend on it: they are reassembled by job id)."""
        return self.pool.ready

    @property
    def bytes_sent(self) -> int:
        return self._context_bytes + sum(d.bytes_sent for d in self.dealings.values())

    @property
    def jobs_given(self) -> int:
        return self.dealings["steal"].jobs_given

    @property
    def bytes_given(self) -> int:
        return self.dealings["steal"].bytes_given

    @property
    def workers_replaced(self) -> int:
        return self.pool.replaced

    @property
    def jobs_scored(self) -> int:
        return self.scorer.jobs_scored

    def call_workers(self, method: str, *args) -> list:
        """Call `method` on every ready worker at once and return their answers (meps-dist bench)."""
        return ray.get([getattr(s.handle, method).remote(*args) for s in self.pool.ready_slots()])

    def worker_info(self) -> list[dict]:
        """name, pid and node id of every ready worker."""
        return [dict(s.info) for s in self.pool.ready_slots()]

    def wait_for_workers(self, wanted: int, timeout_s: float) -> int:
        """Wait until `wanted` workers are ready (or `timeout_s` has passed); how many are."""
        deadline = time.monotonic() + timeout_s
        while self.workers < wanted and time.monotonic() < deadline:
            self.pool.collect(timeout_s=1.0)
        return self.workers

    # --- the executor interface -----------------------------------------------------------------
    def evaluate(self, context: RolloutContext, jobs: Sequence[RolloutJob]) -> list[RolloutResult]:
        scoring = self.scorer.jobs_of(jobs, self.workers)
        # the copies inline would take: the first dealing's chunks (a worker lost adds some) and the
        # scorer's call
        arg = self._context_arg(context, len(chunk_sizes(len(jobs) - len(scoring), self.workers)) + bool(scoring))
        if not scoring:
            return self._on_workers(context, jobs, arg)
        scored = self._send(arg, self.scorer.actor(), scoring)
        ids = {job.job_id for job in scoring}
        by_id = {r.job_id: r for r in self._on_workers(context, [j for j in jobs if j.job_id not in ids], arg)}
        results, size = self.scorer.results(scored, context, scoring, lambda lost: self._on_workers(context, lost, arg))
        self.bytes_received += size
        by_id.update((r.job_id, r) for r in results)
        return [by_id[job.job_id] for job in jobs]

    def _context_arg(self, context: RolloutContext, sends: int) -> ContextArg:
        """The context inline, where `sends` copies of it come to at most inline_context_bytes,
        else put once (see INLINE_CONTEXT_BYTES)."""
        size = len(pickle.dumps(context, protocol=pickle.HIGHEST_PROTOCOL))
        if size * sends <= self.inline_context_bytes:
            return ContextArg(context, size)
        self._context_bytes += size
        return ContextArg(ray.put(context))

    def _send(self, arg: ContextArg, handle, *args):
        """`handle.run` with the call's context, counting the copy it carries where it is inline."""
        self._context_bytes += arg.per_send
        return handle.run.remote(arg.value, *args)

    def _on_workers(self, context: RolloutContext, jobs: Sequence[RolloutJob], arg: ContextArg) -> list[RolloutResult]:
        """One call's jobs on the workers, dealt by the current dealing, until all are in."""
        self._call += 1
        call = self._current = Call(self._call, context, jobs, lambda handle, *a: self._send(arg, handle, *a))
        dealing = self.dealings[self.dealing]

        def on_chunk(entry, value):
            if entry.call == call.number:
                call.on_chunk(entry, value)

        def on_give(entry, ref):
            return dealing.given(self._current, entry, ref)

        last_answer = time.monotonic()
        try:
            while not call.done():
                call.raise_failure()
                dealing.deal(call)
                if self.pool.collect(dealing.wait_s(call), on_chunk, on_give):
                    last_answer = time.monotonic()
                elif time.monotonic() - last_answer > self.worker_timeout_s:
                    self._silent(call)
                    last_answer = time.monotonic()
            call.raise_failure()
        finally:
            self.busy_s += call.busy_s
            self.bytes_received += call.bytes_received
        dealing.end(call)
        return [call.results[job.job_id] for job in jobs]

    def _silent(self, call: Call) -> None:
        """No worker has answered for worker_timeout_s: wait on if any running the call's chunks
        is alive (slow, not lost: a loaded machine, long episodes), and say so; else stop."""
        busy = self.pool.busy_and_alive(call.number)
        if busy:
            self.log(
                f"meps-dist: no Ray worker answered for {self.worker_timeout_s:.0f} s, but {busy} of those "
                f"running this iteration's chunks are alive; waiting on (Ctrl-C stops the run at its "
                f"last checkpoint)"
            )
            return
        slots = self.pool.slots
        raise WorkersLostError(
            f"iteration {call.context.iteration + 1}: no Ray worker answered for {self.worker_timeout_s:.0f} s "
            f"({self.pool.ready} of {len(slots)} workers ready, {self.pool.replaced} replaced so far, "
            f"{len(call.jobs) - len(call.results)} jobs unfinished). The iteration was not applied. Check the "
            f"cluster (`ray status`); raise the limit with --set worker_timeout_s=..."
        )

    def close(self) -> None:
        self.pool.close()
        self.scorer.close()
        self._cluster.close()  # shuts down a cluster that this executor started
