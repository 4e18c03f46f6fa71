"""Score a run's mean policies on many evaluation episodes, by replaying the run from a checkpoint.

A run scores the mean each iteration starts from on `eval_episodes` episodes (1 for the Humanoid
run): one episode from one reset state, a noisy figure to call a threshold reached on. The ARS
authors' code (modestyachts/ARS, ars.py) averages 100 episodes every 10 iterations. This replays
the iterations after a checkpoint and, before each iteration named, scores the mean it starts
from on K episodes from the run's evaluation seeds (its first `eval_episodes` are the run's own
evaluation of it; for the final mean, its first `final_eval_episodes` are final_eval.json's).

A seed fixes a run at any worker count, so the replay is the run itself. Each replayed row's
evaluation return and steps are checked against the run's metrics.jsonl, and the first of the K
episodes against the row's own evaluation (where K is at least as many); a difference stops the
replay with an error. A scored entry's `seconds` are those of its scoring only (before
2026-12-21 they included the replayed iteration that follows it). Nothing is
written into the run's directory. CKPT may be any checkpoint file of the run, e.g. one copied out
before the run's rotation (`keep_checkpoints`) deleted it. The run's last checkpoint with
`--score LAST+1` scores the mean the run ended with (policy_final.npz's), checked against
final_eval.json, with nothing to replay.

    .venv/bin/python experiments/reproduction/reeval.py LOGDIR CKPT --score 697,698 --episodes 100 [--threshold 6000] \\
        [--save DIR] [--workers 2] -o out.json
"""

from __future__ import annotations

import os

os.environ.setdefault("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0")  # a local cluster on 127.0.0.1; read at Ray's import

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from meps_dist.engine.checkpoint import read_checkpoint, restore
from meps_dist.engine.run import build_learner, resume
from meps_dist.engine.run_dir import read_metrics, save_policy
from meps_dist.errors import MepsError


def entry(iteration: int, want: dict, returns, lengths, threshold, limit: int, seconds: float) -> dict:
    return {
        "iteration": iteration,
        "timesteps": want["timesteps"],
        "episodes": want["episodes"],
        "run_eval_return": want["eval_return"],
        "eval_episodes": len(returns),
        "mean": float(np.mean(returns)),
        "std": float(np.std(returns)),
        "median": float(np.median(returns)),
        "min": float(np.min(returns)),
        "max": float(np.max(returns)),
        "threshold": threshold,
        "share_at_least_threshold": None if threshold is None else float(np.mean(np.asarray(returns) >= threshold)),
        "mean_length": float(np.mean(lengths)),
        "full_length_share": float(np.mean(np.asarray(lengths) >= limit)),
        "returns": [float(r) for r in returns],
        "lengths": [int(n) for n in lengths],
        "seconds": seconds,
    }


def describe(e: dict, own: str, limit: int) -> str:
    run = "-" if e["run_eval_return"] is None else f"{e['run_eval_return']:,.1f}"
    return (
        f"iteration {e['iteration']}: {own} {run}; over {e['eval_episodes']} episodes mean {e['mean']:,.1f} "
        f"(std {e['std']:,.1f}, median {e['median']:,.1f}, {e['min']:,.1f}-{e['max']:,.1f}), "
        f"{e['full_length_share']:.0%} of them the full {limit} steps"
    )


def replay(
    logdir: str,
    ckpt: str,
    score: list[int],
    episodes: int,
    executor: str = "ray",
    workers: int = 2,
    threshold: float | None = None,
    save: str | None = None,
    say=print,
) -> dict:
    """Replay `logdir`'s run from `ckpt` through max(score); before each iteration in `score`, score
    the mean it starts from on `episodes` evaluation episodes (with the share of them at or above
    `threshold`, if given), and with `save`, write each scored mean there as a policy file
    (policy_iterNNNNN.npz, for `meps-dist eval --seed RUN_SEED`)."""
    logdir = Path(logdir)
    try:
        state = read_checkpoint(Path(ckpt))
    except Exception as exc:  # noqa: BLE001 - a truncated or foreign file
        raise MepsError(f"{ckpt!r} is not a usable checkpoint ({type(exc).__name__}: {exc})") from None
    start = state["counters"]["iteration"]
    if not score or min(score) <= start:
        raise MepsError(f"{ckpt!r} is at iteration {start}: give iterations after it to score (--score)")
    recorded = {row["iteration"]: row for row in read_metrics(logdir)}
    end = max(recorded, default=0)
    final = bool(recorded) and score == [start + 1] and start == end  # the last checkpoint's mean: the final one
    beyond = [] if final else [i for i in score if i > end]
    if beyond:
        raise MepsError(
            f"{logdir}/metrics.jsonl ends at iteration {end}: {', '.join(map(str, beyond))} "
            f"{'is' if len(beyond) == 1 else 'are'} past it (the mean it ended with, {end + 1}, is scored "
            f"on its own, from the checkpoint at iteration {end}: --score {end + 1})"
        )
    missing = [] if final else [i for i in range(start + 1, max(score) + 1) if i not in recorded]
    if missing:
        raise MepsError(
            f"{logdir}/metrics.jsonl has no rows for iterations {missing[0]}-{missing[-1]}: the replay "
            "could not be checked against them"
        )
    session = resume(logdir, iterations=10**9, executor=executor, workers=workers)
    if (state["algo"], state["env_id"]) != (session.run.algo, session.run.env_id):
        raise MepsError(f"{ckpt!r} is of a {state['algo']} run on {state['env_id']}, not of {logdir}")
    learner = build_learner(session.run, session.algo_config, session.task, say=say)
    restore(learner, state)
    limit = session.task.max_episode_steps or 0
    scored = []
    with learner.executor:
        if final:  # the mean the run ended with (policy_final.npz's): nothing to replay
            t0 = time.perf_counter()
            returns, lengths = learner.evaluate(episodes)
            seconds = time.perf_counter() - t0
            ended = (
                json.loads((logdir / "final_eval.json").read_text()) if (logdir / "final_eval.json").is_file() else None
            )
            own = len(ended["eval_returns"]) if ended else 0
            if ended and episodes >= own and returns[:own] != ended["eval_returns"]:
                raise MepsError(
                    f"the final mean's first {own} episodes scored {returns[:own]}, final_eval.json "
                    f"{ended['eval_returns']}"
                )
            last = recorded[start]
            scored.append(
                entry(
                    start + 1,
                    {**last, "eval_return": ended["eval_return"] if ended else None},
                    returns,
                    lengths,
                    threshold,
                    limit,
                    seconds,
                )
                | {"final": True}
            )
            say(describe(scored[-1], "the run's final evaluation", limit))
        while not final and learner.counters.iteration < max(score):
            iteration = learner.counters.iteration + 1  # the row this step writes, scoring the mean it starts from
            t0 = time.perf_counter()
            many = learner.evaluate(episodes) if iteration in score else None
            seconds = time.perf_counter() - t0  # the scoring only, not the replayed step
            if many is not None and save:
                Path(save).mkdir(parents=True, exist_ok=True)
                save_policy(
                    Path(save) / f"policy_iter{iteration:05d}.npz",
                    learner.strategy.mean.copy(),
                    *learner.normaliser(),
                    session.run.env_id,
                    session.run.algo,
                )
            row = learner.step()
            want = recorded[iteration]
            got = (row["iteration"], row["timesteps"], row["eval_return"])
            if got != (want["iteration"], want["timesteps"], want["eval_return"]):
                raise MepsError(
                    f"the replay differs from the run at iteration {iteration}: {got} against "
                    f"{(want['iteration'], want['timesteps'], want['eval_return'])}"
                )
            if many is None:
                say(f"iteration {iteration}: replayed as recorded")
                continue
            returns, lengths = many
            own = session.run.eval_episodes  # the run's own evaluation: the first of these episodes
            if (
                row["eval_return"] is not None
                and episodes >= own
                and float(np.mean(returns[:own])) != row["eval_return"]
            ):
                raise MepsError(
                    f"iteration {iteration}: the first {own} of the {episodes} episodes scored "
                    f"{float(np.mean(returns[:own]))!r}, the run's own evaluation {row['eval_return']!r}"
                )
            scored.append(entry(iteration, want, returns, lengths, threshold, limit, seconds))
            say(describe(scored[-1], "the run's evaluation", limit))
    return {
        "logdir": str(logdir),
        "checkpoint": str(ckpt),
        "task": session.run.env_id,
        "algo": session.run.algo,
        "seed": session.run.seed,
        "executor": executor,
        "workers": workers,
        "scored": scored,
        "date": time.strftime("%Y-%m-%d %H:%M:%S"),
    }


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("logdir", help="the run's directory (config.json, metrics.jsonl); only read")
    parser.add_argument("ckpt", help="a checkpoint file of that run to replay from")
    parser.add_argument(
        "--score", required=True, help="iterations to score, comma-separated (each after the checkpoint's)"
    )
    parser.add_argument(
        "--episodes", type=int, default=100, help="evaluation episodes per scored iteration (default 100)"
    )
    parser.add_argument(
        "--threshold", type=float, default=None, help="also give the share of episodes at or above this return"
    )
    parser.add_argument("--save", default=None, metavar="DIR", help="write each scored mean into DIR as a policy file")
    parser.add_argument("--executor", choices=("serial", "ray"), default="ray")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("-o", "--out", required=True, metavar="OUT.json")
    args = parser.parse_args(argv)
    try:
        score = sorted({int(i) for i in args.score.split(",") if i.strip()})
    except ValueError:
        parser.error(f"--score takes iteration numbers, comma-separated, not {args.score!r}")
    if args.episodes < 1:
        parser.error("--episodes must be at least 1")
    try:
        result = replay(
            args.logdir, args.ckpt, score, args.episodes, args.executor, args.workers, args.threshold, args.save
        )
    except MepsError as exc:
        print(f"reeval: {exc}", file=sys.stderr)
        return 2
    Path(args.out).write_text(json.dumps(result, indent=1) + "\n")
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
