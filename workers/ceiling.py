"""The raw simulator rate a worker's core reaches on a task: the ceiling `meps-dist bench`
compares the trainer against (meps_dist_cli/bench.py), and the recording of a training run's episodes
that the ceiling replays.

Recording is a wrapper around a worker's simulations (`RecordingSims`), put on by the bench only:
the rollout engine (core/rollout.py) knows nothing of it.
"""

from __future__ import annotations

import time
from typing import Sequence

import mujoco
import numpy as np

from meps_dist.core.envs import make_env
from meps_dist.core.sims import Sims
from meps_dist.errors import TaskError

MAX_RECORDED = 5000  # episodes a worker records for the ceiling


class RecordingSims:
    """A `Sims` that also keeps every episode it runs as (qpos, qvel, actions): the first state
    after its reset and the action of each step. Everything else is the wrapped simulations'.

    NOTE: a step costs one copy of the actions array and one numpy add, whatever the number of
    slots (the bench times training while it records): an episode's actions are cut out of the
    recorded ticks when it closes, since a slot is stepped at every tick from its reset to its end."""

    def __init__(self, sims: Sims):
        self.sims = sims
        self.episodes: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []
        self._ticks: list[np.ndarray] = []  # the actions array of every step, from tick self._base on
        self._base = 0
        self._steps = np.zeros(sims.capacity, dtype=np.int64)  # steps of each slot's open episode
        self._open: dict[int, tuple[np.ndarray, np.ndarray, int]] = {}  # slot -> (qpos, qvel, first tick)
        self.enabled = sims.state(0) is not None  # only simulations with a MuJoCo state

    def __getattr__(self, name):
        return getattr(self.sims, name)

    def _close_episode(self, slot: int) -> None:
        qpos, qvel, first = self._open.pop(slot)
        n = int(self._steps[slot])
        if n and len(self.episodes) < MAX_RECORDED:
            ticks = self._ticks[first - self._base : first - self._base + n]
            self.episodes.append((qpos, qvel, np.array([tick[slot] for tick in ticks])))

    def _forget_old_ticks(self) -> None:
        first = min((t for _, _, t in self._open.values()), default=self._base + len(self._ticks))
        del self._ticks[: first - self._base]
        self._base = first

    def reset(self, slots, seeds) -> None:
        self.sims.reset(slots, seeds)
        if not self.enabled:
            return
        for slot in (int(s) for s in slots):
            if slot in self._open:  # the slot's previous episode ended: it is complete
                self._close_episode(slot)
            self._open[slot] = (*self.sims.state(slot), self._base + len(self._ticks))
            self._steps[slot] = 0
        self._forget_old_ticks()

    def export_slots(self, slots):
        """The wrapped simulations' (core/rollout.py's `give`); an episode given away is recorded
        up to here, as if it ended."""
        out = self.sims.export_slots(slots)
        if out is not None and self.enabled:
            for slot in (int(s) for s in slots):
                if slot in self._open:
                    self._close_episode(slot)
            self._forget_old_ticks()
        return out

    def import_slots(self, slots, exported) -> None:
        """An episode given from elsewhere is recorded from its state here on, as if it started
        here (its replay starts from that qpos and qvel, without the warm start MuJoCo's solver had)."""
        self.sims.import_slots(slots, exported)
        if not self.enabled:
            return
        for slot in (int(s) for s in slots):
            if slot in self._open:
                self._close_episode(slot)
            self._open[slot] = (*self.sims.state(slot), self._base + len(self._ticks))
            self._steps[slot] = 0
        self._forget_old_ticks()

    def step(self, rows, actions) -> None:
        if self.enabled:
            self._ticks.append(actions.copy())
            self._steps[rows] += 1
        self.sims.step(rows, actions)

    def recorded(self) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
        """The episodes so far (those still open count as ended: a call's jobs are all done
        when the bench asks)."""
        for slot in list(self._open):
            self._close_episode(slot)
        self._forget_old_ticks()
        return self.episodes


def replay_order(episodes: Sequence[tuple[np.ndarray, np.ndarray, np.ndarray]], seed: int = 0) -> list:
    """The episodes in the order the ceiling replays them: sorted by first state, then shuffled
    with `seed`. NOTE: so the order (which episodes a probe of a few seconds gets to) depends on
    the set of episodes, not on the order in which a worker happened to record them."""
    ordered = sorted(episodes, key=lambda e: (e[0].tobytes(), e[1].tobytes()))
    return [ordered[i] for i in np.random.default_rng(seed).permutation(len(ordered))]


def raw_ceiling(
    env_id: str,
    seconds: float,
    seed: int = 0,
    max_episode_steps: int | None = None,
    episodes: Sequence[tuple[np.ndarray, np.ndarray, np.ndarray]] | None = None,
    env_kwargs: dict | None = None,
) -> dict[str, float]:
    """Steps/s of raw `mj_step(model, data, nstep=frame_skip)` in a loop on this process's core.

    With `episodes`, (qpos, qvel, actions) each, the loop replays them in a random order, open
    loop, each from its first state: the very states those episodes visited, since MuJoCo is
    deterministic (a step's cost depends on the state: contacts, for one, depend on the gait).
    Without, it steps uniformly random actions from the model's initial state, a reset every
    time limit."""
    env = make_env(env_id, max_episode_steps, env_kwargs)
    unwrapped = env.unwrapped
    if not hasattr(unwrapped, "model") or not hasattr(unwrapped, "frame_skip"):
        env.close()
        raise TaskError(f"{env_id!r} is not a MuJoCo task: it has no raw simulator rate to compare against")
    model, frame_skip = unwrapped.model, int(unwrapped.frame_skip)
    if not episodes:
        limit = (env.spec.max_episode_steps if env.spec is not None else None) or 1000
        rng = np.random.default_rng(seed)
        actions = rng.uniform(env.action_space.low, env.action_space.high, size=(limit, model.nu))
        episodes = [(model.qpos0.copy(), np.zeros(model.nv), actions)]
    else:
        episodes = replay_order(episodes, seed)
    env.close()
    data = mujoco.MjData(model)
    episode, actions = -1, episodes[0][2]
    steps, t = 0, len(actions)
    start = time.perf_counter()
    deadline = start + seconds
    while True:
        for _ in range(100):
            if t == len(actions):  # the next episode, from its first state
                episode = (episode + 1) % len(episodes)
                qpos0, qvel0, actions = episodes[episode]
                mujoco.mj_resetData(model, data)
                data.qpos[:] = qpos0
                data.qvel[:] = qvel0
                mujoco.mj_forward(model, data)
                t = 0
            data.ctrl[:] = actions[t]
            mujoco.mj_step(model, data, nstep=frame_skip)
            t += 1
        steps += 100
        now = time.perf_counter()
        if now >= deadline:
            break
    return {"steps": steps, "seconds": now - start, "steps_per_s": steps / (now - start), "episodes": len(episodes)}
