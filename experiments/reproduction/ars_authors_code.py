"""The ARS authors' own training code (github.com/modestyachts/ARS, code/), run on a gymnasium task:
the control for this package's ARS where the two disagree with a paper (Humanoid-v5, README).

Their filter, policy, optimiser, noise table and weighted sum are imported from a checkout of that
repository as they are. Their `Worker` and `ARSLearner` (code/ars.py) are Ray actors written for
gym 0.9 and Ray 0.5, so this file restates their loop in one process, line for line where it can:
the same rollouts (the reward less `shift` each step, `update_filter` on in training and off in
evaluation), the same top-b selection, reward std, `batched_weighted_sum` and SGD step, the same
filter merge and `stats_increment` between iterations, and 100 evaluation episodes every 10
iterations. Where it differs, or needs care:

- their W workers (--workers, 48 as in the paper's Humanoid runs) take turns in one process,
  each with its own env, policy, filter and noise stream, dealt directions as their
  `aggregate_rollouts` deals them; that matters, for their normaliser is not frozen within an
  iteration: `MeanStdFilter.stats_increment` sets `mean` to the running statistic's own mean
  array, which every training state a worker pushes moves in place (only the std is a copy), so
  each worker normalises with a mean that drifts over its own rollouts (this package freezes
  both between iterations, as the ARS paper describes);
- numpy's: their `RunningStat.copy` relies on `np.zeros(None)`, which numpy no longer takes;
- gymnasium's API: `reset(seed=)` once (their `env.seed`), and `terminated or truncated` for done,
  the 1,000-step limit being gymnasium's TimeLimit.

    git clone https://github.com/modestyachts/ARS /tmp/ARS
    python experiments/reproduction/ars_authors_code.py /tmp/ARS/code --env Humanoid-v5 --shift 5 \\
        --n-directions 230 --deltas-used 230 --step-size 0.02 --delta-std 0.0075 \\
        --timesteps 3500000 --workers 48 --seed 237 -o /tmp/ars-authors-s237.csv
"""

from __future__ import annotations

import argparse
import csv
import sys
import time
from pathlib import Path

import gymnasium as gym
import numpy as np


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("code", type=Path, help="the code/ folder of a checkout of modestyachts/ARS")
    parser.add_argument("--env", default="Humanoid-v5")
    parser.add_argument("--n-directions", type=int, default=230)
    parser.add_argument("--deltas-used", type=int, default=230)
    parser.add_argument("--step-size", type=float, default=0.02)
    parser.add_argument("--delta-std", type=float, default=0.0075)
    parser.add_argument("--shift", type=float, default=5.0)
    parser.add_argument("--filter", default="MeanStdFilter")
    parser.add_argument("--rollout-length", type=int, default=1000)
    parser.add_argument("--seed", type=int, default=237, help="their default")
    parser.add_argument(
        "--workers",
        type=int,
        default=48,
        help="their workers, restated in this one process (48: the ARS paper's Humanoid runs)",
    )
    parser.add_argument("--timesteps", type=int, default=4_500_000, help="stop after this many training steps")
    parser.add_argument("--noise-count", type=int, default=250_000_000, help="their table's size (2 GB of float64)")
    parser.add_argument("-o", "--output", type=Path, required=True, help="CSV of the evaluations")
    args = parser.parse_args(argv)

    sys.path.insert(0, str(args.code))
    import filter as ars_filter  # noqa: E402  (theirs)
    import optimizers  # noqa: E402
    import utils  # noqa: E402
    from policies import LinearPolicy  # noqa: E402
    from shared_noise import SharedNoiseTable  # noqa: E402

    # NOTE: their RunningStat.copy() builds RunningStat() with shape None, which numpy since 1.x
    # refuses (np.zeros(None)); it meant a 0-d array, replaced at once by the copied fields
    running_stat_init = ars_filter.RunningStat.__init__
    ars_filter.RunningStat.__init__ = lambda self, shape=(): running_stat_init(self, () if shape is None else shape)

    # their Worker: its own env (seeded once), policy and filter, and its own stream of noise offsets
    noise = np.random.RandomState(12345).randn(args.noise_count).astype(np.float64)  # their create_shared_noise()
    envs = [gym.make(args.env) for _ in range(args.workers)]
    params = {
        "type": "linear",
        "ob_filter": args.filter,
        "ob_dim": envs[0].observation_space.shape[0],
        "ac_dim": envs[0].action_space.shape[0],
    }
    workers = []
    for i, env in enumerate(envs):  # their Worker(seed + 7 * i, ...)
        env.reset(seed=args.seed + 7 * i)
        workers.append((env, LinearPolicy(params), SharedNoiseTable(noise, args.seed + 7 * i + 7)))
    learner_deltas = SharedNoiseTable(noise, seed=args.seed + 3)
    master = LinearPolicy(params)  # the learner's
    w_policy = master.get_weights()
    optimizer = optimizers.SGD(w_policy, args.step_size)
    max_steps = workers[0][0].spec.max_episode_steps

    def rollout(env, policy, shift: float, rollout_length: int) -> tuple[float, int]:
        total_reward, steps = 0.0, 0
        ob, _ = env.reset()
        for _ in range(rollout_length):
            action = policy.act(ob)
            ob, reward, terminated, truncated, _ = env.step(action)
            steps += 1
            total_reward += reward - shift
            if terminated or truncated:
                break
        return total_reward, steps

    def do_rollouts(worker, num_rollouts: int, evaluate: bool) -> dict:
        """Their Worker.do_rollouts."""
        env, policy, deltas = worker
        rollout_rewards, deltas_idx, steps, lengths = [], [], 0, []
        for _ in range(num_rollouts):
            if evaluate:
                policy.update_weights(w_policy)
                deltas_idx.append(-1)
                policy.update_filter = False
                reward, r_steps = rollout(env, policy, 0.0, max_steps)
                rollout_rewards.append(reward)
                lengths.append(r_steps)
            else:
                idx, delta = deltas.get_delta(w_policy.size)
                delta = (args.delta_std * delta).reshape(w_policy.shape)
                deltas_idx.append(idx)
                policy.update_filter = True
                policy.update_weights(w_policy + delta)
                pos_reward, pos_steps = rollout(env, policy, args.shift, args.rollout_length)
                policy.update_weights(w_policy - delta)
                neg_reward, neg_steps = rollout(env, policy, args.shift, args.rollout_length)
                steps += pos_steps + neg_steps
                lengths += [pos_steps, neg_steps]
                rollout_rewards.append([pos_reward, neg_reward])
        return {"deltas_idx": deltas_idx, "rollout_rewards": rollout_rewards, "steps": steps, "lengths": lengths}

    def gather(num_deltas: int, evaluate: bool) -> list[dict]:
        """Their aggregate_rollouts' dealing: int(num_deltas / W) to every worker, then one more
        to each of the first num_deltas % W, the results in that order."""
        share = int(num_deltas / len(workers))
        return [do_rollouts(w, share, evaluate) for w in workers] + [
            do_rollouts(w, 1, evaluate) for w in workers[: num_deltas % len(workers)]
        ]

    timesteps, start = 0, time.time()
    with args.output.open("w", newline="") as f:
        out = csv.writer(f)
        # (the column names of this package's curves, for experiments/reproduction/compare_at_steps.py)
        out.writerow(
            [
                "iteration",
                "timesteps",
                "episodes",
                "wall_s",
                "eval_return",
                "eval_return_std",
                "eval_episode_length",
                "train_episode_length",
                "eval_episodes",
            ]
        )
        i, train_lengths = 0, []
        while timesteps < args.timesteps:
            results = gather(args.n_directions, evaluate=False)
            deltas_idx = np.array([j for r in results for j in r["deltas_idx"]])
            rollout_rewards = np.array([x for r in results for x in r["rollout_rewards"]], dtype=np.float64)
            timesteps += sum(r["steps"] for r in results)
            train_lengths += [n for r in results for n in r["lengths"]]
            # ARSLearner.aggregate_rollouts
            max_rewards = np.max(rollout_rewards, axis=1)
            keep = np.arange(max_rewards.size)[
                max_rewards >= np.percentile(max_rewards, 100 * (1 - (args.deltas_used / args.n_directions)))
            ]
            deltas_idx, rollout_rewards = deltas_idx[keep], rollout_rewards[keep, :]
            rollout_rewards /= np.std(rollout_rewards)
            g_hat, _ = utils.batched_weighted_sum(
                rollout_rewards[:, 0] - rollout_rewards[:, 1],
                (learner_deltas.get(j, w_policy.size) for j in deltas_idx),
                batch_size=500,
            )
            g_hat /= deltas_idx.size
            # ARSLearner.train_step
            w_policy -= optimizer._compute_step(g_hat).reshape(w_policy.shape)
            i += 1
            if i % 10 == 0:  # their evaluation: 100 rollouts of w_policy over the workers, no shift, no filter updates
                evals = gather(100, evaluate=True)
                returns = np.array([x for r in evals for x in r["rollout_rewards"]])
                lengths = [n for r in evals for n in r["lengths"]]
                row = [
                    i,
                    timesteps,
                    i * 2 * args.n_directions,
                    round(time.time() - start, 1),
                    float(returns.mean()),
                    float(returns.std()),
                    float(np.mean(lengths)),
                    float(np.mean(train_lengths)),
                    len(returns),
                ]
                out.writerow(row)
                f.flush()
                train_lengths = []
                print(
                    f"iteration {i}: {timesteps:,} steps, evaluation {returns.mean():.1f} "
                    f"(length {row[6]:.0f}), {row[3]:.0f} s",
                    flush=True,
                )
            # ARSLearner.train: every worker's filter buffer into the master's, then synced back
            for _, policy, _ in workers:
                master.observation_filter.update(policy.get_observation_filter())
            master.observation_filter.stats_increment()
            master.observation_filter.clear_buffer()
            for _, policy, _ in workers:
                policy.observation_filter.sync(master.observation_filter)
                policy.observation_filter.stats_increment()
    return 0


if __name__ == "__main__":
    sys.exit(main())
