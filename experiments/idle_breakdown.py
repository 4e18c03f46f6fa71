"""Where the workers' idle time goes, iteration by iteration: a diagnosis for the Ray executor's
static dealing on tasks whose episodes end unequally (issue 16, item 2).

The run in LOGDIR continues from its latest checkpoint on W Ray workers (its directory is not
written). For every executor call the driver notes when the call's dealing began and when each
chunk's result arrived; each chunk brings the seconds its worker spent computing (`busy`), and
its results the episodes' lengths. A call's idle worker time, W x its wall time less the
workers' busy seconds, then splits into

- *imbalance*: the time a worker waits, its chunks back, for the call's last chunk (the last
  arrival minus the worker's own), the share that balancing could remove;
- *overhead*: the rest, the time between the call's start and a chunk's arrival in which its
  worker did not compute (sending the chunk, deserialising the context and the jobs, sending the
  results back, and time the worker's process did not get a core; a worker that got no chunk).

The imbalance splits into *work*, the idle that the workers' unequal lane steps (their episodes'
environment steps) would leave if both computed at the call's own seconds per lane step, and
*speed*, the rest: a worker computing as much work more slowly than the other (its core slower
that moment, or its process off the core for a while), negative where the speeds offset the
work. All of a chunk's cost is put on its lane steps, though both workers' locksteps also pay
per step of their longest episode (the same 1,000 on a hopping policy), so the work part is
somewhat overstated. On two workers the script also gives the log of the ratio of their seconds
per lane step, its spread and its correlation from one call to the next: a persistent ratio
could be dealt for (more jobs to the faster worker), one that changes from call to call only by
balancing as the call runs.

    python experiments/idle_breakdown.py LOGDIR --workers 2 --iterations 30 -o breakdown.json
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import statistics
import sys
import time
from pathlib import Path

import numpy as np

from meps_dist.engine.checkpoint import restore
from meps_dist.engine.run import build_learner, resume
from meps_dist.core.rollout import JobFailure
from workers.dealing import DEALINGS
from workers.scorer import is_mean_policy


class Recorder:
    """An executor's listener (workers/ray_executor.py, `listeners`): per call on the workers,
    its wall time and its chunks (worker, arrival in seconds from the call's start, busy seconds,
    jobs, lane steps, those of mean-policy episodes, longest episode), in `calls`."""

    def __init__(self):
        self.calls: list[dict] = []
        self.t0 = 0.0

    def call_started(self, call) -> None:
        self.t0 = time.perf_counter()
        self.calls.append({"start": 0.0, "chunks": []})

    def chunk_answered(self, call, entry, value) -> None:
        if value is None or isinstance(value[0], JobFailure):
            return
        out, busy, _ = value
        steps = {r.job_id: r.steps for r in out}
        mean = sum(steps.get(job.job_id, 0) for job in entry.jobs if is_mean_policy(job))
        self.calls[-1]["chunks"].append(
            {
                "worker": entry.slot.index,
                "arrived": time.perf_counter() - self.t0,
                "busy": busy,
                "jobs": len(out),
                "lane_steps": int(sum(steps.values())),
                "mean_steps": int(mean),
                "ticks": int(max(steps.values(), default=0)),
            }
        )

    def call_ended(self, call) -> None:
        self.calls[-1]["end"] = time.perf_counter() - self.t0


@contextlib.contextmanager
def record(executor):
    """Within the block, the calls of `executor` on the workers as a Recorder notes them, in the
    list it yields; the executor has no listener of it after."""
    recorder = Recorder()
    executor.listeners.append(recorder)
    try:
        yield recorder.calls
    finally:
        executor.listeners.remove(recorder)


def breakdown(calls: list[dict], workers: int) -> dict:
    """Per call (`start`, `end`, its `chunks`: worker, arrived, busy, lane_steps): its wall time,
    and as shares of its worker time (W x wall) its idle, imbalance and overhead, and the
    imbalance's work part (the idle its unequal lane steps would leave at equal speeds: each
    worker's shortfall from the busiest in lane steps, at the call's own seconds per lane step)
    and speed part (the rest; negative where the speeds happened to offset the work); and over
    the calls on two workers, the log of the ratio of the second worker's seconds per lane step to
    the first's: its mean, spread, and correlation from one call to the next."""
    rows, logs = [], []
    for call in calls:
        chunks = call["chunks"]
        if not chunks or "end" not in call:  # (a call that raised)
            continue
        wall = call["end"] - call["start"]
        busy = sum(ch["busy"] for ch in chunks)
        rate = busy / max(1, sum(ch["lane_steps"] for ch in chunks))
        last = max(ch["arrived"] for ch in chunks)
        per_worker: dict[int, dict] = {}
        for ch in chunks:
            w = per_worker.setdefault(ch["worker"], {"busy": 0.0, "lane_steps": 0, "mean_steps": 0, "arrived": 0.0})
            w["busy"] += ch["busy"]
            w["lane_steps"] += ch["lane_steps"]
            w["mean_steps"] += ch.get("mean_steps", 0)
            w["arrived"] = max(w["arrived"], ch["arrived"])
        imbalance = sum(last - w["arrived"] for w in per_worker.values())
        top = max(w["lane_steps"] for w in per_worker.values())
        work = rate * sum(top - w["lane_steps"] for w in per_worker.values())
        idle = workers * wall - busy
        share = workers * wall
        order = sorted(per_worker)
        rows.append(
            {
                "wall_s": wall,
                "idle": idle / share,
                "imbalance": imbalance / share,
                "work": work / share,
                "speed": (imbalance - work) / share,
                "overhead": (idle - imbalance) / share,
                "lane_steps": [per_worker[k]["lane_steps"] for k in order],
                "mean_steps": [per_worker[k]["mean_steps"] for k in order],
                "busy_s": [per_worker[k]["busy"] for k in order],
            }
        )
        if len(per_worker) == 2:
            w0, w1 = (per_worker[k] for k in order)
            if w0["lane_steps"] and w1["lane_steps"] and w0["busy"] > 0 and w1["busy"] > 0:
                logs.append(math.log((w1["busy"] / w1["lane_steps"]) / (w0["busy"] / w0["lane_steps"])))
    keys = ("idle", "imbalance", "work", "speed", "overhead")
    summary: dict = {"calls": len(rows)}
    if rows:
        summary.update({"median_" + k: statistics.median(r[k] for r in rows) for k in keys})
        summary.update({"mean_" + k: statistics.fmean(r[k] for r in rows) for k in keys})
    pairs = [r["lane_steps"] for r in rows if len(r["lane_steps"]) == 2]
    if pairs:
        summary["lane_steps_diff_median"] = statistics.median(abs(a - b) / ((a + b) / 2) for a, b in pairs)
    if len(logs) >= 3:
        summary["speed_log_ratio_mean"] = statistics.fmean(logs)
        summary["speed_log_ratio_std"] = statistics.pstdev(logs)
        summary["speed_log_ratio_lag1_corr"] = float(np.corrcoef(logs[:-1], logs[1:])[0, 1])
    return {"summary": summary, "calls": rows}


def run(logdir: str, workers: int, iterations: int, dealing: str, say=print) -> dict:
    session = resume(logdir, overrides=[f"dealing={dealing}"], iterations=10**9, executor="ray", workers=workers)
    learner = build_learner(session.run, session.algo_config, session.task, say=say)
    restore(learner, session.state)
    with learner.executor as executor:
        learner.step()  # untimed: the workers warm
        with record(executor) as calls:
            for i in range(iterations):
                row = learner.step()
                say(f"{i:3d} {row['steps_per_s']:9,.0f} steps/s  idle {row['idle_fraction']:6.1%}")
    out = breakdown(calls, workers)
    say(describe(out["summary"]))
    return {
        "logdir": str(logdir),
        "task": session.run.env_id,
        "algo": session.run.algo,
        "workers": workers,
        "dealing": dealing,
        **out,
        "raw": calls,
        "date": time.strftime("%Y-%m-%d %H:%M:%S"),
    }


def describe(s: dict) -> str:
    if not s["calls"]:
        return "no calls recorded"
    text = (
        f"mean share of worker time over {s['calls']} calls: idle {s['mean_idle']:.1%} = imbalance "
        f"{s['mean_imbalance']:.1%} "
        f"(work {s['mean_work']:.1%} + speed {s['mean_speed']:.1%}) + overhead {s['mean_overhead']:.1%} "
        f"(medians: idle {s['median_idle']:.1%}, imbalance {s['median_imbalance']:.1%}, work {s['median_work']:.1%}, "
        f"overhead {s['median_overhead']:.1%})"
    )
    if "lane_steps_diff_median" in s:
        text += f"; the workers' lane steps differ by a median {s['lane_steps_diff_median']:.1%}"
    if "speed_log_ratio_std" in s:
        text += (
            "; log of the second worker's seconds per lane step over the first's: mean "
            f"{s['speed_log_ratio_mean']:+.3f}, "
            f"std {s['speed_log_ratio_std']:.3f}, lag-1 correlation {s['speed_log_ratio_lag1_corr']:+.2f}"
        )
    return text


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("logdir")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--iterations", type=int, default=30)
    parser.add_argument("--dealing", default="static", choices=list(DEALINGS))
    parser.add_argument("-o", "--output")
    args = parser.parse_args(argv)
    result = run(args.logdir, args.workers, args.iterations, args.dealing)
    if args.output:
        Path(args.output).write_text(json.dumps(result, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
