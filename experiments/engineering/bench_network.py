"""Bytes that cross the network per iteration (issue 3): what the learner sends and receives
through the Ray executor, against mu's own size.

Counted: the context (the pickled RolloutContext: mu and the normaliser), once per iteration
where it is put in the object store and once per chunk where it travels inline with the chunks
(workers/ray_executor.py, INLINE_CONTEXT_BYTES), the pickled job chunks sent and the pickled
results received, for the training rollouts and the evaluation episode. Ray's own framing (task
specs, object references) is not counted. Episodes
are cut to 10 steps (`max_episode_steps=10`): the messages do not depend on episode length, and
the table then takes a minute instead of hours.

    .venv/bin/python experiments/engineering/bench_network.py          # writes experiments/results/network.md
"""

from __future__ import annotations

import os

os.environ.setdefault("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0")  # local clusters on 127.0.0.1; read at Ray's import

import sys
from pathlib import Path

from meps_dist.core.envs import task_info
from meps_dist.config.resolve import resolve
from meps_dist.engine.run import build_learner
from workers.ray_executor import INLINE_CONTEXT_BYTES

OUT = Path(__file__).resolve().parents[1] / "results" / "network.md"
CASES = [
    (env, algo, n, overrides)
    for env in ("HalfCheetah-v5", "Ant-v5")
    for n in (8, 60, 230)
    for algo, overrides in (
        ("meps", [f"N={n}", f"b={n}", "M=1"]),
        ("ars", [f"N={n}", f"b={n}"]),
        ("cmaes", [f"population={2 * n}"]),
    )
]


def measure(env_id, algo, overrides, iterations=3):
    run, algo_config = resolve(
        algo,
        env_id,
        None,
        [*overrides, "max_episode_steps=10", "noise_table_size=2000000"],
        iterations=iterations,
        executor="ray",
        workers=2,
    )
    task = task_info(env_id, run.max_episode_steps)
    learner = build_learner(run, algo_config, task)
    rows = []
    learner.train(rows.append)
    context_bytes = len(__import__("pickle").dumps(learner.context(learner.strategy.rollout_needs()), protocol=5))
    learner.executor.close()
    last = rows[-1]
    jobs = last["train_episodes"] // last["iteration"]
    return task, jobs, last["bytes_sent"], last["bytes_received"], context_bytes


def main() -> int:
    lines = [
        "| task | algorithm | N (CMA-ES: population 2N) | rollouts / iteration | mu (float64) | context, per copy | "
        "sent / iteration | received / iteration | sent per rollout | received per rollout |",
        "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for env_id, algo, n, overrides in CASES:
        task, jobs, sent, received, context = measure(env_id, algo, overrides)
        mu_bytes = task.obs_dim * task.act_dim * 8
        rollouts = jobs + 1  # + the evaluation episode
        lines.append(
            f"| {env_id} | {algo} | {n} | {jobs} + 1 eval | {mu_bytes:,} B | {context:,} B | {sent:,} B | {received:,} "
            "B | "
            f"{sent / rollouts:,.0f} B | {received / rollouts:,.0f} B |"
        )
        print(lines[-1], flush=True)
    OUT.write_text(
        "Bytes per iteration through the Ray executor (2 workers), from "
        "`python experiments/engineering/bench_network.py`.\n"
        "'sent' includes the context of the iteration's one executor call (its training rollouts and its "
        "evaluation episode run in the same call): one copy with each chunk where the copies come to at most "
        f"{INLINE_CONTEXT_BYTES // 1024} KiB, else one put.\n\n" + "\n".join(lines) + "\n"
    )
    print(f"wrote {OUT}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
