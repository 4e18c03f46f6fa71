"""`meps-dist bench`: the trainer's env-steps/s against the raw simulator on the same workers.

For each task and worker count, on one set of Ray worker processes:

1. the trainer: a real training run of `iterations` iterations (the algorithm's paper preset
   where it has one), evaluation included, every environment step counted, timed from the first
   `ask` to the last evaluation.
2. the ceiling: every worker at once steps the task's MuJoCo model with raw
   `mujoco.mj_step(model, data, nstep=frame_skip)` for `seconds`, replaying open loop, in a random
   order, the episodes it ran during the training run (each from its first state, with its
   actions), so the simulator visits exactly states that training visited. A MuJoCo step's
   cost depends on the state (contacts, the gait): random actions run 10% faster than a
   policy's gait on HalfCheetah and 10-20% slower on Swimmer. The ceiling is the sum over the
   workers. The rate with uniformly random actions is measured too (before training), for
   reference.

It prints, per row, env-steps/s of each and their ratio, plus the workers' idle fraction, the
learner's share of the wall time and the share of worker time spent inside the simulator
(`physics share`: mj_step itself, however costly the visited states are), and writes all of it,
with the machine and the workers' niceness, to a JSON file.
"""

from __future__ import annotations

import json
import os
import platform
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Sequence

import numpy as np

from meps_dist.errors import ConfigError, TaskError


def raw_ceiling(env_id: str, seconds: float, seed: int = 0, max_episode_steps: int | None = None,
                episodes: Sequence[tuple[np.ndarray, np.ndarray, np.ndarray]] | None = None,
                env_kwargs: dict | None = None) -> dict[str, float]:
    """Steps/s of raw `mj_step(model, data, nstep=frame_skip)` in a loop on this process's core.

    With `episodes`, (qpos, qvel, actions) each, the loop replays them in a random order, open
    loop, each from its first state: the very states those episodes visited, since MuJoCo is
    deterministic (a step's cost depends on the state: contacts, for one, depend on the gait).
    Without, it steps uniformly random actions from the model's initial state, a reset every
    time limit."""
    import mujoco

    from meps_dist.core.envs import make_env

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
        episodes = [episodes[i] for i in np.random.default_rng(seed).permutation(len(episodes))]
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


@dataclass
class BenchRow:
    task: str
    algo: str
    workers: int
    iterations: int
    ceiling_steps_per_s: float  # all workers together, replaying the trained policy's episode
    ceiling_per_worker: list[float]
    ceiling_random_steps_per_s: float  # the same with random actions, for reference
    trainer_steps_per_s: float
    ratio: float
    idle_fraction: float
    learner_share: float
    physics_share: float
    timesteps: int
    wall_s: float
    backend: str
    worker_niceness: list[int]
    speedup: float | None = None  # trainer rate against the first worker count's
    overrides: list[str] = field(default_factory=list)


def _ceiling(executor, seconds: float, replay: bool = False) -> list[float]:
    return [r["steps_per_s"] for r in executor.call_workers("ceiling", seconds, replay)]


def bench_one(task: str, algo: str, workers: int, iterations: int, seconds: float, overrides: Sequence[str] = (),
              say=print) -> BenchRow:
    from meps_dist.core.envs import task_info
    from meps_dist.core.noise import NoiseTable
    from meps_dist.engine.configure import build_configs
    from meps_dist.engine.executor import WorkerSpec
    from meps_dist.engine.learner import Learner
    from meps_dist.presets import preset_values
    from workers.ray_executor import RayExecutor

    try:
        preset_values("paper", algo, task)
        preset = "paper"
    except ConfigError:  # no paper values for this task: the documented defaults
        preset = None
    run, algo_config = build_configs(algo, task, preset, overrides, iterations=iterations, executor="ray", workers=workers)
    info = task_info(task, run.max_episode_steps, run.env_kwargs)
    table = NoiseTable(run.noise_seed, run.noise_table_size)
    spec = WorkerSpec(task, run.noise_seed, run.noise_table_size, run.max_episode_steps, run.rollout_backend, run.env_kwargs)
    executor = RayExecutor(spec, workers, run.ray_address, run.worker_timeout_s, log=say)
    try:
        random_actions = _ceiling(executor, seconds)
        executor.call_workers("record")
        learner = Learner(run, algo_config, info, executor, table)
        counters0 = executor.call_workers("counters")
        rows: list[dict] = []
        start = time.perf_counter()
        learner.train(rows.append)
        wall = time.perf_counter() - start
        counters1 = executor.call_workers("counters")
        per_worker = _ceiling(executor, seconds, replay=True)
    finally:
        executor.close()
    ceiling = float(sum(per_worker))
    trainer = learner.counters.timesteps / wall
    physics = sum(c1["physics_s"] - c0["physics_s"] for c0, c1 in zip(counters0, counters1))
    return BenchRow(
        task=task,
        algo=algo,
        workers=executor.workers,
        iterations=len(rows),
        ceiling_steps_per_s=ceiling,
        ceiling_per_worker=per_worker,
        ceiling_random_steps_per_s=float(sum(random_actions)),
        trainer_steps_per_s=trainer,
        ratio=trainer / ceiling,
        idle_fraction=float(np.mean([r["idle_fraction"] for r in rows if r["idle_fraction"] is not None])),
        learner_share=float(sum(r["learner_s"] for r in rows) / wall),
        physics_share=physics / (executor.workers * wall),
        timesteps=learner.counters.timesteps,
        wall_s=wall,
        backend=counters1[0]["backend"],
        worker_niceness=[c["niceness"] for c in counters1],
        overrides=list(overrides),
    )


def format_table(rows: Sequence[BenchRow]) -> str:
    lines = [
        "| task | algo | workers | ceiling steps/s | trainer steps/s | ratio | speedup | idle | learner | physics share | backend |",
        "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---|",
    ]
    for r in rows:
        speedup = f"{r.speedup:.2f}" if r.speedup is not None else "-"
        lines.append(
            f"| {r.task} | {r.algo} | {r.workers} | {r.ceiling_steps_per_s:,.0f} | {r.trainer_steps_per_s:,.0f} | "
            f"{r.ratio:.2f} | {speedup} | {r.idle_fraction:.1%} | {r.learner_share:.1%} | {r.physics_share:.2f} | {r.backend} |"
        )
    return "\n".join(lines)


def run_bench(tasks: Sequence[str], algo: str, workers: Sequence[int], iterations: int, seconds: float,
              overrides: Sequence[str], out: Path | None, say=print) -> list[BenchRow]:
    import ray

    from workers.ray_executor import connect

    started = connect(None, max(workers))
    rows = []
    try:
        for task in tasks:
            first = None
            for w in workers:
                say(f"bench: {task}, {algo}, {w} worker(s): ceiling {seconds:g} s, {iterations} iterations, ceiling {seconds:g} s")
                row = bench_one(task, algo, w, iterations, seconds, overrides, say=say)
                first = first or row
                row.speedup = row.trainer_steps_per_s / first.trainer_steps_per_s if len(workers) > 1 else None
                rows.append(row)
                say(format_table([row]).splitlines()[-1])
    finally:
        if started and ray.is_initialized():
            ray.shutdown()
    result = {
        "rows": [asdict(r) for r in rows],
        "machine": {
            "cpus": os.cpu_count(),
            "processor": platform.processor() or platform.machine(),
            "python": platform.python_version(),
            "worker_niceness_setting": os.environ.get("RAY_worker_niceness", "15 (Ray's default)"),
        },
        "command": "meps-dist bench " + " ".join(
            [f"--task {t}" for t in tasks] + [f"--algo {algo}", f"--workers {','.join(map(str, workers))}",
             f"--iterations {iterations}", f"--seconds {seconds:g}"] + [f"--set {o}" for o in overrides]
        ),
        "date": time.strftime("%Y-%m-%d %H:%M:%S"),
    }
    if out is not None:
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(json.dumps(result, indent=2) + "\n")
    return rows
