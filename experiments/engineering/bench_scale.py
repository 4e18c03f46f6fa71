"""Past one machine, by simulation (issue 16): the learner's and the driver's time per iteration
as the workers (8 to 128 here) and the directions (N up to 10,000) grow.

Many Ray actors on this machine, on a local cluster that declares one logical CPU per worker,
step `meps_dist/FixedCost-v0`, whose steps sleep a fixed time (STEP_S) and take no CPU, so each
worker behaves as if it had a core of its own. An iteration of ARS (V2-t, b = N) is 2N episodes
of EPISODE_STEPS steps; dealt as the executor deals them, its rollouts cannot take less than
`ideal` = ceil(2N / W) episodes x EPISODE_STEPS x STEP_S. Measured per iteration:

- rollout_s: the executor call's wall time; overhead = rollout_s - ideal (the driver's dealing,
  Ray's round trips, the workers' own Python per step, all on this machine's few cores);
- driver CPU: the driver process's CPU seconds during the executor call (its Ray threads
  included), the cost that grows with workers and jobs and does not shrink with more nodes;
- learner_s: ask + tell + the statistics merge (the learner's own work, grows with N).

From the fit of driver CPU against jobs and chunks it states what a 1,000-worker cluster would
sustain. Memory bounds the worker count here: each worker is a Python process with numpy and
gymnasium (about 100 MB), so 128 is the most this 24 GiB machine holds beside other work.

    .venv/bin/python experiments/engineering/bench_scale.py      # writes experiments/results/bench/scale.md/.json
"""

from __future__ import annotations

import os

os.environ.setdefault("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0")  # local clusters on 127.0.0.1; read at Ray's import

import argparse
import json
import math
import platform
import sys
import time
from pathlib import Path

import numpy as np

from meps_dist.core.envs import task_info
from meps_dist.core.machine import cpu_info
from meps_dist.core.noise import NoiseTable
from meps_dist.config.resolve import resolve
from meps_dist.engine.executor import WorkerSpec, make_executor
from meps_dist.engine.learner import Learner

ENV = "meps_dist/FixedCost-v0"
STEP_S = 0.005
EPISODE_STEPS = 10
OUT = Path(__file__).resolve().parents[1] / "results" / "bench" / "scale"
MAX_IDEAL_S = 16.0  # cases whose rollouts alone would take longer are left out


def config(n: int, workers: int):
    return resolve(
        "ars",
        ENV,
        None,
        [
            f"N={n}",
            f"b={n}",
            f"env.step_s={STEP_S}",
            f"max_episode_steps={EPISODE_STEPS}",
            "noise_table_size=1000000",
            "eval_every=1000000",
        ],
        executor="ray",
        workers=workers,
        iterations=1_000_000,
    )


def measure(workers: int, directions: list[int], iterations: int) -> list[dict]:
    run, _ = config(directions[0], workers)
    task = task_info(run.env_id, run.max_episode_steps, run.env_kwargs)
    table = NoiseTable(run.noise_seed, run.noise_table_size)
    spec = WorkerSpec(
        run.env_id, run.noise_seed, run.noise_table_size, run.max_episode_steps, run.rollout_backend, run.env_kwargs
    )
    t0 = time.perf_counter()
    executor = make_executor(run, spec, table, say=lambda m: print(m, flush=True))
    out = []
    with executor:
        executor.wait_for_workers(workers, timeout_s=900)  # all actors up before timing
        started_s = time.perf_counter() - t0
        print(f"W={workers}: {executor.workers} workers up in {started_s:.0f} s", flush=True)
        timed = {}
        evaluate = executor.evaluate

        def timed_evaluate(context, jobs):
            c0 = time.process_time()
            results = evaluate(context, jobs)
            timed["driver_cpu_s"] = time.process_time() - c0
            return results

        executor.evaluate = timed_evaluate
        for n in directions:
            ideal = math.ceil(2 * n / workers) * EPISODE_STEPS * STEP_S
            if ideal > MAX_IDEAL_S:
                continue
            run_n, algo_n = config(n, workers)
            learner = Learner(run_n, algo_n, task, executor, table)
            rows = []
            for _ in range(iterations):
                row = learner.step()
                rows.append({"rollout_s": row["rollout_s"], "learner_s": row["learner_s"], **timed})
            kept = rows[1:] or rows  # the first iteration warms up
            chunks = sum(math.ceil(len(part) / 64) for part in np.array_split(np.arange(2 * n), workers) if len(part))
            case = {
                "workers": workers,
                "N": n,
                "jobs": 2 * n,
                "chunks_min": chunks,
                "ideal_s": ideal,
                "rollout_s": float(np.median([r["rollout_s"] for r in kept])),
                "driver_cpu_s": float(np.median([r["driver_cpu_s"] for r in kept])),
                "learner_s": float(np.median([r["learner_s"] for r in kept])),
                "workers_started_s": started_s,
            }
            case["overhead_s"] = case["rollout_s"] - ideal
            out.append(case)
            print(json.dumps(case), flush=True)
    return out


def table(cases: list[dict], baseline: dict[tuple[int, int], dict] | None = None) -> str:
    before = baseline is not None
    lines = [
        "| workers | N | jobs | ideal rollouts | rollouts | overhead | driver CPU | driver CPU per job | learner |"
        + (" rollouts before | driver CPU before |" if before else ""),
        "|---:|---:|---:|---:|---:|---:|---:|---:|---:|" + ("---:|---:|" if before else ""),
    ]
    for c in cases:
        line = (
            f"| {c['workers']} | {c['N']:,} | {c['jobs']:,} | {c['ideal_s']:.2f} s | {c['rollout_s']:.2f} s | "
            f"{c['overhead_s']:+.2f} s | {c['driver_cpu_s']:.3f} s | {1e6 * c['driver_cpu_s'] / c['jobs']:.0f} us | "
            f"{c['learner_s'] * 1e3:.1f} ms |"
        )
        if before:
            old = baseline.get((c["workers"], c["N"]))
            line += f" {old['rollout_s']:.2f} s | {old['driver_cpu_s']:.3f} s |" if old else " - | - |"
        lines.append(line)
    return "\n".join(lines)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--workers", default="8,32,64,128", help="worker counts (default 8,32,64,128)")
    parser.add_argument("--directions", default="100,1000,10000", help="N values (default 100,1000,10000)")
    parser.add_argument(
        "--iterations", type=int, default=3, help="iterations per case, the first not counted (default 3)"
    )
    parser.add_argument(
        "--baseline",
        default=None,
        metavar="JSON",
        help="cases of an earlier run (its scale.json, or JSON "
        "lines of cases) to set beside these: the code before a change",
    )
    parser.add_argument(
        "--render",
        default=None,
        metavar="JSON",
        help="measure nothing: write the tables of this earlier run's scale.json (with --baseline beside it)",
    )
    parser.add_argument("--baseline-label", default="", help="what the baseline ran (a commit), for the table's note")
    args = parser.parse_args()
    baseline = None
    if args.baseline:
        text = Path(args.baseline).read_text()
        old = (
            json.loads(text)["cases"]
            if text.lstrip().startswith("{\n") or '"cases"' in text[:200]
            else [json.loads(line) for line in text.splitlines() if line.strip()]
        )
        baseline = {(c["workers"], c["N"]): c for c in old}
    if args.render:  # the tables of a run already made (its scale.json), with the baseline beside it
        cases = json.loads(Path(args.render).read_text())["cases"]
        return write(cases, args, baseline)
    import ray

    cases = []
    for workers in (int(w) for w in args.workers.split(",")):
        ray.init(num_cpus=workers, include_dashboard=False, log_to_driver=False, configure_logging=False)
        try:
            cases += measure(workers, [int(n) for n in args.directions.split(",")], args.iterations)
        finally:
            ray.shutdown()
    return write(cases, args, baseline)


def write(cases: list[dict], args, baseline) -> int:
    # driver CPU ~ a * jobs + b * chunks: least squares over the cases
    a_b, *_ = np.linalg.lstsq(
        np.array([[c["jobs"], c["chunks_min"]] for c in cases], float),
        np.array([c["driver_cpu_s"] for c in cases]),
        rcond=None,
    )
    per_job, per_chunk = (float(x) for x in a_b)
    OUT.parent.mkdir(parents=True, exist_ok=True)
    machine = f"{cpu_info().get('model') or platform.processor()}, {os.cpu_count()} cores"
    OUT.with_suffix(".json").write_text(
        json.dumps(
            {
                "machine": machine,
                "step_s": STEP_S,
                "episode_steps": EPISODE_STEPS,
                "cases": cases,
                "driver_cpu_per_job_s": per_job,
                "driver_cpu_per_chunk_s": per_chunk,
            },
            indent=1,
        )
        + "\n"
    )
    text = (
        f"# Learner and driver time per iteration as workers and directions grow (simulated)\n\n"
        f"`python experiments/engineering/bench_scale.py --workers {args.workers} --directions {args.directions}` "
        f"on {machine}; "
        f"ARS on {ENV} (each step sleeps {STEP_S * 1e3:.0f} ms, {EPISODE_STEPS} steps an episode), one logical CPU per "
        f"worker. Medians over iterations 2-{args.iterations}."
        + (f" *before*: the same cases with {args.baseline_label or args.baseline}." if baseline else "")
        + f"\n\n{table(cases, baseline)}\n\n"
        f"Fit: driver CPU = {per_job * 1e6:.0f} us per job + {per_chunk * 1e6:.0f} us per chunk.\n"
    )
    OUT.with_suffix(".md").write_text(text)
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
