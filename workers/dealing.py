"""How the Ray executor deals one call's jobs to its workers: static dealing and work stealing.

A call's jobs go out in chunks whose sizes are planned per call (`chunk_sizes`: the fewest whole
rounds of one chunk per worker with chunks of at most MAX_CHUNK_JOBS, split evenly), each to a
worker with nothing to do, so a call of J jobs on W workers is dealt as J/W jobs per worker (to
within a chunk where the workers differ in speed). A worker steps a chunk's episodes in lockstep
(core/rollout.py), where the Python cost of a step is shared by all the chunk's episodes, so one
large chunk per worker beats many small ones even where episode lengths vary. A second chunk is
queued on a worker only while the queue holds more than a chunk for every worker, so no worker
waits on a round trip then. Measurements behind these choices: experiments/results/bench/.

`StealDealing` (dealing = "steal", the default) deals as `StaticDealing` does, and once a call's
jobs are all dealt, a worker with nothing to do asks a chunk still running on another worker of
its node for half of its work (`steal`): at its next lockstep step that chunk gives half of its
jobs not yet started and half of its episodes in progress, each with its MuJoCo state, step
count, sums and observations so far (core/rollout.py), and the idle worker goes on with them, bit
for bit, and may be asked in turn. What is given goes through the node's object store, never the
network. A job a chunk gave away is in no chunk's results but the receiver's: if the answer
carrying it is lost, `deal_missing` deals it again. A call shorter than STEAL_AFTER_S steals
nothing.
"""

from __future__ import annotations

import math
import pickle
import time
from collections import deque
from typing import Callable, Sequence

import ray
from ray import exceptions as ray_errors

from meps_dist.core.messages import RolloutContext, RolloutJob, RolloutResult
from meps_dist.core.rollout import JobFailure
from meps_dist.errors import RolloutError
from workers.pool import Chunk, Give, Slot, WorkerPool

# A chunk holds at most this many jobs: as many as a worker steps in lockstep (sims.MAX_SLOTS),
# and few enough that a healthy chunk always answers well within worker_timeout_s (64 Ant
# episodes take about 25 s on one core), whatever N and M are.
MAX_CHUNK_JOBS = 64
IN_FLIGHT_PER_WORKER = 2
# A job whose worker died this many times is taken to be what kills it.
MAX_ATTEMPTS_PER_JOB = 3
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


class Call:
    """One evaluate() call on the workers, number `number`: its jobs still queued, its results,
    its failure, and (dealing = "steal") whom it asked to give. `send(handle, jobs, *extra)`
    sends a chunk with the call's context and returns the call's object reference."""

    def __init__(self, number: int, context: RolloutContext | None, jobs: Sequence[RolloutJob], send: Callable):
        self.number, self.context, self.jobs, self.send = number, context, jobs, send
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
        # (dealing = "steal") the workers asked to give, by id of handle, less those that gave (and
        # those whose chunk was not running then, up to MAX_REASKS times): one whose chunk answered
        # that it gives nothing is not asked again in this call
        self.asked: set[int] = set()
        self.reasks: dict[int, int] = {}
        self.busy_s = 0.0  # the workers' seconds computing its chunks
        self.bytes_received = 0

    def raise_failure(self) -> None:
        if self.failure:
            raise RolloutError(self.failure[0].message(self.context.iteration))

    def waiting(self) -> int:
        return len(self.suspects) + len(self.queue)

    def done(self) -> bool:
        return len(self.results) >= len(self.jobs)

    def next_chunk(self) -> list[RolloutJob]:
        if self.suspects:
            return [self.suspects.popleft()]
        size = self.sizes.popleft() if self.sizes else self.chunk
        return [self.queue.popleft() for _ in range(min(size, len(self.queue)))]

    def on_chunk(self, entry: Chunk, value) -> None:
        """A chunk's answer: its results, or (value None: its worker died) its jobs to run again,
        each alone; a job whose worker died MAX_ATTEMPTS_PER_JOB times alone is taken to be the cause."""
        chunk = entry.jobs
        if value is None:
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
        self.busy_s += busy_s
        if isinstance(out, JobFailure):
            self.failure.append(out)
            return
        self.bytes_received += size
        for result in out:
            self.results[result.job_id] = result


class StaticDealing:
    """One chunk per worker a round (see the module docstring); nothing moves once dealt."""

    name = "static"

    def __init__(self, pool: WorkerPool, log: Callable[[str], None]):
        self.pool, self.log = pool, log
        self.bytes_sent = 0  # the pickled chunks sent

    def deal(self, call: Call) -> None:
        """Give each ready worker its chunk(s) of the call's waiting jobs."""
        if not call.waiting():  # (the common case once a call's jobs are dealt: nothing to look at)
            return
        ready_slots = self.pool.ready_slots()
        if call.sizes is None:  # (planned for the workers ready when the call's first chunk goes out)
            call.sizes = deque(chunk_sizes(call.waiting(), len(ready_slots)))
            call.chunk = call.sizes[0] if call.sizes else 1
        for slot in ready_slots:
            if not call.waiting():
                break
            # NOTE: one chunk at a time while jobs run alone, so that a death blames the job it ran
            while call.waiting() and self.pool.in_flight(slot) < (
                IN_FLIGHT_PER_WORKER if call.waiting() > call.chunk * len(ready_slots) and not call.suspects else 1
            ):
                chunk = call.next_chunk()
                self.bytes_sent += len(pickle.dumps(chunk, protocol=pickle.HIGHEST_PROTOCOL))
                self.pool.pend(self._send(call, slot, chunk), Chunk(slot, slot.handle, chunk, call.number))

    def _send(self, call: Call, slot: Slot, chunk: list):
        return call.send(slot.handle, chunk)

    def wait_s(self, call: Call) -> float:
        """How long the executor may wait for an answer before it deals again."""
        return 1.0

    def given(self, call: Call | None, entry: Give, ref) -> bool:
        """A `give`'s answer (only stealing asks for them)."""
        return True

    def end(self, call: Call) -> None:
        """The call's results are all in: `give`s still pending (a stealing call's, this one's or
        an earlier one's whose chunks have ended, so each answers nothing) free their thieves for
        the next call at once, and their answers, when they come, are dropped (`given`)."""
        for ref, entry in list(self.pool.pending.items()):
            if isinstance(entry, Give) and entry.handle is not None:
                self.pool.release(entry, ref)


class StealDealing(StaticDealing):
    """Static dealing, then an idle worker takes half of a running chunk's work (module docstring)."""

    name = "steal"

    def __init__(self, pool: WorkerPool, log: Callable[[str], None]):
        super().__init__(pool, log)
        self.jobs_given = 0  # jobs one worker's chunk gave another's so far
        # the bytes of the arrays they took with them (states, observations so far): worker to
        # worker through their node's object store, never by way of the driver
        self.bytes_given = 0

    def deal(self, call: Call) -> None:
        self.deal_missing(call)
        super().deal(call)
        self.steal(call)

    def _send(self, call: Call, slot: Slot, chunk: list):
        return call.send(slot.handle, chunk, None, call.number)  # (no episodes given; it may give)

    def wait_s(self, call: Call) -> float:
        young = STEAL_AFTER_S - (time.monotonic() - call.started)  # (a call that may steal soon looks again then)
        return min(1.0, young) if young > 0 else 1.0

    def steal(self, call: Call) -> None:
        """Once a call's jobs are all dealt, a worker with nothing to do asks a chunk of the call
        still running on another worker of its node (the one with the most jobs) for half of its
        work (workers/actor.py, `give`); what it gives goes on in a chunk on the idle worker
        (`given`). A chunk that answered that it gives nothing is not asked again in the call,
        nor is a worker that cannot give (gymnasium's simulations).
        NOTE: of its node only: what is given (MuJoCo states, the observations so far) goes
        through the node's object store, and never over the network, where only seeds and
        scalars travel."""
        if call.waiting() or time.monotonic() - call.started < STEAL_AFTER_S:
            return
        idle = [s for s in self.pool.ready_slots() if self.pool.in_flight(s) == 0]
        if not idle:
            return
        running: dict[int, list] = {}
        for entry in self.pool.pending.values():
            if (
                isinstance(entry, Chunk)
                and entry.call == call.number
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
            self.pool.pend(victim.give.remote(call.number), Give(thief, thief.handle, victim, call.number))

    def deal_missing(self, call: Call) -> None:
        """Jobs neither done, waiting nor running, once no chunk or `give` of the call is pending,
        are dealt again: those a chunk gave away when the answer that carried them was lost (its
        worker died just after, say). They run from their start, to the same numbers."""
        if (
            call.waiting()
            or call.done()
            or any(isinstance(e, (Chunk, Give)) and e.call == call.number for e in self.pool.pending.values())
        ):
            return
        missing = [job for job in call.jobs if job.job_id not in call.results]
        self.log(
            f"meps-dist: {len(missing)} jobs given from one worker to another were not run (the answer that "
            f"carried them was lost); dealing them again"
        )
        call.queue.extend(missing)

    def given(self, call: Call | None, entry: Give, ref) -> bool:
        """A `give` answered: what was given runs on the thief (or, if it is gone, again on any
        worker, each job alone), and is no longer its victim's chunk's to answer for."""
        try:
            value = ray.get(ref)
        except ray_errors.RayError:  # the victim is gone: its chunk's jobs run again (on_chunk), or
            value = ([], 0, None)  # those it gave do if the answer is what was lost (deal_missing)
        if call is None or entry.call != call.number or entry.handle is None:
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
        for other in self.pool.pending.values():
            if isinstance(other, Chunk) and other.handle is entry.victim and other.call == call.number:
                other.jobs[:] = [job for job in other.jobs if job.job_id not in ids]
        call.asked.discard(id(entry.victim))  # (it may give again: it gave now)
        thief = entry.thief
        if not thief.ready or thief.handle is not entry.handle:
            call.suspects.extend(jobs)
            return True
        chunk = Chunk(thief, thief.handle, list(jobs), call.number, given=True)
        self.bytes_sent += len(pickle.dumps(jobs, protocol=pickle.HIGHEST_PROTOCOL))
        # (the reference, in a list so that Ray does not resolve it: the thief fetches it from its
        # node's object store itself, and runs the jobs from their start if it cannot, or if there
        # is none)
        self.pool.pend(call.send(thief.handle, list(jobs), boxed, call.number), chunk)
        return True


DEALINGS = {dealing.name: dealing for dealing in (StaticDealing, StealDealing)}
