"""The ARS authors' trained Humanoid-v1 policies, run on gymnasium's Humanoid-v5: does a linear
policy that ran on v1 (MuJoCo 1.31) still run on v5 (MuJoCo 4.1 here), with and without clipping its
actions into the action bounds first?

The ARS repository (github.com/modestyachts/ARS) ships its policies as
`trained_policies/Humanoid-v1/NAME/lin_policy_plus.npz`: [W (17 x 376), the observation filter's
mean, its std + 1e-8]; its code/run_policy.py acts with W @ ((obs - mean) / std) and does not
clip (gymnasium then charges control cost on the raw action; MuJoCo clamps it to the control range). Humanoid-v5's
observation is v1's less the 28 entries that are constant on v1 (the world body's cinert, cvel and
cfrc_ext, and qfrc_actuator's 6 root entries: their std is 0 in every one of the authors' filters,
so they normalised to 0 on v1): this script drops those columns of W, and keeps every other entry
constant on v1 (each body's mass in cinert, whose value differs on v5) at 0 as it was there.

    git clone https://github.com/modestyachts/ARS /tmp/ARS
    python experiments/reproduction/ars_authors_humanoid.py /tmp/ARS/trained_policies/Humanoid-v1 --episodes 3 \\
        -o experiments/results/humanoid/ars_authors_policies.md
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import gymnasium as gym
import numpy as np

# v1's observation: qpos[2:] (22), qvel (23), cinert (14 x 10), cvel (14 x 6), qfrc_actuator (23),
# cfrc_ext (14 x 6); v5's drops body 0 from cinert, cvel and cfrc_ext and the root's 6 actuator forces
V5_FROM_V1 = np.r_[0:45, 55:185, 191:269, 275:292, 298:376]
DROPPED = np.setdiff1d(np.arange(376), V5_FROM_V1)


def load(path: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(W, mean, std) of a v1 policy, restricted to v5's observation entries, std infinite where
    the entry was constant on v1."""
    W, mean, std = np.load(path, allow_pickle=True)["arr_0"]
    if W.shape != (17, 376):
        raise SystemExit(f"{path}: W is {W.shape}, not a Humanoid-v1 policy (17 x 376)")
    if not np.all(np.asarray(std)[DROPPED] < 1e-7):
        raise SystemExit(f"{path}: an entry v5 drops is not constant in this filter; the mapping does not hold")
    # NOTE: an entry constant on v1 (std + 1e-8 saved) was 0 after normalising there, whatever its
    # weight; v5 keeps some of them (each body's mass in cinert) at other values: they stay 0 here
    std = np.asarray(std)[V5_FROM_V1]
    return W[:, V5_FROM_V1], np.asarray(mean)[V5_FROM_V1], np.where(std < 1e-7, np.inf, std)


def episode(env, W, mean, std, seed: int, clip: bool) -> tuple[float, int, float]:
    """(return, length, the largest |action|) of one episode."""
    obs, _ = env.reset(seed=seed)
    total, steps, biggest = 0.0, 0, 0.0
    low, high = env.action_space.low, env.action_space.high
    while True:
        action = W @ ((obs - mean) / std)  # (code/run_policy.py)
        biggest = max(biggest, float(np.abs(action).max()))
        if clip:
            action = np.clip(action, low, high)
        obs, reward, terminated, truncated, _ = env.step(action)
        total += float(reward)
        steps += 1
        if terminated or truncated:
            return total, steps, biggest


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("policies", type=Path, help="the ARS repository's trained_policies/Humanoid-v1 directory")
    parser.add_argument("--episodes", type=int, default=3)
    parser.add_argument("-o", "--out", type=Path, help="write the table (markdown) here too")
    args = parser.parse_args(argv)
    paths = sorted(args.policies.rglob("lin_policy_plus.npz"))
    if not paths:
        print(f"no lin_policy_plus.npz under {args.policies}", file=sys.stderr)
        return 2
    env = gym.make("Humanoid-v5")
    lines = [
        "| policy | return, unclipped (ARS) | steps | return, clipped | steps | max abs action |",
        "|---|---:|---:|---:|---:|---:|",
    ]
    for path in paths:
        W, mean, std = load(path)
        row = []
        for clip in (False, True):
            runs = [episode(env, W, mean, std, seed, clip) for seed in range(args.episodes)]
            row.append((np.mean([r[0] for r in runs]), np.mean([r[1] for r in runs]), max(r[2] for r in runs)))
        name = str(path.parent.relative_to(args.policies))
        lines.append(
            f"| {name} | {row[0][0]:,.0f} | {row[0][1]:.0f} | {row[1][0]:,.0f} | {row[1][1]:.0f} | {row[0][2]:.1f} |"
        )
        print(lines[-1], flush=True)
    text = "\n".join(lines) + (
        f"\n\nMeans over {args.episodes} episodes (reset seeds 0-{args.episodes - 1}) on gymnasium {gym.__version__}'s "
        f"Humanoid-v5, {time.strftime('%Y-%m-%d')}. Command: `python experiments/reproduction/ars_authors_humanoid.py "
        f"{args.policies} --episodes {args.episodes}`\n"
    )
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
