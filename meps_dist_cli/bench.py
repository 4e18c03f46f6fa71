"""`meps-dist bench`: the trainer's env-steps/s against the raw simulator on the same workers.

For each task and worker count, on one set of Ray worker processes:

1. the trainer: a real training run of `iterations` iterations (the algorithm's paper preset
   where it has one), evaluation included, every environment step counted, timed from the first
   `ask` to the last evaluation, in `--stretches` stretches of whole iterations after one untimed
   warm-up iteration.
2. the ceiling: every worker at once steps the task's MuJoCo model with raw
   `mujoco.mj_step(model, data, nstep=frame_skip)` for `seconds`, replaying open loop, in a random
   order, the episodes it ran during the training run so far (each from its first state, with
   its actions), so the simulator visits exactly states that training visited. A MuJoCo step's
   cost depends on the state (contacts, the gait): random actions run 10% faster than a
   policy's gait on HalfCheetah and 10-20% slower on Swimmer. The ceiling is the sum over the
   workers, probed after the warm-up and after every stretch, so that each stretch is compared
   with the mean of the probes on either side of it: on a shared machine the rate moves by a
   fifth within minutes, and a single probe after the run made the ratio of one command range
   0.69-1.05 (experiments/results/bench/code-notes.md). The ratio is the
   trainer's steps over the steps the bracketing ceilings would have made in the same times. The
   rate with uniformly random actions is measured too (before training), for reference.

It prints, per row, env-steps/s of each and their ratio, plus the workers' idle fraction and the
equal-split idle (the idle an equal split of work would leave at the probes' per-worker rates: on
a shared host one core runs slower than the other for seconds at a time; a reference for the
idle fraction, not a bound on it: episodes of unequal length and dealing as lanes free move
the idle either side of it), the learner's share of the wall time and the share of worker time
spent inside the simulator (`physics share`: mj_step itself, however costly the visited states
are), and writes all of it, with the machine and the workers' niceness, to a JSON file.

The trainer's steps include its evaluation episodes. With `--set score_on=scorer` those run on
the scorer (a zero-CPU actor on the driver's node, workers/ray_executor.py), outside the workers
the ceiling and the physics share measure: with as many workers as cores its episodes take time
from the same cores, so the ratio still compares like with like; with a core to spare for it,
the ratio counts that core's episodes too.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Sequence

import numpy as np

from meps_dist.algorithms import ALGORITHMS
from meps_dist.config import RunConfig
from meps_dist.errors import ConfigError, MepsError


_RUN_DEFAULTS = {f.name: f.default for f in fields(RunConfig)}


@dataclass
class BenchRow:
    task: str
    algo: str
    workers: int
    iterations: int
    # all workers together, replaying the trained policy's episodes, time-weighted over the stretches
    ceiling_steps_per_s: float
    ceiling_per_worker: list[float]  # the plain mean of each worker's probes (need not add up to the total)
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
    start: str | None = None  # the run directory whose latest checkpoint the training run continued
    # the executor settings the training run had: with --from, the run's own unless --set changes them
    score_on: str = _RUN_DEFAULTS["score_on"]
    dealing: str = _RUN_DEFAULTS["dealing"]
    ceiling_probes: list[float] = field(default_factory=list)  # the ceiling at each probe, in order
    ceiling_probe_workers: list[list[float]] = field(default_factory=list)  # each probe's rate per worker
    # the idle an equal split of work would have left at the probes' per-worker rates (the
    # machine's own inequality between cores), their mean; None with 1 worker
    idle_equal_split: float | None = None
    stretch_steps: list[int] = field(default_factory=list)  # the timed stretches' steps and seconds,
    stretch_walls: list[float] = field(default_factory=list)  # with which the probes give the ratio


def equal_split_idle(rates: Sequence[float]) -> float:
    """The share of W workers' time idle when each gets the same work at these rates: the
    slowest sets the wall time, and worker i is busy min(rates) / rates[i] of it."""
    slowest = min(rates)
    return 1.0 - sum(slowest / r for r in rates) / len(rates)


def stretch_sizes(iterations: int, stretches: int) -> list[int]:
    """The iterations of each timed stretch: `iterations` in min(stretches, iterations) nearly
    equal parts, the larger first."""
    parts = max(1, min(stretches, iterations))
    size, extra = divmod(iterations, parts)
    return [size + 1] * extra + [size] * (parts - extra)


def bracketed_ratio(steps: Sequence[int], walls: Sequence[float], probes: Sequence[float]) -> tuple[float, float]:
    """(ratio, ceiling) of stretches of `steps` in `walls` seconds, probe i taken before stretch
    i and probe i + 1 after it: the ceiling of a stretch is the mean of its two probes, the ratio
    the steps over what those ceilings would have stepped in the same times, and the ceiling the
    time-weighted mean of the stretches'."""
    if len(probes) != len(steps) + 1 or len(walls) != len(steps):
        raise ValueError("one probe before the first stretch and one after each")
    possible = sum(w * (a + b) / 2 for w, a, b in zip(walls, probes, probes[1:]))
    return sum(steps) / possible, possible / sum(walls)


def _ceiling(executor, seconds: float, replay: bool = False) -> list[float]:
    return [r["steps_per_s"] for r in executor.call_workers("ceiling", seconds, replay)]


def bench_learner(
    task: str, algo: str, workers: int, iterations: int, overrides: Sequence[str], start: str | None, say
):
    """The learner of the benchmark's training run: the paper preset from scratch, or with
    `start` (a run directory) that run continued from its latest checkpoint for `iterations` more."""
    from meps_dist.core.envs import task_info
    from meps_dist.engine.checkpoint import restore
    from meps_dist.config.resolve import resolve
    from meps_dist.engine.run import build_learner, resume
    from meps_dist.config.presets import preset_values

    if start is not None:
        from meps_dist.engine.checkpoint import load_latest_checkpoint

        state, _, _ = load_latest_checkpoint(Path(start))
        done = state["counters"]["iteration"]
        session = resume(start, algo, task, overrides, iterations=done + iterations, executor="ray", workers=workers)
        learner = build_learner(session.run, session.algo_config, session.task, say)
        restore(learner, session.state)
        return learner
    try:
        preset_values("paper", algo, task)
        preset = "paper"
    except ConfigError:  # no paper values for this task: the documented defaults
        preset = None
    run, algo_config = resolve(algo, task, preset, overrides, iterations=iterations, executor="ray", workers=workers)
    return build_learner(run, algo_config, task_info(task, run.max_episode_steps, run.env_kwargs), say)


def bench_one(
    task: str,
    algo: str,
    workers: int,
    iterations: int,
    seconds: float,
    overrides: Sequence[str] = (),
    say=print,
    start: str | None = None,
    stretches: int = 2,
) -> BenchRow:
    learner = bench_learner(task, algo, workers, iterations + 1, overrides, start, say)  # (+1: the warm-up)
    executor = learner.executor
    try:
        random_actions = _ceiling(executor, seconds)
        executor.call_workers("record")
        learner.step()  # the warm-up, untimed: the first probe replays its episodes
        probes = [_ceiling(executor, seconds, replay=True)]
        rows: list[dict] = []
        steps, walls, physics = [], [], 0.0
        for count in stretch_sizes(iterations, stretches):
            counters0 = executor.call_workers("counters")
            steps_before = learner.counters.timesteps
            t0 = time.perf_counter()
            for _ in range(count):
                rows.append(learner.step())
            walls.append(time.perf_counter() - t0)
            steps.append(learner.counters.timesteps - steps_before)
            counters1 = executor.call_workers("counters")
            physics += sum(c1["physics_s"] - c0["physics_s"] for c0, c1 in zip(counters0, counters1))
            probes.append(_ceiling(executor, seconds, replay=True))
        workers = executor.workers  # (none once closed)
        if executor.workers_replaced or len({len(p) for p in probes}) != 1:
            raise MepsError(
                f"bench: a worker was lost and replaced during the {task} row; the new one's recording and "
                "counters started again, so the row cannot be measured: run the command again"
            )
    finally:
        executor.close()
    totals = [float(sum(p)) for p in probes]
    ratio, ceiling = bracketed_ratio(steps, walls, totals)
    wall = sum(walls)
    trainer = sum(steps) / wall
    even = float(np.mean([equal_split_idle(p) for p in probes])) if len(probes[0]) > 1 else None
    say(
        f"bench: ceiling probes {', '.join(f'{t:,.0f}' for t in totals)} steps/s"
        + (f"; an equal split at their per-worker rates would idle {even:.1%}" if even is not None else "")
    )
    return BenchRow(
        task=learner.run.env_id,
        algo=learner.run.algo,
        workers=workers,
        iterations=len(rows),
        ceiling_steps_per_s=ceiling,
        ceiling_per_worker=[float(np.mean(column)) for column in zip(*probes)],
        ceiling_random_steps_per_s=float(sum(random_actions)),
        trainer_steps_per_s=trainer,
        ratio=ratio,
        idle_fraction=float(np.mean([r["idle_fraction"] for r in rows if r["idle_fraction"] is not None])),
        learner_share=float(sum(r["learner_s"] for r in rows) / wall),
        physics_share=physics / (workers * wall),
        timesteps=sum(steps),
        wall_s=wall,
        backend=counters1[0]["backend"],
        worker_niceness=[c["niceness"] for c in counters1],
        overrides=list(overrides),
        start=start,
        score_on=learner.run.score_on,
        dealing=learner.run.dealing,
        ceiling_probes=totals,
        ceiling_probe_workers=[[float(r) for r in p] for p in probes],
        idle_equal_split=even,
        stretch_steps=[int(n) for n in steps],
        stretch_walls=walls,
    )


def _algo_label(row: BenchRow) -> str:
    """The row's algorithm, with the executor settings that are not the defaults (a run given
    with --from brings its own)."""
    notes = [
        f"{name}={getattr(row, name)}" for name in ("score_on", "dealing") if getattr(row, name) != _RUN_DEFAULTS[name]
    ]
    return f"{row.algo} ({', '.join(notes)})" if notes else row.algo


def format_table(rows: Sequence[BenchRow]) -> str:
    lines = [
        "| task | algo | workers | ceiling steps/s | trainer steps/s | ratio | speedup | idle | equal-split idle | "
        "learner | physics share | backend |",
        "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---|",
    ]
    for r in rows:
        speedup = f"{r.speedup:.2f}" if r.speedup is not None else "-"
        even = f"{r.idle_equal_split:.1%}" if r.idle_equal_split is not None else "-"
        lines.append(
            f"| {r.task} | {_algo_label(r)} | {r.workers} | {r.ceiling_steps_per_s:,.0f} | "
            f"{r.trainer_steps_per_s:,.0f} "
            "| "
            f"{r.ratio:.2f} | {speedup} | {r.idle_fraction:.1%} | {even} | {r.learner_share:.1%} | "
            f"{r.physics_share:.2f} | {r.backend} |"
        )
    return "\n".join(lines)


def run_bench(
    tasks: Sequence[str],
    algo: str,
    workers: Sequence[int],
    iterations: int,
    seconds: float,
    overrides: Sequence[str],
    out: Path | None,
    say=print,
    start: str | None = None,
    stretches: int = 2,
) -> list[BenchRow]:
    from workers.cluster import cluster

    rows = []
    with cluster(None, max(workers)):
        for task in tasks:
            first = None
            for w in workers:
                parts = len(stretch_sizes(iterations, stretches))
                say(
                    f"bench: {task}, {algo}, {w} worker(s): random-action ceiling {seconds:g} s, a warm-up iteration, "
                    f"then {iterations} iterations in {parts} stretch(es), a ceiling probe of {seconds:g} s before "
                    "each "
                    "and after the last"
                )
                row = bench_one(
                    task, algo, w, iterations, seconds, overrides, say=say, start=start, stretches=stretches
                )
                first = first or row
                row.speedup = row.trainer_steps_per_s / first.trainer_steps_per_s if len(workers) > 1 else None
                rows.append(row)
                say(format_table([row]).splitlines()[-1])
    result = {
        "rows": [asdict(r) for r in rows],
        "machine": {
            "cpus": os.cpu_count(),
            "processor": platform.processor() or platform.machine(),
            "python": platform.python_version(),
            "worker_niceness_setting": os.environ.get("RAY_worker_niceness", "15 (Ray's default)"),
        },
        "command": "meps-dist bench "
        + " ".join(
            [f"--task {t}" for t in tasks]
            + [
                f"--algo {algo}",
                f"--workers {','.join(map(str, workers))}",
                f"--iterations {iterations}",
                f"--seconds {seconds:g}",
                f"--stretches {stretches}",
            ]
            + [f"--set {o}" for o in overrides]
            + ([f"--from {start}"] if start else [])
        ),
        "date": time.strftime("%Y-%m-%d %H:%M:%S"),
    }
    if out is not None:
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(json.dumps(result, indent=2) + "\n")
    return rows


def add_parser(sub) -> None:
    bench = sub.add_parser(
        "bench",
        help="trainer env-steps/s against the raw MuJoCo ceiling",
        description="On the same Ray worker processes: the raw simulator rate (mj_step with the task's frame_skip, "
        "every worker at once, probed around every stretch of the run) and a real training run of K iterations with "
        "the "
        "paper preset, "
        "evaluation included; prints both rates, their ratio, the workers' idle fraction, the learner's share and "
        "the share of worker time inside mj_step, and writes them to a JSON file.",
    )
    bench.add_argument(
        "--task", action="append", default=[], metavar="ENV_ID", help="MuJoCo task (repeatable; default HalfCheetah-v5)"
    )
    bench.add_argument("--algo", choices=list(ALGORITHMS), default=None, help="algorithm (default meps)")
    bench.add_argument(
        "--workers",
        default="2",
        metavar="W[,W...]",
        help="worker counts, comma-separated; with several, the speedup is against the first (default 2; e.g. 1,2)",
    )
    bench.add_argument(
        "--iterations", type=int, default=20, metavar="K", help="training iterations per row (default 20)"
    )
    bench.add_argument("--seconds", type=float, default=5.0, help="seconds of each ceiling probe (default 5)")
    bench.add_argument(
        "--stretches",
        type=int,
        default=2,
        metavar="S",
        help="timed stretches the K iterations are cut "
        "into, with a ceiling probe before each and after the last, so that each is compared with the "
        "probes on either side of it (default 2)",
    )
    bench.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="config override for the training run (repeatable)",
    )
    bench.add_argument(
        "--json", default="bench.json", metavar="OUT.json", help="where the results go (default bench.json)"
    )
    bench.add_argument(
        "--from",
        dest="start",
        default=None,
        metavar="LOGDIR",
        help="continue this run (its task, algorithm and settings) from its latest checkpoint for K "
        "iterations, so that a trained policy is measured (a Hopper that hops: long, unequal episodes); "
        "only the --set keys a --resume takes apply; the run directory is not written",
    )


def cmd_bench(args: argparse.Namespace) -> int:
    args.algo_given, args.algo = args.algo is not None, args.algo or "meps"
    try:
        workers = [int(w) for w in args.workers.split(",") if w.strip()]
    except ValueError:
        raise MepsError(f"--workers takes worker counts separated by commas, e.g. 1,2; got {args.workers!r}") from None
    if not workers or min(workers) < 1:
        raise MepsError(f"--workers needs counts >= 1, got {args.workers!r}")
    if args.iterations < 1 or args.seconds <= 0 or args.stretches < 1:
        raise MepsError("--iterations and --stretches must be >= 1 and --seconds > 0")
    from meps_dist.core.envs import task_info

    if args.start is not None:
        from meps_dist.engine.run_dir import RunDir

        saved = RunDir.open_existing(args.start).read_config()["run"]  # a missing run directory fails here
        if args.task and args.task != [saved["env_id"]]:
            raise MepsError(f"--from {args.start} is a run on {saved['env_id']}; drop --task or give that task")
        tasks, algo = [saved["env_id"]], saved["algo"]
        if args.algo_given and args.algo != algo:
            raise MepsError(f"--from {args.start} is a {algo} run; drop --algo or give {algo}")
    else:
        tasks, algo = args.task or ["HalfCheetah-v5"], args.algo
    for task in tasks:
        task_info(task)  # an unknown task id fails here, before Ray starts
    rows = run_bench(
        tasks,
        algo,
        workers,
        args.iterations,
        args.seconds,
        args.overrides,
        Path(args.json),
        say=lambda m: print(m, flush=True),
        start=args.start,
        stretches=args.stretches,
    )
    print()
    print(format_table(rows))
    print(
        f"\nworker niceness {rows[0].worker_niceness} "
        f"(RAY_worker_niceness={os.environ.get('RAY_worker_niceness', 'unset: 15')}); "
        f"{os.cpu_count()} CPUs; results: {args.json}"
    )
    return 0
