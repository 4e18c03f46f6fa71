"""The Ray executor: rollout jobs on Ray actors, one CPU each, anywhere in a cluster.

Per iteration the context (mu and the frozen normaliser) travels with each chunk where the copies
its first dealing needs come to at most INLINE_CONTEXT_BYTES (a small policy on a few workers),
else it goes into the object store once and the chunks carry its reference; jobs go out in
chunks whose sizes are planned per call (`chunk_sizes`: the fewest whole rounds of one chunk
per worker with chunks of at most MAX_CHUNK_JOBS, split evenly), each to a worker with nothing to
do, so a call of J jobs on W workers is dealt as J/W jobs per worker (to within a chunk where the
workers differ in speed). Before, a worker with nothing to do took min(MAX_CHUNK_JOBS, its share of
what was left), which left the last round short: ARS's 461 Humanoid jobs went 256 to one worker and
205 to the other, a tenth of each iteration idle. A worker steps a chunk's episodes in lockstep
(core/rollout.py), where the Python cost of a step is shared by all the chunk's episodes, so one
large chunk per worker beats many small ones even where episode lengths vary (Hopper): holding back
a tail of small chunks for balance cut the idle time from 13% to 5% there but lowered the
throughput by 10%, the extra lockstep steps costing more than the idling. A second chunk is queued
on a worker only while the queue holds more than a chunk for every worker, so no worker waits on a
round trip then. Results come back keyed by job id, so completion order, worker count and retries
never change a number.

With `dealing = "steal"` a call is dealt as with static dealing, and once its jobs are all
dealt, a worker with nothing to do asks a chunk still running on another worker of its node for
half of its work (`_steal`): at its next lockstep step that chunk gives half of its jobs not yet
started and half of its episodes in progress, each with its MuJoCo state, step count, sums and
observations so far (core/rollout.py), and the idle worker goes on with them, bit for bit, and
may be asked in turn. So the workers run out of work close together, however unequal the
episodes and the cores' speeds (what is left when nothing more is worth giving: under MIN_GIVE_S
of work, or a last episode), and each lockstep stays as wide as static dealing's until the end. A
job a chunk gave away is in no chunk's results but the receiver's: if the answer carrying it is
lost, `_deal_missing` deals it again. What is given is put in the giver's node's object store and
fetched from there by the receiver, a worker of the same node: it never crosses the network, and
only its reference passes through the driver. It works on the fast MuJoCo path (a gymnasium
environment's state is not a value: there a chunk gives nothing). A call shorter than
STEAL_AFTER_S steals nothing.

With `score_on = "scorer"` a call's evaluation episodes (the mean policy, no noise) run on the
scorer, a Ray actor of their own on the driver's node that takes no CPU from the cluster's
count, while the workers run the training episodes, when they are at most a worker's share of
the call: ARS's 17 Hopper episodes (N = 8 and one evaluation) go 9 to one worker and 8 to the
other, so that one worker idles an episode's time every iteration (about 1/18). It pays where
the driver's node has a core that no worker uses (1 worker on 2 cores: +5% steps/s); with as
many workers as cores it costs (-15% on Hopper with 2 workers on 2 cores: its lone episode
steps with no lockstep companions and takes a worker's core), so "workers" is the default.
The scorer is a process apart so that a task that crashes its process takes the scorer with it,
not the learner: its episodes then run again on the workers, and a new scorer starts at the next
call (after MAX_FAILED_STARTS losses in a row the workers keep them). The numbers are those of
the workers' (core/rollout.py, the same function).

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
import math
import pickle
import time
from collections import deque
from dataclasses import dataclass, field, replace
from typing import Any, Callable, Sequence

import ray
from ray import exceptions as ray_errors

from meps_dist.core.messages import NO_OFFSET, RolloutContext, RolloutJob, RolloutResult
from meps_dist.core.rollout import JobFailure
from meps_dist.engine.executor import Executor, WorkerSpec
from meps_dist.errors import MepsError, RolloutError, WorkersLostError
from workers.actor import RemoteRolloutWorker
from workers.cluster import cluster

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
# How long a silent worker gets to answer `alive` before it counts as lost.
ALIVE_TIMEOUT_S = 10.0
# NOTE: a third dealing, a job feed from which workers took more jobs as their episodes ended, was
# removed: stealing left less idle and more steps per second wherever both were measured
# (experiments/results/bench/issue16/).
DEALINGS = ("static", "steal")
# A call's context goes inline with each of its chunks (and the scorer's) while the copies of its
# first dealing come to at most this many bytes, and into the object store once otherwise: a put
# and its reference cost about 4 ms more per call than the same context inline (2 workers,
# experiments/results/bench/issue16/inline-context/), a tenth of an InvertedPendulum iteration
# from scratch. The limit itself is a judgement, not a measurement: past it, copies of a large
# policy or to many workers would cost the driver's network more than a put (Ray itself puts any
# argument over 100 KiB). On 2 workers the Humanoids' contexts (53 KB) are put, Ant's (8.8 KB)
# past 384 jobs a call (8 chunks), and from 8 workers on Ant's always.
INLINE_CONTEXT_BYTES = 64 * 1024
SCORE_ON = ("scorer", "workers")
# dealing = "steal": a worker with nothing to do asks for work only once the call has run this
# long. A give that finds nothing worth giving still costs a round trip or two (1-3 ms), which
# on InvertedPendulum's 40-60 ms calls from scratch cost 13% of the steps per second
# (experiments/results/bench/issue16/steal/); what a call of 0.2 s can leave idle is 10-20 ms.
STEAL_AFTER_S = 0.2
# dealing = "steal": how many times in a call a worker whose chunk was not running when asked (it
# had just ended, or not begun) is asked again; a bound, so that the driver cannot spin on it.
MAX_REASKS = 8


def chunk_sizes(jobs: int, workers: int) -> list[int]:
    """The sizes of a call's chunks, in dealing order: `jobs` in the fewest whole rounds of one
    chunk per worker with chunks of at most MAX_CHUNK_JOBS, split as evenly as whole jobs allow
    (the smaller first: the larger come in the last rounds, at most one a worker a round), so
    that equal workers get equal shares to within one job."""
    workers = max(1, workers)
    chunks = workers * max(1, math.ceil(jobs / (workers * MAX_CHUNK_JOBS)))
    chunks = max(1, min(chunks, jobs))
    small, extra = divmod(jobs, chunks)
    return [small] * (chunks - extra) + [small + 1] * extra


@dataclass(frozen=True)
class _ContextArg:
    """A call's context as its remote calls take it: the context itself (`per_send`: the bytes
    each call carries) or its object-store reference (`per_send` 0: put once, counted once)."""

    value: Any
    per_send: int = 0


def is_mean_policy(job: RolloutJob) -> bool:
    """A job that runs the mean policy itself (an evaluation episode): no noise, no parameters of its own."""
    return job.noise_offset == NO_OFFSET and job.params is None and job.param_std == 0.0


@dataclass
class _Slot:
    index: int
    handle: Any
    ready: bool = False
    info: dict = field(default_factory=dict)
    failed_starts: int = 0  # replacements in a row that died before answering
    retired: bool = False  # given up after MAX_FAILED_STARTS


@dataclass(frozen=True)
class _Ping:
    """A pending `info` call: a worker starting."""

    slot: _Slot
    handle: Any


@dataclass(frozen=True)
class _Chunk:
    """A pending `run` call: `jobs` on a worker, in evaluate() call number `call`."""

    slot: _Slot
    handle: Any
    jobs: list
    call: int
    given: bool = False  # (dealing = "steal") it goes on with what another chunk gave


@dataclass(frozen=True)
class _Give:
    """A pending `give` call (dealing = "steal"): the chunk running on `victim` asked for some of
    its work for `thief`, a worker with nothing to do (reserved for it meanwhile)."""

    thief: _Slot
    handle: Any  # the thief's handle when asked; None once its call is over (`_release_gives`)
    victim: Any
    call: int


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
        self.spec = spec
        self.score_on = score_on
        self._scorer = None  # the scorer's actor handle, started at the first call that has work for it
        self._scorer_losses = 0  # scorers lost in a row
        self.jobs_scored = 0  # evaluation jobs the scorer ran so far
        self.worker_timeout_s = worker_timeout_s
        self.log = log
        self.dealing = dealing
        self.jobs_given = 0  # jobs one worker's chunk gave another's (dealing = "steal") so far
        # the bytes of the arrays they took with them (states, observations so far): worker to
        # worker through their node's object store, never by way of the driver
        self.bytes_given = 0
        self._current: _Call | None = None  # the evaluate() call in progress
        self._slots: list[_Slot] = []
        self._pending: dict[Any, _Ping | _Chunk] = {}
        self._flight: dict[int, int] = {}  # id(handle) -> its chunks pending
        self._cluster = contextlib.ExitStack()
        cpus = self._cluster.enter_context(cluster(address, workers))
        if cpus < 1:
            self.close()
            raise MepsError(
                "the Ray cluster has no CPUs for rollout workers; add a worker node (`ray start --address ...`)"
            )
        if workers > cpus:
            # NOTE: the others are Ray actors waiting for a CPU: a node that joins mid-run (or that
            # an autoscaler adds for them) starts them, and the run uses them from then on
            log(
                f"meps-dist: --workers {workers} is more than the cluster's {cpus} CPUs; using {cpus} workers now, "
                f"the other {workers - cpus} when nodes with free CPUs join"
            )
        self.bytes_sent = 0
        self.bytes_received = 0
        self.busy_s = 0.0
        self.workers_replaced = 0
        self._call = 0  # evaluate() calls so far: a chunk left over from a failed call is ignored
        self._started = False
        self._slots = [self._spawn(i) for i in range(workers)]
        self._wait_until_ready(min(workers, cpus))
        self._started = True

    @property
    def workers(self) -> int:
        """Workers ready now (results never depend on it: they are reassembled by job id)."""
        return sum(s.ready for s in self._slots)

    # --- workers --------------------------------------------------------------------------
    def _spawn(self, index: int) -> _Slot:
        handle = RemoteRolloutWorker.remote(self.spec, index)
        slot = _Slot(index, handle)
        self._pending[handle.info.remote()] = _Ping(slot, handle)
        return slot

    def _replace(self, slot: _Slot) -> None:
        try:
            ray.kill(slot.handle, no_restart=True)
        except Exception:  # noqa: BLE001 - it is already gone
            pass
        fresh = RemoteRolloutWorker.remote(self.spec, slot.index)
        slot.handle, slot.ready, slot.info = fresh, False, {}
        self._pending[fresh.info.remote()] = _Ping(slot, fresh)
        self.workers_replaced += 1

    def _wait_until_ready(self, wanted: int) -> None:
        limit = max(self.worker_timeout_s, STARTUP_TIMEOUT_S)
        deadline = time.monotonic() + limit
        while (
            self.workers < wanted and not all(s.ready or s.retired for s in self._slots) and time.monotonic() < deadline
        ):
            self._collect(timeout_s=1.0, on_chunk=None)
        if not any(s.ready for s in self._slots):
            self.close()
            raise WorkersLostError(
                f"no Ray worker started within {limit:.0f} s; check the cluster's free CPUs (`ray status`)"
            )

    def call_workers(self, method: str, *args) -> list:
        """Call `method` on every ready worker at once and return their answers (meps-dist bench)."""
        return ray.get([getattr(s.handle, method).remote(*args) for s in self._slots if s.ready])

    def worker_info(self) -> list[dict]:
        """name, pid and node id of every ready worker."""
        return [dict(s.info) for s in self._slots if s.ready]

    def _in_flight(self, slot: _Slot) -> int:
        return self._flight.get(id(slot.handle), 0)

    def _pend(self, ref, entry: "_Chunk | _Give") -> None:
        """`entry`, a call on a worker (a chunk, or a `give` asked for it), pending under `ref`:
        the worker counts one more call in flight."""
        self._pending[ref] = entry
        self._flight[id(entry.handle)] = self._flight.get(id(entry.handle), 0) + 1

    def _took(self, ref) -> _Ping | _Chunk | _Give:
        """The pending call of `ref`, no longer pending."""
        entry = self._pending.pop(ref)
        if isinstance(entry, _Chunk) or (isinstance(entry, _Give) and entry.handle is not None):
            self._flight[id(entry.handle)] -= 1  # (its pending calls keep the handle, and so its id, alive)
        return entry

    def _collect(self, timeout_s: float, on_chunk) -> bool:
        """Handle the finished calls, waiting up to `timeout_s` for the first; True if a worker
        answered. All those finished by then are handled in one go: one ray.wait over the pending
        calls per answer made a call of W workers cost O(W^2) waits (experiments/bench_scale.py)."""
        if not self._pending:
            time.sleep(min(timeout_s, 0.05))
            return False
        pending = list(self._pending)
        ready, rest = ray.wait(pending, num_returns=1, timeout=timeout_s)
        if not ready:
            return False
        if rest:
            ready += ray.wait(rest, num_returns=len(rest), timeout=0)[0]
        answered = False
        for ref in ready:
            answered |= self._handle(ref, on_chunk)
        return answered

    def _handle(self, ref, on_chunk) -> bool:
        """One finished call; True if a worker answered (False: it was lost)."""
        entry = self._took(ref)
        if isinstance(entry, _Give):
            return self._given(entry, ref)
        current = isinstance(entry, _Chunk) and on_chunk is not None and entry.call == self._call
        try:
            value = ray.get(ref)
        except WORKER_LOST as exc:
            if current:
                on_chunk(entry, None)
            if entry.handle is entry.slot.handle:
                self._worker_lost(entry, exc)
            return False
        except ray_errors.RayError as exc:  # not a lost worker: a message that could not be (de)serialised, say
            detail = f"{type(exc).__name__}: {str(exc)[-3000:]}"
            name = entry.slot.info.get("name", f"worker {entry.slot.index}")
            raise RolloutError(f"a Ray call to {name} failed: {detail}") from None
        if isinstance(entry, _Ping):
            entry.slot.ready, entry.slot.info, entry.slot.failed_starts = True, value, 0
            if self._started:
                self.log(
                    f"meps-dist: {value.get('name', f'worker {entry.slot.index}')} started; {self.workers} workers now"
                )
        elif current:
            on_chunk(entry, value)
        return True

    def _worker_lost(self, entry: _Ping | _Chunk, exc: Exception) -> None:
        """Replace the worker of `entry`, or give its slot up after MAX_FAILED_STARTS failed starts."""
        slot = entry.slot
        if isinstance(entry, _Ping):
            slot.failed_starts += 1
            if slot.failed_starts >= MAX_FAILED_STARTS:
                # NOTE: the slot is given up, not the run: the other workers carry on
                slot.retired = True
                self.log(
                    f"meps-dist: worker {slot.index} failed to start {MAX_FAILED_STARTS} times in a row; "
                    f"giving it up. The last error: {str(exc)[-1500:]}"
                )
                if all(s.retired for s in self._slots):
                    raise WorkersLostError(
                        f"no Ray worker could be started; the last error: {str(exc)[-1500:]}"
                    ) from None
                return
        name = slot.info.get("name", f"worker {slot.index}")
        self.log(
            f"meps-dist: {name} lost ({type(exc).__name__}); its jobs run again on the other workers, "
            f"and a replacement starts when a CPU is free"
        )
        self._replace(slot)

    # --- the executor interface ---------------------------------------------------------------
    def evaluate(self, context: RolloutContext, jobs: Sequence[RolloutJob]) -> list[RolloutResult]:
        scoring = self._scoring_jobs(jobs)
        # the copies inline would take: the first dealing's chunks (a worker lost adds some) and the
        # scorer's call
        sends = len(chunk_sizes(len(jobs) - len(scoring), self.workers)) + bool(scoring)
        arg = self._context_arg(context, sends)
        scorer = self._scorer_handle() if scoring else None
        if scorer is None:
            return self._evaluate_on_workers(context, jobs, arg)
        scored = self._run(scorer, arg, scoring)
        ids = {job.job_id for job in scoring}
        by_id = {r.job_id: r for r in self._evaluate_on_workers(context, [j for j in jobs if j.job_id not in ids], arg)}
        by_id.update((r.job_id, r) for r in self._scorer_results(scorer, scored, context, scoring, arg))
        return [by_id[job.job_id] for job in jobs]

    def _context_arg(self, context: RolloutContext, sends: int) -> _ContextArg:
        """The context inline, where `sends` copies of it come to at most INLINE_CONTEXT_BYTES,
        else put once (see INLINE_CONTEXT_BYTES)."""
        size = len(pickle.dumps(context, protocol=pickle.HIGHEST_PROTOCOL))
        if size * sends <= INLINE_CONTEXT_BYTES:
            return _ContextArg(context, size)
        self.bytes_sent += size
        return _ContextArg(ray.put(context))

    def _run(self, handle, arg: _ContextArg, *args):
        """`handle.run` with the call's context, counting the copy it carries where it is inline."""
        self.bytes_sent += arg.per_send
        return handle.run.remote(arg.value, *args)

    # --- the scorer -----------------------------------------------------------------------
    def _scoring_jobs(self, jobs: Sequence[RolloutJob]) -> list[RolloutJob]:
        """The jobs of a call for the scorer (score_on = "scorer"): its evaluation episodes (mu
        itself, no noise), when the call has others for the workers and they are at most a
        worker's share of it (ceil(jobs / (workers + 1)))."""
        if self.score_on != "scorer" or self._scorer_losses >= MAX_FAILED_STARTS:
            return []
        scoring = [job for job in jobs if is_mean_policy(job)]
        if not scoring or len(scoring) == len(jobs) or len(scoring) > math.ceil(len(jobs) / (max(self.workers, 1) + 1)):
            return []
        return scoring

    def _scorer_handle(self):
        """The scorer, started on the driver's node if there is none (its first call waits for it)."""
        if self._scorer is None:
            from ray.util.scheduling_strategies import NodeAffinitySchedulingStrategy

            here = ray.get_runtime_context().get_node_id()
            # NOTE: hard affinity: with soft=True Ray put it on another node in 2 of 3 runs of
            # tests/test_multihost.py, where it died with that node
            self._scorer = RemoteRolloutWorker.options(
                num_cpus=0, scheduling_strategy=NodeAffinitySchedulingStrategy(here, soft=False)
            ).remote(self.spec, -1, scorer=True)
            self._scorer_info = self._scorer.info.remote()  # (its name, for messages)
        return self._scorer

    def _scorer_results(
        self, scorer, scored, context: RolloutContext, jobs: list, arg: _ContextArg
    ) -> list[RolloutResult]:
        """The scorer's results for `jobs`; if it is lost, the jobs run on the workers instead."""
        while True:
            try:
                out, _, size = ray.get(scored, timeout=self.worker_timeout_s)
                break
            except ray_errors.GetTimeoutError:
                try:  # slow (a loaded machine, a long episode) or gone?
                    if ray.get(scorer.alive.remote(), timeout=ALIVE_TIMEOUT_S):
                        self.log(
                            f"meps-dist: the scorer has not answered for {self.worker_timeout_s:.0f} s, but is "
                            f"alive; waiting on"
                        )
                        continue
                except (ray_errors.RayError, ray_errors.GetTimeoutError):
                    pass
                reason = f"no answer for {self.worker_timeout_s:.0f} s"
            except WORKER_LOST as exc:
                reason = type(exc).__name__
            except ray_errors.RayError as exc:  # not a lost process: a message that could not be (de)serialised, say
                raise RolloutError(
                    f"a Ray call to the scorer failed: {type(exc).__name__}: {str(exc)[-3000:]}"
                ) from None
            self._scorer_losses += 1
            name = "the scorer"
            with contextlib.suppress(Exception):
                name = ray.get(self._scorer_info, timeout=0)["name"]
            with contextlib.suppress(Exception):
                ray.kill(scorer, no_restart=True)
            self._scorer = None
            later = (
                "a new scorer starts at the next call"
                if self._scorer_losses < MAX_FAILED_STARTS
                else f"after {MAX_FAILED_STARTS} scorers lost in a row, the workers run them from now on"
            )
            self.log(
                f"meps-dist: {name} lost ({reason}); its {len(jobs)} evaluation episode(s) run again on "
                f"the workers, and {later}"
            )
            return self._evaluate_on_workers(context, jobs, arg)
        self._scorer_losses = 0
        self.bytes_received += size
        if isinstance(out, JobFailure):
            raise RolloutError(out.message(context.iteration))
        self.jobs_scored += len(jobs)
        return out

    def _evaluate_on_workers(
        self, context: RolloutContext, jobs: Sequence[RolloutJob], arg: _ContextArg
    ) -> list[RolloutResult]:
        self._call += 1
        call = self._current = _Call(self, context, jobs, arg)
        last_answer = time.monotonic()
        while len(call.results) < len(jobs):
            call.raise_failure()
            stealing = self.dealing == "steal"
            if stealing:
                self._deal_missing(call)
            self._dispatch(call, arg)
            if stealing:
                self._steal(call)
            # (a call that may steal soon looks again when it may)
            young = STEAL_AFTER_S - (time.monotonic() - call.started) if stealing else 0.0
            if self._collect(timeout_s=min(1.0, young) if young > 0 else 1.0, on_chunk=call.on_chunk):
                last_answer = time.monotonic()
            elif time.monotonic() - last_answer > self.worker_timeout_s:
                busy = self._busy_and_alive()
                if busy:  # slow, not lost (a loaded machine, long episodes): wait on, and say so
                    self.log(
                        f"meps-dist: no Ray worker answered for {self.worker_timeout_s:.0f} s, but {busy} of those "
                        f"running this iteration's chunks are alive; waiting on (Ctrl-C stops the run at its "
                        f"last checkpoint)"
                    )
                    last_answer = time.monotonic()
                    continue
                live = sum(s.ready for s in self._slots)
                raise WorkersLostError(
                    f"iteration {context.iteration + 1}: no Ray worker answered for {self.worker_timeout_s:.0f} s "
                    f"({live} of {len(self._slots)} workers ready, {self.workers_replaced} replaced so far, "
                    f"{len(jobs) - len(call.results)} jobs unfinished). The iteration was not applied. Check the "
                    f"cluster (`ray status`); raise the limit with --set worker_timeout_s=..."
                )
        call.raise_failure()
        self._release_gives()
        return [call.results[job.job_id] for job in jobs]

    def _release_gives(self) -> None:
        """The call's `give`s still pending once its results are all in (their chunks have ended,
        so each answers nothing): their thieves are free for the next call at once, and the
        answers, when they come, are dropped (`_given`)."""
        for ref, entry in list(self._pending.items()):
            if isinstance(entry, _Give) and entry.handle is not None:
                self._flight[id(entry.handle)] -= 1
                self._pending[ref] = replace(entry, handle=None)

    def _busy_and_alive(self, timeout_s: float = ALIVE_TIMEOUT_S) -> int:
        """How many of the workers running a chunk of this call answer `alive` (a method with a
        thread of its own) within `timeout_s`."""
        handles = {
            id(e.handle): e.handle for e in self._pending.values() if isinstance(e, _Chunk) and e.call == self._call
        }
        if not handles:
            return 0
        refs = [h.alive.remote() for h in handles.values()]
        ready, _ = ray.wait(refs, num_returns=len(refs), timeout=timeout_s)
        answered = 0
        for ref in ready:
            try:
                answered += bool(ray.get(ref))
            except ray_errors.RayError:
                pass
        return answered

    def _dispatch(self, call: "_Call", arg: _ContextArg) -> None:
        """Give each ready worker its chunk(s) of the call's waiting jobs (see the module docstring)."""
        if not call.waiting():  # (the common case once a call's jobs are dealt: nothing to look at)
            return
        ready_slots = [s for s in self._slots if s.ready]
        if call.sizes is None:  # (planned for the workers ready when the call's first chunk goes out)
            call.sizes = deque(chunk_sizes(call.waiting(), len(ready_slots)))
            call.chunk = call.sizes[0] if call.sizes else 1
        for slot in ready_slots:
            if not call.waiting():
                break
            # NOTE: one chunk at a time while jobs run alone, so that a death blames the job it ran
            while call.waiting() and self._in_flight(slot) < (
                IN_FLIGHT_PER_WORKER if call.waiting() > call.chunk * len(ready_slots) and not call.suspects else 1
            ):
                chunk = call.next_chunk()
                self.bytes_sent += len(pickle.dumps(chunk, protocol=pickle.HIGHEST_PROTOCOL))
                steal = (None, self._call) if self.dealing == "steal" else ()
                self._pend(self._run(slot.handle, arg, chunk, *steal), _Chunk(slot, slot.handle, chunk, self._call))

    def _steal(self, call: "_Call") -> None:
        """dealing = "steal": once a call's jobs are all dealt, a worker with nothing to do asks a
        chunk of the call still running on another worker of its node (the one with the most
        jobs) for half of its work (workers/actor.py, `give`); what it gives goes on in a chunk on
        the idle worker (`_given`). A chunk that answered that it gives nothing is not asked again
        in the call, nor is a worker that cannot give (gymnasium's simulations).
        NOTE: of its node only: what is given (MuJoCo states, the observations so far) goes
        through the node's object store, and never over the network, where only seeds and
        scalars travel."""
        if call.waiting() or time.monotonic() - call.started < STEAL_AFTER_S:
            return
        idle = [s for s in self._slots if s.ready and self._in_flight(s) == 0]
        if not idle:
            return
        running: dict[int, list] = {}
        for entry in self._pending.values():
            if (
                isinstance(entry, _Chunk)
                and entry.call == self._call
                and id(entry.handle) not in call.asked
                and entry.slot.info.get("can_give")
            ):
                node = entry.slot.info.get("node_id")
                running.setdefault(id(entry.handle), [entry.handle, 0, node])[1] += len(entry.jobs)
        victims = sorted(running.values(), key=lambda v: -v[1])
        for thief in idle:
            mine = [v for v in victims if v[2] == thief.info.get("node_id")]
            if not mine:
                continue
            victim = mine[0][0]
            victims.remove(mine[0])
            call.asked.add(id(victim))
            self._pend(victim.give.remote(self._call), _Give(thief, thief.handle, victim, self._call))

    def _deal_missing(self, call: "_Call") -> None:
        """dealing = "steal": jobs neither done, waiting nor running, once no chunk or `give` of
        the call is pending, are dealt again: those a chunk gave away when the answer that
        carried them was lost (its worker died just after, say). They run from their start, to
        the same numbers."""
        if (
            call.waiting()
            or len(call.results) >= len(call.jobs)
            or any(isinstance(e, (_Chunk, _Give)) and e.call == self._call for e in self._pending.values())
        ):
            return
        missing = [job for job in call.jobs if job.job_id not in call.results]
        self.log(
            f"meps-dist: {len(missing)} jobs given from one worker to another were not run (the answer that "
            f"carried them was lost); dealing them again"
        )
        call.queue.extend(missing)

    def _given(self, entry: _Give, ref) -> bool:
        """A `give` answered: what was given runs on the thief (or, if it is gone, again on any
        worker, each job alone), and is no longer its victim's chunk's to answer for."""
        call = self._current
        try:
            value = ray.get(ref)
        except ray_errors.RayError:  # the victim is gone: its chunk's jobs run again (on_chunk), or
            value = ([], 0, None)  # those it gave do if the answer is what was lost (_deal_missing)
        if call is None or entry.call != self._call or entry.handle is None:
            return True
        if value is None:  # no chunk of the call ran there at that moment: it may be asked again, a few times
            call.reasks[id(entry.victim)] = call.reasks.get(id(entry.victim), 0) + 1
            if call.reasks[id(entry.victim)] <= MAX_REASKS:
                call.asked.discard(id(entry.victim))
            return True
        jobs, size, boxed = value
        if not jobs:
            return True
        self.jobs_given += len(jobs)
        self.bytes_given += size
        ids = {job.job_id for job in jobs}
        for other in self._pending.values():
            if isinstance(other, _Chunk) and other.handle is entry.victim and other.call == self._call:
                other.jobs[:] = [job for job in other.jobs if job.job_id not in ids]
        call.asked.discard(id(entry.victim))  # (it may give again: it gave now)
        thief = entry.thief
        if not thief.ready or thief.handle is not entry.handle:
            call.suspects.extend(jobs)
            return True
        chunk = _Chunk(thief, thief.handle, list(jobs), self._call, given=True)
        self.bytes_sent += len(pickle.dumps(jobs, protocol=pickle.HIGHEST_PROTOCOL))
        # (the reference, in a list so that Ray does not resolve it: the thief fetches it from its
        # node's object store itself, and runs the jobs from their start if it cannot, or if there
        # is none)
        self._pend(self._run(thief.handle, call.arg, list(jobs), boxed, self._call), chunk)
        return True

    def close(self) -> None:
        for slot in self._slots:
            try:
                ray.kill(slot.handle, no_restart=True)
            except Exception:  # noqa: BLE001
                pass
        self._slots = []
        self._pending = {}
        self._flight = {}
        if self._scorer is not None:
            with contextlib.suppress(Exception):
                ray.kill(self._scorer, no_restart=True)
            self._scorer = None
        self._cluster.close()  # shuts down a cluster that this executor started


class _Call:
    """The state of one evaluate() call: the jobs still queued, the results, a failure."""

    def __init__(self, executor: RayExecutor, context: RolloutContext, jobs: Sequence[RolloutJob], arg: _ContextArg):
        self.executor = executor
        self.context = context
        self.arg = arg
        self.jobs = jobs
        # (dealing = "steal") the workers asked to give, by id of handle, less those that gave (and
        # those whose chunk was not running then, up to MAX_REASKS times): one whose chunk answered
        # that it gives nothing is not asked again in this call
        self.asked: set[int] = set()
        self.reasks: dict[int, int] = {}
        self.started = time.monotonic()
        self.queue = deque(jobs)
        # the sizes of its chunks still to deal (chunk_sizes), planned at its first dispatch, and
        # the largest; jobs dealt again (a worker lost) go in chunks of at most that
        self.sizes: deque | None = None
        self.chunk = MAX_CHUNK_JOBS
        # jobs whose worker died under them, each to run alone next, so that a death blames the
        # job that caused it and not the chunk's other jobs (nor a job beside it when something
        # outside kills workers: a chaos soak that kills one every few seconds failed that way)
        self.suspects: deque = deque()
        self.attempts: dict[int, int] = {}
        self.results: dict[int, RolloutResult] = {}
        self.failure: list[JobFailure] = []

    def raise_failure(self) -> None:
        if self.failure:
            raise RolloutError(self.failure[0].message(self.context.iteration))

    def waiting(self) -> int:
        return len(self.suspects) + len(self.queue)

    def next_chunk(self) -> list[RolloutJob]:
        if self.suspects:
            return [self.suspects.popleft()]
        size = self.sizes.popleft() if self.sizes else self.chunk
        return [self.queue.popleft() for _ in range(min(size, len(self.queue)))]

    def on_chunk(self, entry: _Chunk, value) -> None:
        chunk = entry.jobs
        if value is None:  # the worker died: its jobs run again, each alone
            if len(chunk) == 1 and not entry.given:  # only a death alone counts against a job
                job = chunk[0]
                self.attempts[job.job_id] = self.attempts.get(job.job_id, 0) + 1
                if self.attempts[job.job_id] >= MAX_ATTEMPTS_PER_JOB:
                    raise RolloutError(
                        f"iteration {self.context.iteration + 1}: the worker running job {job.job_id} died "
                        f"{MAX_ATTEMPTS_PER_JOB} times; the job itself probably crashes the worker process "
                        f"(env seed {job.seeds(self.context.run_seed, self.context.iteration)[0]}, "
                        f"noise offset {job.noise_offset}, sign {job.sign:+d})"
                    )
            self.suspects.extend(chunk)
            return
        out, busy_s, size = value
        self.executor.busy_s += busy_s
        if isinstance(out, JobFailure):
            self.failure.append(out)
            return
        self.executor.bytes_received += size
        for result in out:
            self.results[result.job_id] = result
