"""Learner overhead per iteration (issue 5): ask, tell and the statistics merge, without rollouts.

The learner runs its real iteration (`Learner.step`: snapshot, ask, job expansion, tell, the
merge of one observation-statistics delta per rollout, the metrics) against an executor that
answers instantly with made-up returns, so what is timed is the learner alone. N goes up to
1,000 directions, on Humanoid-v5's policy size (348 x 17) and on HalfCheetah's (17 x 6).

    .venv/bin/python experiments/engineering/bench_learner.py     # writes experiments/results/learner.md

Set it beside a real iteration's time with `meps-dist bench --task Humanoid-v5 --algo ars`
(learner share) to get the overhead as a fraction of iteration time.
"""

from __future__ import annotations

import platform
import sys
import time
from pathlib import Path

import numpy as np

from meps_dist.core.envs import TaskInfo
from meps_dist.core.messages import RolloutResult
from meps_dist.core.noise import NoiseTable
from meps_dist.core.running_stats import ObsStats
from meps_dist.config.resolve import resolve
from meps_dist.engine.executor import Executor
from meps_dist.engine.learner import Learner

OUT = Path(__file__).resolve().parents[1] / "results" / "learner.md"
SHAPES = {"Humanoid-v5": (348, 17), "HalfCheetah-v5": (17, 6)}


class InstantExecutor(Executor):
    """Answers every job at once: a return made from the job id, 1000 steps, and a fixed
    observation-statistics delta (what a real rollout sends back)."""

    def __init__(self, obs_dim: int):
        rng = np.random.default_rng(0)
        self.stats = ObsStats.from_batch(rng.normal(size=(1000, obs_dim)))

    def evaluate(self, context, jobs):
        return [
            RolloutResult(
                job.job_id,
                float(job.job_id % 1000),
                float(job.job_id % 997),
                -1.0,
                1000,
                self.stats if job.collect_obs_stats else None,
            )
            for job in jobs
        ]


def time_learner(algo: str, env_id: str, n: int, iterations: int = 5) -> dict:
    obs_dim, act_dim = SHAPES[env_id]
    key = {"meps": "n_directions", "ars": "n_directions", "ves": "n_directions", "cmaes": "population"}[algo]
    overrides = [f"{key}={n}", "noise_table_size=25000000"]
    if algo in ("meps", "ars"):
        overrides.append(f"top_b={max(1, n // 4)}")
    run, algo_config = resolve(algo, env_id, None, overrides, iterations=iterations + 1)
    task = TaskInfo(env_id, obs_dim, act_dim, -np.ones(act_dim), np.ones(act_dim), 1000)
    table = NoiseTable(run.noise_seed, run.noise_table_size)
    learner = Learner(run, algo_config, task, InstantExecutor(obs_dim), table)
    learner.step()  # warm-up: CMA-ES builds its state here
    times, learner_s = [], []
    for _ in range(iterations):
        start = time.perf_counter()
        row = learner.step()
        times.append(time.perf_counter() - start)
        learner_s.append(row["learner_s"])
    return {
        "algo": algo,
        "env": env_id,
        "n": n,
        "step_ms": 1e3 * float(np.median(times)),
        "learner_ms": 1e3 * float(np.median(learner_s)),
    }


def main() -> int:
    rows = []
    for env_id in SHAPES:
        for algo in ("meps", "ars", "ves", "cmaes"):
            for n in (8, 230, 1000):
                if algo == "cmaes" and env_id == "Humanoid-v5" and n == 1000:
                    continue  # pycma's full covariance at d = 5,916 takes minutes per update: not a setting to run
                r = time_learner(algo, env_id, n)
                rows.append(r)
                print(f"{env_id:15s} {algo:6s} N={n:5d}  iteration without rollouts {r['step_ms']:8.2f} ms", flush=True)
    lines = ["| policy size | algo | N (CMA-ES: population) | learner time per iteration (ms) |", "|---|---|---:|---:|"]
    for r in rows:
        d = SHAPES[r["env"]]
        lines.append(f"| {r['env']} {d[0]}x{d[1]} | {r['algo']} | {r['n']} | {r['step_ms']:.2f} |")
    text = (
        f"`python experiments/engineering/bench_learner.py` on {platform.processor() or platform.machine()}: "
        f"one learner "
        f"iteration (Learner.step: snapshot, ask, tell, statistics merge, metrics) against an executor that answers "
        f"instantly, median of 5.\n\n" + "\n".join(lines) + "\n"
    )
    OUT.write_text(text)
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
