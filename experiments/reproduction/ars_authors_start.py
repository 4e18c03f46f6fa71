"""A run directory of this package's ARS (`--preset paper`) that starts from one of the ARS authors'
trained linear policies, so that `meps-dist bench --from`, `meps-dist train --resume` and
`meps-dist eval` take a policy that already walks: the way to measure dealing on long, unequal
Walker2d episodes without training for them first.

The ARS repository (github.com/modestyachts/ARS) ships its policies as .npz files of
[W (act_dim x obs_dim), the observation filter's mean, its std] under trained_policies/TASK-v1/;
its code/run_policy.py acts with W @ ((obs - mean) / std). Walker2d-v1's observation is the
same 17 entries as Walker2d-v5's (so are Hopper's, HalfCheetah's and Swimmer's), so the policy
maps over as it is: mu = W^T, and the normaliser's statistics are the filter's mean and std with
`--count` states behind them (the files do not keep the count; it sets how far the states of
the iterations that follow move the normaliser). The run's checkpoint is at iteration 0: its
first iteration is the first from the authors' policy; give `meps-dist train --resume` a budget
(--iterations or --timesteps), as the run directory's own is one iteration.

    git clone https://github.com/modestyachts/ARS /tmp/ARS
    python experiments/reproduction/ars_authors_start.py /tmp/ARS/trained_policies/Walker2d-v1/gait5_reward_11200.npz \\
        --env Walker2d-v5 --logdir runs/walker-gait5
    meps-dist eval runs/walker-gait5
    meps-dist bench --workers 2 --iterations 12 --stretches 4 --from runs/walker-gait5
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from meps_dist.core.envs import task_info
from meps_dist.core.running_stats import ObsStats
from meps_dist.engine.checkpoint import save_checkpoint
from meps_dist.config.resolve import resolve
from meps_dist.engine.run import build_learner, create
from meps_dist.errors import MepsError


def load(path: Path, obs_dim: int, act_dim: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(W, mean, std) of an ARS authors' policy file, checked against the task's dimensions. A V1
    policy's file holds the scalars 0 and 1 of their NoFilter: they are broadcast. The std is
    theirs as saved (their filter's std + 1e-8, as code/run_policy.py divides by it)."""
    try:
        with np.load(path, allow_pickle=True) as data:  # their files are pickled object arrays
            W, mean, std = (np.asarray(a, dtype=np.float64) for a in data[data.files[0]])
    except OSError:
        raise
    except Exception as exc:  # noqa: BLE001 - not a zip, not a pickle, not three arrays
        raise MepsError(
            f"{path}: not an ARS policy file ([W, mean, std] in an .npz): {type(exc).__name__}: {exc}"
        ) from None
    if mean.ndim == 0 and std.ndim == 0:
        mean, std = np.full(obs_dim, float(mean)), np.full(obs_dim, float(std))
    if W.shape != (act_dim, obs_dim) or mean.shape != (obs_dim,) or std.shape != (obs_dim,):
        raise MepsError(
            f"{path}: W is {W.shape} and the filter {mean.shape}; the task needs W of "
            f"({act_dim}, {obs_dim}): a policy of another task"
        )
    return W, mean, std


def start(
    path: Path,
    env_id: str,
    logdir: Path,
    count: int,
    overwrite: bool = False,
    overrides: list[str] = (),
    command: list[str] | None = None,
) -> Path:
    """Write the run directory; its path."""
    if count < 2:
        raise MepsError(f"--count must be >= 2 (the states behind the filter's statistics), got {count}")
    # (checked before create(), which makes the run directory)
    run, algo_config = resolve("ars", env_id, "paper", overrides, iterations=1, executor="serial")
    task = task_info(run.env_id, run.max_episode_steps, run.env_kwargs)
    W, mean, std = load(path, task.obs_dim, task.act_dim)
    if algo_config.variant.startswith("V1") and not (np.all(mean == 0) and np.all(std == 1)):
        raise MepsError(
            f"ARS {algo_config.variant} (the paper preset's on {env_id}) does not normalise its "
            f"observations, but {path.name} has a filter; add --set variant=V2-t (or V2)"
        )
    session = create(
        "ars",
        env_id,
        preset="paper",
        overrides=overrides,
        logdir=logdir,
        overwrite=overwrite,
        iterations=1,
        executor="serial",
        command=command,
    )
    learner = build_learner(session.run, session.algo_config, session.task)
    with learner.executor:
        learner.strategy.load_state_dict({"mean": W.T})
        learner.obs_stats = ObsStats(count, mean.copy(), np.square(std) * count)
        session.config["start"] = {"policy": str(path), "count": count}
        session.run_dir.lock()
        try:
            session.run_dir.clear()  # --overwrite: the run that was there goes, checkpoints and all
            try:
                session.run_dir.write_config(session.config)
                save_checkpoint(session.run_dir.path, learner, session.config, session.run.keep_checkpoints)
                obs_mean, obs_std = learner.normaliser()
                session.run_dir.save_policy("policy_last.npz", learner.strategy.mean, obs_mean, obs_std, env_id, "ars")
            except BaseException:
                session.run_dir.clear()  # no half-written run: a rerun starts afresh
                raise
        finally:
            session.run_dir.unlock()
    return session.run_dir.path


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("policy", type=Path, help="an ARS authors' policy file (trained_policies/TASK-v1/*.npz)")
    parser.add_argument("--env", required=True, metavar="ENV_ID", help="the task, e.g. Walker2d-v5")
    parser.add_argument("--logdir", required=True, type=Path)
    parser.add_argument(
        "--count",
        type=int,
        default=10_000_000,
        help="the states taken to be behind the filter's statistics (default 10,000,000)",
    )
    parser.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override one of the run's settings, as `meps-dist train --set` does (repeatable)",
    )
    parser.add_argument("--overwrite", action="store_true")
    args = parser.parse_args(argv)
    try:
        where = start(args.policy, args.env, args.logdir, args.count, args.overwrite, args.overrides, command=sys.argv)
    except (MepsError, OSError) as exc:
        print(f"ars_authors_start: {exc}", file=sys.stderr)
        return 2
    print(f"{where}: ars (paper) on {args.env} at iteration 0, from {args.policy}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
