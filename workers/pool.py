"""The Ray executor's workers: the actors, their calls in flight, their start, their loss.

A slot is one rollout worker (workers/actor.py): its actor handle, whether it has answered its
first `info` call, and how often a replacement failed to start. The pool keeps every call it has
made on a worker pending under the call's object reference (a `Ping` while a worker starts, a
`Chunk` of jobs, a `Give` asked for work stealing) and counts each worker's calls in flight.
`collect` waits for the first answer and handles all those in by then; a worker that is lost is
replaced by a new actor that starts when a CPU is free, and a slot whose replacements keep dying
before they answer is given up after MAX_FAILED_STARTS (the run goes on with the others).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any, Callable

import ray
from ray import exceptions as ray_errors

from meps_dist.errors import RolloutError, WorkersLostError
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
# A worker slot whose replacement fails to start this many times in a row gives up.
MAX_FAILED_STARTS = 3
# Workers get at least this long to start (a loaded machine, a cluster still adding nodes).
STARTUP_TIMEOUT_S = 120.0
# How long a silent worker gets to answer `alive` before it counts as lost.
ALIVE_TIMEOUT_S = 10.0


@dataclass
class Slot:
    index: int
    handle: Any
    ready: bool = False
    info: dict = field(default_factory=dict)
    failed_starts: int = 0  # replacements in a row that died before answering
    retired: bool = False  # given up after MAX_FAILED_STARTS


@dataclass(frozen=True)
class Ping:
    """A pending `info` call: a worker starting."""

    slot: Slot
    handle: Any


@dataclass(frozen=True)
class Chunk:
    """A pending `run` call: `jobs` on a worker, in evaluate() call number `call`."""

    slot: Slot
    handle: Any
    jobs: list
    call: int
    given: bool = False  # (dealing = "steal") it goes on with what another chunk gave


@dataclass(frozen=True)
class Give:
    """A pending `give` call (dealing = "steal"): the chunk running on `victim` asked for some of
    its work for `thief`, a worker with nothing to do (reserved for it meanwhile)."""

    thief: Slot
    handle: Any  # the thief's handle when asked; None once its call is over (`release`)
    victim: Any
    call: int


class WorkerPool:
    """The rollout workers of one executor and their pending calls."""

    def __init__(self, spec, log: Callable[[str], None], worker_timeout_s: float):
        self.spec, self.log, self.worker_timeout_s = spec, log, worker_timeout_s
        self.slots: list[Slot] = []
        self.pending: dict[Any, Ping | Chunk | Give] = {}
        self.flight: dict[int, int] = {}  # id(handle) -> its calls pending
        self.replaced = 0
        self.started = False

    def start(self, workers: int, cpus: int) -> None:
        """`workers` actors, waiting until min(workers, cpus) of them answer."""
        self.slots = [self._spawn(i) for i in range(workers)]
        self._wait_until_ready(min(workers, cpus))
        self.started = True

    @property
    def ready(self) -> int:
        """Workers ready now."""
        return sum(s.ready for s in self.slots)

    def ready_slots(self) -> list[Slot]:
        return [s for s in self.slots if s.ready]

    def _spawn(self, index: int) -> Slot:
        handle = RemoteRolloutWorker.remote(self.spec, index)
        slot = Slot(index, handle)
        self.pending[handle.info.remote()] = Ping(slot, handle)
        return slot

    def _replace(self, slot: Slot) -> None:
        try:
            ray.kill(slot.handle, no_restart=True)
        except Exception:  # noqa: BLE001 - it is already gone
            pass
        fresh = RemoteRolloutWorker.remote(self.spec, slot.index)
        slot.handle, slot.ready, slot.info = fresh, False, {}
        self.pending[fresh.info.remote()] = Ping(slot, fresh)
        self.replaced += 1

    def _wait_until_ready(self, wanted: int) -> None:
        limit = max(self.worker_timeout_s, STARTUP_TIMEOUT_S)
        deadline = time.monotonic() + limit
        while self.ready < wanted and not all(s.ready or s.retired for s in self.slots) and time.monotonic() < deadline:
            self.collect(timeout_s=1.0)
        if not any(s.ready for s in self.slots):
            raise WorkersLostError(
                f"no Ray worker started within {limit:.0f} s; check the cluster's free CPUs (`ray status`)"
            )

    def in_flight(self, slot: Slot) -> int:
        return self.flight.get(id(slot.handle), 0)

    def pend(self, ref, entry: Chunk | Give) -> None:
        """`entry`, a call on a worker (a chunk, or a `give` asked for it), pending under `ref`:
        the worker counts one more call in flight."""
        self.pending[ref] = entry
        self.flight[id(entry.handle)] = self.flight.get(id(entry.handle), 0) + 1

    def took(self, ref) -> Ping | Chunk | Give:
        """The pending call of `ref`, no longer pending."""
        entry = self.pending.pop(ref)
        if isinstance(entry, Chunk) or (isinstance(entry, Give) and entry.handle is not None):
            self.flight[id(entry.handle)] -= 1  # (its pending calls keep the handle, and so its id, alive)
        return entry

    def release(self, entry: Give, ref) -> None:
        """A pending `give` whose call is over: its thief is free at once, and its answer, when
        it comes, finds no handle (and is dropped)."""
        self.flight[id(entry.handle)] -= 1
        self.pending[ref] = Give(entry.thief, None, entry.victim, entry.call)

    def collect(self, timeout_s: float, on_chunk=None, on_give=None) -> bool:
        """Handle the finished calls, waiting up to `timeout_s` for the first; True if a worker
        answered. All those finished by then are handled in one go: one ray.wait over the pending
        calls per answer made a call of W workers cost O(W^2) waits (experiments/engineering/bench_scale.py).
        `on_chunk(entry, value or None if its worker was lost)` and `on_give(entry, ref)` get the
        answers of chunks and gives."""
        if not self.pending:
            time.sleep(min(timeout_s, 0.05))
            return False
        pending = list(self.pending)
        ready, rest = ray.wait(pending, num_returns=1, timeout=timeout_s)
        if not ready:
            return False
        if rest:
            ready += ray.wait(rest, num_returns=len(rest), timeout=0)[0]
        answered = False
        for ref in ready:
            answered |= self._handle(ref, on_chunk, on_give)
        return answered

    def _handle(self, ref, on_chunk, on_give) -> bool:
        """One finished call; True if a worker answered (False: it was lost)."""
        entry = self.took(ref)
        if isinstance(entry, Give):
            return on_give(entry, ref) if on_give is not None else True
        try:
            value = ray.get(ref)
        except WORKER_LOST as exc:
            if isinstance(entry, Chunk) and on_chunk is not None:
                on_chunk(entry, None)
            if entry.handle is entry.slot.handle:
                self._lost(entry, exc)
            return False
        except ray_errors.RayError as exc:  # not a lost worker: a message that could not be (de)serialised, say
            detail = f"{type(exc).__name__}: {str(exc)[-3000:]}"
            name = entry.slot.info.get("name", f"worker {entry.slot.index}")
            raise RolloutError(f"a Ray call to {name} failed: {detail}") from None
        if isinstance(entry, Ping):
            entry.slot.ready, entry.slot.info, entry.slot.failed_starts = True, value, 0
            if self.started:
                name = value.get("name", f"worker {entry.slot.index}")
                self.log(f"meps-dist: {name} started; {self.ready} workers now")
        elif on_chunk is not None:
            on_chunk(entry, value)
        return True

    def _lost(self, entry: Ping | Chunk, exc: Exception) -> None:
        """Replace the worker of `entry`, or give its slot up after MAX_FAILED_STARTS failed starts."""
        slot = entry.slot
        if isinstance(entry, Ping):
            slot.failed_starts += 1
            if slot.failed_starts >= MAX_FAILED_STARTS:
                # NOTE: the slot is given up, not the run: the other workers carry on
                slot.retired = True
                self.log(
                    f"meps-dist: worker {slot.index} failed to start {MAX_FAILED_STARTS} times in a row; "
                    f"giving it up. The last error: {str(exc)[-1500:]}"
                )
                if all(s.retired for s in self.slots):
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

    def busy_and_alive(self, call: int, timeout_s: float = ALIVE_TIMEOUT_S) -> int:
        """How many of the workers running a chunk of executor call `call` answer `alive` (a
        method with a thread of its own) within `timeout_s`."""
        handles = {id(e.handle): e.handle for e in self.pending.values() if isinstance(e, Chunk) and e.call == call}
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

    def close(self) -> None:
        for slot in self.slots:
            try:
                ray.kill(slot.handle, no_restart=True)
            except Exception:  # noqa: BLE001
                pass
        self.slots, self.pending, self.flight = [], {}, {}
