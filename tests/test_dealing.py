"""How the Ray executor deals a call's jobs to its workers, without Ray (workers/dealing.py): a
dealing run on fake worker handles in a simulated clock, where a job costs one time unit and a worker runs its
chunks one after another. Dealing never changes a number (results are keyed by job id); what it
decides is how long the workers idle at the end of a call."""

import heapq
import itertools

import pytest

from workers import dealing as dealing_module
from workers.dealing import (
    MAX_CHUNK_JOBS,
    MAX_REASKS,
    STEAL_AFTER_S,
    Call,
    StaticDealing,
    StealDealing,
    chunk_sizes,
)
from workers.pool import Chunk, Give, Slot, WorkerPool


def send(handle, chunk, *extra):
    """What the executor's Call sends: `run` with the call's context (here none)."""
    return handle.run.remote(None, chunk, *extra)


def pool_of(slots, log=print) -> WorkerPool:
    """A worker pool of these slots, without Ray (only its bookkeeping is used)."""
    pool = WorkerPool(spec=None, log=log, worker_timeout_s=1.0)
    pool.slots = slots
    return pool


class _Method:
    def __init__(self, worker: int, calls: list):
        self.worker, self.calls = worker, calls

    def remote(self, context, chunk, *steal):
        ref = ("ref", self.worker, len(self.calls))
        self.calls.append((self.worker, list(chunk)))
        return ref


class _Handle:
    def __init__(self, worker: int, calls: list):
        self.run = _Method(worker, calls)


def simulate(jobs: int, workers: int, speeds=None) -> tuple[list[int], list[int], float]:
    """(jobs run by each worker, the sizes of the chunks dealt, the makespan), with the worker i
    taking 1 / speeds[i] time units a job."""
    speeds = speeds or [1.0] * workers
    calls: list = []
    pool = pool_of([Slot(i, _Handle(i, calls), ready=True) for i in range(workers)])
    static = StaticDealing(pool, print)
    call = Call(1, None, list(range(jobs)), send)
    free_at = [0.0] * workers  # when each worker is through the chunks it holds
    done: list = []  # (finish time, seq, ref)
    seq = itertools.count()
    clock = 0.0

    def deal():
        before = len(calls)
        static.deal(call)
        for ref, entry in list(pool.pending.items()):
            if ref[2] >= before:  # a chunk dealt just now: it runs after those its worker holds
                worker = entry.slot.index
                free_at[worker] = max(free_at[worker], clock) + len(entry.jobs) / speeds[worker]
                heapq.heappush(done, (free_at[worker], next(seq), ref))

    deal()
    while done:
        clock, _, ref = heapq.heappop(done)
        pool.took(ref)
        deal()
    per_worker = [sum(len(chunk) for w, chunk in calls if w == i) for i in range(workers)]
    assert sorted(job for _, chunk in calls for job in chunk) == list(range(jobs))  # each job dealt once
    return per_worker, [len(chunk) for _, chunk in calls], clock


@pytest.mark.parametrize(
    "jobs,workers", [(461, 2), (17, 2), (65, 2), (129, 2), (2000, 2), (1000, 3), (20_001, 128), (7, 8)]
)
def test_equal_workers_get_equal_shares_of_a_call_to_within_one_job(jobs, workers):
    per_worker, sizes, makespan = simulate(jobs, workers)
    assert max(per_worker) - min(per_worker) <= 1
    assert makespan == -(-jobs // workers)  # the least whole jobs a worker can run
    assert max(sizes) <= MAX_CHUNK_JOBS


def test_461_humanoid_jobs_split_231_and_230_where_the_greedy_dealing_gave_256_and_205():
    per_worker, sizes, _ = simulate(461, 2)
    assert sorted(per_worker) == [230, 231]
    assert sizes == chunk_sizes(461, 2) == [57] * 3 + [58] * 5


def test_a_faster_worker_takes_more_chunks():
    per_worker, _, makespan = simulate(2000, 2, speeds=[1.0, 2.0])
    assert per_worker[1] > 1.6 * per_worker[0]
    assert makespan < 0.75 * 1000  # the slow worker alone would take 1000 units for its half


@pytest.mark.parametrize("jobs,workers", [(1, 1), (1, 4), (64, 1), (65, 1), (128, 2), (129, 2), (10_000, 7)])
def test_chunk_sizes_are_whole_rounds_of_even_chunks(jobs, workers):
    sizes = chunk_sizes(jobs, workers)
    assert sum(sizes) == jobs and max(sizes) <= MAX_CHUNK_JOBS and max(sizes) - min(sizes) <= 1
    assert sizes == sorted(sizes)
    rounds = -(-jobs // (workers * MAX_CHUNK_JOBS))
    assert len(sizes) == min(jobs, rounds * workers)


class _GiveMethod:
    def __init__(self, name: str, asked: list):
        self.name, self.asked = name, asked

    def remote(self, call):
        self.asked.append(self.name)
        return ("give", self.name)


class _Worker:
    def __init__(self, name: str, asked: list):
        self.give = _GiveMethod(name, asked)


def test_a_worker_with_nothing_to_do_asks_a_chunk_on_its_own_node_for_work():
    """dealing = "steal": an idle worker asks the running chunk of its node with the most jobs,
    never a worker of another node (what is given would cross the network) nor one that cannot
    give (gymnasium's simulations); each victim is asked by one thief at a time, and not before
    the call has run STEAL_AFTER_S."""
    asked: list = []
    nodes = {"idle-A": "A", "run-A": "A", "busy-A": "A", "gym-A": "A", "idle-B": "B", "run-B": "B"}
    pool = pool_of(
        [
            Slot(i, _Worker(name, asked), ready=True, info={"node_id": node, "can_give": name != "gym-A"})
            for i, (name, node) in enumerate(nodes.items())
        ]
    )
    slot = {s.handle.give.name: s for s in pool.slots}
    for name, jobs in (("run-A", 3), ("busy-A", 9), ("gym-A", 20), ("run-B", 5)):
        pool.pend(("run", name), Chunk(slot[name], slot[name].handle, list(range(jobs)), 1))
    stealing = StealDealing(pool, print)
    call = Call(1, None, [], send)
    stealing.steal(call)
    assert asked == []  # the call is younger than STEAL_AFTER_S
    call.started -= STEAL_AFTER_S
    stealing.steal(call)
    assert asked == ["busy-A", "run-B"]  # idle-A asks busy-A (more jobs than run-A), idle-B asks run-B
    thieves = {
        entry.victim.give.name: entry.thief.handle.give.name
        for entry in pool.pending.values()
        if isinstance(entry, Give)
    }
    assert thieves == {"busy-A": "idle-A", "run-B": "idle-B"}
    assert pool.in_flight(slot["idle-A"]) == pool.in_flight(slot["idle-B"]) == 1  # reserved while asked
    stealing.steal(call)
    assert asked == ["busy-A", "run-B"]  # no idle worker left: nothing more asked


def test_jobs_a_lost_answer_carried_away_are_dealt_again():
    """dealing = "steal": a chunk leaves the jobs it gave out of its results, so if the answer
    that carried them is lost (its worker died just after it), nothing else would run them: once
    no chunk or give of the call is pending, the jobs neither done nor waiting are queued again."""
    said: list = []
    pool = pool_of([])
    stealing = StealDealing(pool, said.append)
    call = Call(1, None, [_Job(i) for i in range(6)], send)
    call.queue.clear()  # all dealt
    call.results = {i: object() for i in (0, 1, 2, 5)}
    slot = Slot(0, _Worker("w", []), ready=True)
    pool.pending[("run", "w")] = Chunk(slot, slot.handle, [call.jobs[2]], 1)
    stealing.deal_missing(call)
    assert not call.queue and not said  # a chunk of the call is still pending: wait for it
    pool.pending.clear()
    stealing.deal_missing(call)
    assert [job.job_id for job in call.queue] == [3, 4] and "2 jobs" in said[0]
    stealing.deal_missing(call)
    assert len(call.queue) == 2 and len(said) == 1  # queued once


class _Job:
    def __init__(self, job_id: int):
        self.job_id = job_id


def test_a_worker_whose_chunk_was_not_running_is_asked_again_a_bounded_number_of_times(monkeypatch):
    """`give` answers None where no chunk of the call runs at that moment (it had just ended, or
    not begun): the worker may be asked again, up to MAX_REASKS times in the call, so the driver
    cannot spin on it; an answer of nothing given ([]) is final for the call."""
    monkeypatch.setattr(dealing_module.ray, "get", lambda ref: ref[1])
    stealing = StealDealing(pool_of([]), print)
    call = Call(1, None, [], send)
    thief, victim = Slot(0, _Worker("idle", []), ready=True), _Worker("busy", [])
    give = Give(thief, thief.handle, victim, 1)
    for _ in range(MAX_REASKS + 2):
        call.asked.add(id(victim))
        stealing.given(call, give, ("answer", None))
    assert id(victim) in call.asked and call.reasks[id(victim)] == MAX_REASKS + 2
    call.asked.clear()
    call.asked.add(id(victim))
    stealing.given(call, give, ("answer", ([], 0, None)))
    assert id(victim) in call.asked  # gave nothing: not asked again


def test_a_calls_end_frees_the_thieves_of_gives_still_pending_whatever_the_dealing():
    """A `give` still pending when a call's results are all in (an earlier stealing call's too,
    when the dealing changes between calls) frees its thief for the next call at once."""
    for dealing in (StaticDealing, StealDealing):
        thief, victim = Slot(0, _Worker("idle", []), ready=True), _Worker("busy", [])
        pool = pool_of([thief])
        pool.pend(("give", "busy"), Give(thief, thief.handle, victim, 1))
        assert pool.in_flight(thief) == 1
        dealing(pool, print).end(Call(2, None, [], send))
        assert pool.in_flight(thief) == 0 and pool.pending[("give", "busy")].handle is None
