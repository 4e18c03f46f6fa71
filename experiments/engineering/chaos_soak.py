"""Chaos soak (issue 15; a benchmark, not a test): a few hundred iterations on a local Ray cluster
while a loop SIGKILLs a random rollout worker every few seconds, against the same run undisturbed.

It reports the kills survived, the iterations lost (the goal is 0: every iteration is applied
exactly once), whether mu and every metrics row (less wall-clock fields) are identical to the
undisturbed run's, and the slowdown (chaos wall time / undisturbed wall time, same machine, one
after the other). Only this process's own descendants are killed: Ray workers of the cluster it
started (found by their `ray::RolloutWorker` command line and their parent chain).

    python experiments/engineering/chaos_soak.py                       # ARS on Swimmer-v5, 300 iterations, 2 workers
    python experiments/engineering/chaos_soak.py --iterations 100 --kill-every 3
Writes experiments/results/chaos_soak.md and .json (or --out DIR).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import random
import signal
import sys
import tempfile
import threading
import time
from pathlib import Path

os.environ.setdefault("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0")  # a local cluster on loopback (workers/cluster.py)

import meps_dist  # noqa: E402,F401 - before numpy: the BLAS kernel pin (meps_dist/_blas.py)
import numpy as np  # noqa: E402

from meps_dist.core.machine import cpu_info  # noqa: E402
from meps_dist.engine import run as run_module  # noqa: E402
from meps_dist.engine.learner import WALL_CLOCK_FIELDS  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]  # experiments/
WORKER_CMDLINE = b"ray::RolloutWorker"  # the actor class (workers/actor.py)


def _parent(pid: int) -> int:
    with open(f"/proc/{pid}/stat", "rb") as fh:
        return int(fh.read().rsplit(b")", 1)[1].split()[1])  # the field after the state


def my_rollout_workers() -> list[int]:
    """PIDs of live rollout-worker processes that descend from this process."""
    me, found = os.getpid(), []
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        pid = int(entry)
        try:
            with open(f"/proc/{pid}/cmdline", "rb") as fh:
                if not fh.read().startswith(WORKER_CMDLINE):
                    continue
            ancestor = pid
            while ancestor > 1 and ancestor != me:
                ancestor = _parent(ancestor)
        except (OSError, ValueError, IndexError):
            continue  # gone meanwhile
        if ancestor == me:
            found.append(pid)
    return found


class Killer(threading.Thread):
    """SIGKILLs a random rollout worker of this process every `every_s` seconds until stopped."""

    def __init__(self, every_s: float, seed: int):
        super().__init__(daemon=True)
        self.every_s, self.rng, self.kills, self.stop = every_s, random.Random(seed), 0, threading.Event()

    def run(self) -> None:
        while not self.stop.wait(self.every_s):
            workers = my_rollout_workers()
            if workers:
                try:
                    os.kill(self.rng.choice(workers), signal.SIGKILL)
                    self.kills += 1
                except ProcessLookupError:
                    pass


def one_run(args, logdir: Path, chaos: bool) -> dict:
    overrides = [f"N={args.n}", f"b={args.b}", f"noise_table_size={args.noise_table_size}", "checkpoint_every=10"]
    session = run_module.create(
        args.algo,
        args.env,
        None,
        overrides,
        logdir=str(logdir),
        seed=args.seed,
        iterations=args.iterations,
        executor="ray",
        workers=args.workers,
    )
    said: list[str] = []
    killer = Killer(args.kill_every, args.seed) if chaos else None
    t0 = time.perf_counter()
    if killer:
        killer.start()
    try:
        result = run_module.train(session, say=said.append)
    finally:
        if killer:
            killer.stop.set()
            killer.join()
    wall = time.perf_counter() - t0
    return {
        "wall_s": wall,
        "rows": result.rows,
        "iterations": result.iterations,
        "kills": killer.kills if killer else 0,
        "lost_messages": sum(" lost (" in line for line in said),
        "mu": np.load(logdir / "policy_final.npz")["mu"],
    }


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--algo", default="ars")
    parser.add_argument("--env", default="Swimmer-v5")
    parser.add_argument("--iterations", type=int, default=300)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--n", type=int, default=8, help="directions N")
    parser.add_argument("--b", type=int, default=4, help="top directions b")
    parser.add_argument("--noise-table-size", type=int, default=5_000_000)
    parser.add_argument("--kill-every", type=float, default=4.0, help="seconds between kills")
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--out", type=Path, default=ROOT / "results")
    args = parser.parse_args(argv)

    with tempfile.TemporaryDirectory(prefix="meps-chaos-") as tmp:
        calm = one_run(args, Path(tmp) / "calm", chaos=False)
        chaos = one_run(args, Path(tmp) / "chaos", chaos=True)

    def strip(rows):
        return [{k: v for k, v in r.items() if k not in WALL_CLOCK_FIELDS} for r in rows]

    same_rows, same_mu = strip(calm["rows"]) == strip(chaos["rows"]), bool(np.array_equal(calm["mu"], chaos["mu"]))
    summary = {
        "command": (
            "python experiments/engineering/chaos_soak.py " + " ".join(sys.argv[1:] if argv is None else argv)
        ).strip(),
        "machine": {"cpu": cpu_info().get("model"), "cores": os.cpu_count(), "python": platform.python_version()},
        "algo": args.algo,
        "env": args.env,
        "workers": args.workers,
        "N": args.n,
        "b": args.b,
        "iterations_planned": args.iterations,
        "kill_every_s": args.kill_every,
        "kills": chaos["kills"],
        "workers_lost_reported": chaos["lost_messages"],
        "iterations_done": chaos["iterations"],
        "iterations_lost": args.iterations - chaos["iterations"],
        "rows_identical": same_rows,
        "mu_identical": same_mu,
        "wall_s_undisturbed": round(calm["wall_s"], 1),
        "wall_s_chaos": round(chaos["wall_s"], 1),
        "slowdown": round(chaos["wall_s"] / calm["wall_s"], 3),
    }
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "chaos_soak.json").write_text(json.dumps(summary, indent=2) + "\n")
    (args.out / "chaos_soak.md").write_text(
        f"# Chaos soak\n\n`{summary['command']}` on {summary['machine']['cpu']} ({summary['machine']['cores']} "
        "cores).\n\n"
        f"{args.algo} on {args.env}, N = {args.n}, b = {args.b}, {args.workers} Ray workers, {args.iterations} "
        f"iterations; a random rollout worker SIGKILLed every {args.kill_every:g} s, against the same run "
        "undisturbed.\n\n"
        "| kills | losses reported | iterations lost | metrics rows identical | mu identical | wall undisturbed | wall "
        "with kills | slowdown |\n"
        "|---|---|---|---|---|---|---|---|\n"
        f"| {summary['kills']} | {summary['workers_lost_reported']} | {summary['iterations_lost']} | {same_rows} | "
        f"{same_mu} "
        f"| {summary['wall_s_undisturbed']} s | {summary['wall_s_chaos']} s | {summary['slowdown']:.2f} |\n\n"
        "A kill that lands between iterations (the worker idle) is noticed at the next call; every lost "
        "worker's unfinished jobs run again elsewhere and a replacement starts, so each iteration is "
        "applied exactly once, with the numbers of the undisturbed run.\n"
    )
    print(json.dumps(summary, indent=2))
    return 0 if same_rows and same_mu and summary["iterations_lost"] == 0 else 1


if __name__ == "__main__":
    sys.exit(main())
