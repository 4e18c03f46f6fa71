"""What MEPS's entropy bonus is worth against the return, rollout by rollout, at a trained policy.

Runs a run's final policy (policy_final.npz: mu and the normaliser) on its task with training's
noise, each rollout's parameters mu + sign * sigma * delta + v * xi (delta, xi standard normal),
and records the per-step entropy term h(s_t) of the run's reading (eq. 19). It splits the
rollouts into those that fell (terminated) and those that lasted, and gives for each group the
return, the length, h per step, and the length-neutral bonus alpha * sum_t (h(s_t) - h_bar) with
h_bar the mean per-step term over all the rollouts (entropy_baseline = iteration_mean). --noise
runs the same policy under other noise (v = 0: no parameter draws; h is then computed at the
run's v, which only shifts it by a constant).

    python experiments/entropy_by_outcome.py experiments/runs/entropy-ant10m/Ant-v5__meps__s3 \\
        --episodes 40 -o experiments/results/entropy-ant10m/bonus_by_outcome.md
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np

from meps_dist.core.entropy import gaussian_policy_entropy


def rollouts(run: Path, episodes: int, sigma: float, v: float, seed: int) -> tuple[list[dict], dict]:
    config = json.loads((run / "config.json").read_text())
    algo, env_id = config["algo"], config["run"]["env_id"]
    policy = np.load(run / "policy_final.npz")
    mu, mean, std = policy["mu"], policy["obs_mean"], policy["obs_std"]
    v_run = float(algo.get("policy_std", 0.01)) or 0.01
    mode = algo.get("entropy", "eq19_scalar")
    env = gym.make(env_id, **config["run"].get("env_kwargs", {}))
    low, high = env.action_space.low, env.action_space.high
    rng = np.random.default_rng(seed)
    out = []
    for episode in range(episodes):
        sign = 1.0 if episode % 2 == 0 else -1.0
        theta = mu + sign * sigma * rng.standard_normal(mu.shape) + v * rng.standard_normal(mu.shape)
        obs, _ = env.reset(seed=seed * 100_000 + episode)
        h, total, terminated = [], 0.0, False
        for _ in range(100_000):
            s = (obs - mean) / std
            h.append(float(gaussian_policy_entropy(v_run, s, mu.shape[1], mode)))
            obs, reward, terminated, truncated, _ = env.step(np.clip(s @ theta, low, high))
            total += float(reward)
            if terminated or truncated:
                break
        out.append({"steps": len(h), "return": total, "fell": bool(terminated), "h_sum": float(np.sum(h))})
    settings = {"env_id": env_id, "mode": mode, "v_run": v_run, "alpha": float(algo.get("alpha", 0.0))}
    return out, settings


def table(run: Path, rows: list[dict], settings: dict, sigma: float, v: float) -> list[str]:
    alpha = settings["alpha"]
    h_bar = sum(r["h_sum"] for r in rows) / sum(r["steps"] for r in rows)
    for r in rows:
        r["bonus"] = alpha * (r["h_sum"] - h_bar * r["steps"])
    lines = [
        f"**{run.name}** ({settings['env_id']}, entropy={settings['mode']}, alpha={alpha:g}; noise sigma={sigma:g}, "
        f"v={v:g}; h_bar={h_bar:.3f} a step over {len(rows)} rollouts, std of the returns "
        f"{np.std([r['return'] for r in rows]):,.1f}, of the bonuses {np.std([r['bonus'] for r in rows]):,.1f})",
        "",
        "| rollouts | n | length | return | h per step | bonus per rollout | bonus per step |",
        "|---|---:|---:|---:|---:|---:|---:|",
    ]
    for name, group in (("fell", [r for r in rows if r["fell"]]), ("lasted", [r for r in rows if not r["fell"]])):
        if not group:
            lines.append(f"| {name} | 0 | | | | | |")
            continue
        steps = sum(r["steps"] for r in group)
        lines.append(
            f"| {name} | {len(group)} | {steps / len(group):,.0f} | {np.mean([r['return'] for r in group]):,.1f} | "
            f"{sum(r['h_sum'] for r in group) / steps:.3f} | {np.mean([r['bonus'] for r in group]):+,.2f} | "
            f"{sum(r['bonus'] for r in group) / steps:+.4f} |"
        )
    return lines + [""]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("runs", nargs="+", type=Path, help="run directories with policy_final.npz")
    parser.add_argument("--episodes", type=int, default=40)
    parser.add_argument(
        "--noise",
        action="append",
        default=[],
        metavar="SIGMA,V",
        help="the directions' scale and the parameter draws' std to run each policy with "
        "(repeatable; default: the run's own sigma and policy_std, v = 0 for ARS)",
    )
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("-o", "--output", type=Path)
    args = parser.parse_args(argv)
    lines = [
        "# The length-neutral entropy bonus against the return, by outcome",
        "",
        f"Written by `python experiments/entropy_by_outcome.py {' '.join(sys.argv[1:])}`. Each rollout runs the "
        "run's final mean plus the noise its block names (sigma * delta + v * xi); *fell*: terminated before the time "
        "limit. *bonus*: "
        "alpha * sum_t (h(s_t) - h_bar), what the rollout's G_e gains from the entropy term.",
        "",
    ]
    for run in args.runs:
        algo = json.loads((run / "config.json").read_text())["algo"]
        noises = [tuple(float(x) for x in pair.split(",")) for pair in args.noise] or [
            (float(algo["sigma"]), float(algo.get("policy_std", 0.0)))
        ]
        for sigma, v in noises:
            rows, settings = rollouts(run, args.episodes, sigma, v, args.seed)
            lines += table(run, rows, settings, sigma, v)
    text = "\n".join(lines)
    if args.output:
        args.output.parent.mkdir(parents=True, exist_ok=True)
        args.output.write_text(text + "\n")
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
