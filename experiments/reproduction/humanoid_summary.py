"""A long run's figures against the ARS paper's Humanoid headline, finished or not (issue 16):
its curve as CSV, and a table of when its evaluation return first reached each threshold, in
iterations, environment steps, episodes, wall time and CPU-hours (wall time x the CPUs the run
had), with the ARS paper's 6,000 on Humanoid-v1 beside it (a median of 21 minutes on 48 CPUs,
about 16.8 CPU-hours, and 142,600 episodes in their Table 1).

    python experiments/reproduction/humanoid_summary.py experiments/runs/humanoid/Humanoid-v5__ars__s1 \\
        --cpus 2 -o experiments/results/humanoid

The wall time is the run's own (`wall_time_s` of metrics.jsonl: summed over its sittings, the
time between them not counted). Writes curve.csv and summary.md; the PNG comes from
`meps-dist plot`. With `--reeval FILE.json` (experiments/reproduction/reeval.py's output, repeatable) the
summary adds the means it scored on many episodes: a run's own evaluation is `eval_episodes`
episodes (1 for the Humanoid run), where the ARS authors' code averages 100.
"""

from __future__ import annotations

import argparse
import csv
import json
import shlex
import sys
from pathlib import Path

from meps_dist.engine.run_dir import read_metrics

THRESHOLDS = (500, 1_000, 2_000, 3_000, 4_000, 5_000, 6_000)
ARS_PAPER = {"minutes": 21, "cpus": 48, "episodes": 142_600}  # Humanoid-v1 to 6,000, median of their seeds
COLUMNS = (
    "iteration",
    "timesteps",
    "episodes",
    "train_episodes",
    "wall_time_s",
    "eval_return",
    "eval_episode_length",
    "train_episode_length",
    "steps_per_s",
    "idle_fraction",
)


def episodes_word(n: int) -> str:
    return (
        "one episode, on the run's fixed evaluation seed"
        if n == 1
        else f"the mean of {n} episodes, on the run's fixed evaluation seeds"
    )


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("run", type=Path, help="a run directory (metrics.jsonl, config.json)")
    parser.add_argument("--cpus", type=int, required=True, help="the CPUs the run had (its workers and driver)")
    parser.add_argument("--machine", default="", help="a line naming the machine, for the summary")
    parser.add_argument(
        "--reeval",
        type=Path,
        action="append",
        default=[],
        metavar="FILE.json",
        help="experiments/reproduction/reeval.py's scores of some of the run's means on many episodes (repeatable)",
    )
    parser.add_argument("-o", "--out", type=Path, required=True)
    args = parser.parse_args(argv)
    rows = [r for r in read_metrics(args.run) if r.get("eval_return") is not None]
    if not rows:
        print(f"{args.run}: no evaluated iteration yet", file=sys.stderr)
        return 1
    config = json.loads((args.run / "config.json").read_text())
    args.out.mkdir(parents=True, exist_ok=True)
    with open(args.out / "curve.csv", "w", newline="") as fh:
        writer = csv.writer(fh)
        writer.writerow(COLUMNS)
        for r in rows:
            writer.writerow([r.get(c) for c in COLUMNS])

    def cpu_h(row: dict) -> float:
        return row["wall_time_s"] * args.cpus / 3600

    last = rows[-1]
    tail = rows[-10:]
    best = max(rows, key=lambda r: r["eval_return"])
    ars_cpu_h = ARS_PAPER["minutes"] / 60 * ARS_PAPER["cpus"]
    lines = [
        f"# {config['run']['env_id']}, {config['run']['algo']}, seed {config['run']['seed']}",
        "",
        f"Run: `{args.run}`{'; ' + args.machine if args.machine else ''}. Written by "
        f"`python experiments/reproduction/humanoid_summary.py {args.run} --cpus {args.cpus}"
        f"{' --machine ' + shlex.quote(args.machine) if args.machine else ''}"
        f"{''.join(' --reeval ' + str(p) for p in args.reeval)} -o {args.out}`.",
        "",
        f"- where it stands: iteration {last['iteration']:,}, {last['timesteps']:,} environment steps, "
        f"{last['episodes']:,} episodes ({last['train_episodes']:,} of them training), "
        f"{last['wall_time_s'] / 60:,.1f} min wall on {args.cpus} CPUs = {cpu_h(last):.2f} CPU-hours",
        f"- evaluation return ({episodes_word(config['run']['eval_episodes'])}, "
        f"every iteration): last {last['eval_return']:,.1f} (episode of {last['eval_episode_length']:.0f} steps), "
        f"mean of the last {len(tail)} {sum(r['eval_return'] for r in tail) / len(tail):,.1f}, "
        f"best {best['eval_return']:,.1f} (iteration {best['iteration']})",
        f"- the ARS paper, Humanoid-v1 to 6,000: median {ARS_PAPER['minutes']} min on {ARS_PAPER['cpus']} CPUs = "
        f"{ars_cpu_h:.1f} CPU-hours, {ARS_PAPER['episodes']:,} episodes",
        "",
        "| evaluation return first >= | iteration | environment steps | episodes | wall (min) | CPU-hours | "
        "against the ARS paper's 6,000 |",
        "|---:|---:|---:|---:|---:|---:|---|",
    ]
    for threshold in THRESHOLDS:
        hit = next((r for r in rows if r["eval_return"] >= threshold), None)
        if hit is None:
            lines.append(f"| {threshold:,} | not yet | | | | | |")
            continue
        versus = (
            f"{cpu_h(hit) / ars_cpu_h:.2f} of its CPU-hours, {hit['episodes'] / ARS_PAPER['episodes']:.2f} of its "
            "episodes"
            if threshold == 6_000
            else ""
        )
        lines.append(
            f"| {threshold:,} | {hit['iteration']:,} | {hit['timesteps']:,} | {hit['episodes']:,} | "
            f"{hit['wall_time_s'] / 60:,.1f} | {cpu_h(hit):.2f} | {versus} |"
        )
    if config["run"]["eval_episodes"] < 100:
        lines += [
            "",
            f"The thresholds are crossed by the run's own evaluation, {episodes_word(config['run']['eval_episodes'])}; "
            "the ARS authors' code (modestyachts/ARS, ars.py) averages 100 every 10 iterations.",
        ]
    scored = sorted(
        (s for path in args.reeval for s in json.loads(path.read_text())["scored"]), key=lambda s: s["iteration"]
    )
    if scored:
        lines += [
            "",
            "Means scored again on more episodes (`experiments/reproduction/reeval.py`: the run replayed from a "
            "checkpoint, "
            "each replayed row checked against metrics.jsonl; the first episodes are the run's own evaluation "
            "(its `eval_episodes`, or for the final mean final_eval.json's); an iteration scores the mean it starts "
            "from):",
            "",
            "| iteration | environment steps | the run's evaluation | episodes | mean | median | min-max | share >= "
            "6,000 "
            "| share of full length |",
            "|---:|---:|---:|---:|---:|---:|---|---:|---:|",
        ]
        for s in scored:
            at_least = sum(r >= 6_000 for r in s["returns"]) / len(s["returns"])
            label = f"the final mean (after {s['iteration'] - 1:,})" if s.get("final") else f"{s['iteration']:,}"
            own = "-" if s["run_eval_return"] is None else f"{s['run_eval_return']:,.1f}"
            lines.append(
                f"| {label} | {s['timesteps']:,} | {own} | {s['eval_episodes']} | "
                f"{s['mean']:,.1f} | {s['median']:,.1f} | {s['min']:,.1f}-{s['max']:,.1f} | {at_least:.0%} | "
                f"{s['full_length_share']:.0%} |"
            )
    (args.out / "summary.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
