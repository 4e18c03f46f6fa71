"""Learning benchmark (issue 2): every algorithm with the paper presets on real MuJoCo tasks.

Runs each (algorithm, task) of RUNS through the real CLI (`meps-dist train`), `--jobs` at a time,
into experiments/runs/learning/ (ignored by git), skipping runs that already finished, then
writes the curves (CSV), a markdown table and a PNG into --out.

    .venv/bin/python experiments/reproduction/learning.py --jobs 2
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import platform
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
RUNS_DIR = ROOT / "experiments" / "runs" / "learning"

# (label, algo, env, timesteps, extra --set overrides)
RUNS = [
    ("meps", "meps", "HalfCheetah-v5", 3_000_000, []),
    ("meps-paper-step", "meps", "HalfCheetah-v5", 1_000_000, ["step_scale=paper"]),
    ("ars", "ars", "HalfCheetah-v5", 3_000_000, []),
    ("ves", "ves", "HalfCheetah-v5", 3_000_000, []),
    ("cmaes", "cmaes", "HalfCheetah-v5", 3_000_000, []),
    # diagnostic: Table IV's "learning rate" 0.02 as pycma's CMA_cmean against pycma's default 1
    ("cmaes-cmean-1", "cmaes", "HalfCheetah-v5", 1_000_000, ["mean_lr=1"]),
    ("meps", "meps", "Swimmer-v5", 1_000_000, []),
    ("meps-paper-step", "meps", "Swimmer-v5", 1_000_000, ["step_scale=paper"]),
    ("ars", "ars", "Swimmer-v5", 1_000_000, []),
    ("ves", "ves", "Swimmer-v5", 1_000_000, []),
    ("cmaes", "cmaes", "Swimmer-v5", 1_000_000, []),
]
SEED = 1
CURVE_FIELDS = [
    "label",
    "algo",
    "env",
    "iteration",
    "timesteps",
    "episodes",
    "eval_return",
    "train_return_mean",
    "train_return_max",
    "mu_norm",
]


def logdir(label: str, env: str) -> Path:
    return RUNS_DIR / f"{env}__{label}__{SEED}"


def command(label, algo, env, timesteps, overrides) -> list[str]:
    cmd = [
        str(Path(sys.executable).parent / "meps-dist"),
        "train",
        "--algo",
        algo,
        "--env",
        env,
        "--preset",
        "paper",
        "--seed",
        str(SEED),
        "--timesteps",
        str(timesteps),
        "--logdir",
        str(logdir(label, env)),
        "--overwrite",
        "--quiet",
    ]
    for item in overrides:
        cmd += ["--set", item]
    return cmd


def run_one(spec) -> tuple[str, int]:
    label, _, env, *_ = spec
    target = logdir(label, env)
    if (target / "policy_final.npz").exists():
        return f"{env} {label}: already finished", 0
    target.parent.mkdir(parents=True, exist_ok=True)
    with open(target.parent / f"{target.name}.log", "w") as log:
        rc = subprocess.call(command(*spec), stdout=log, stderr=subprocess.STDOUT)
    return f"{env} {label}: exit {rc}", rc


def machine() -> str:
    cpu = platform.processor() or platform.machine()
    try:
        for line in open("/proc/cpuinfo"):
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return f"{os.cpu_count()} cores, {cpu}, Python {platform.python_version()}"


def report(out: Path) -> None:
    out.mkdir(parents=True, exist_ok=True)
    rows, summary = [], []
    for label, algo, env, timesteps, overrides in RUNS:
        path = logdir(label, env) / "metrics.jsonl"
        if not path.exists():
            continue
        metrics = [json.loads(line) for line in open(path) if line.strip()]
        for m in metrics:
            rows.append({"label": label, "algo": algo, "env": env} | {k: m.get(k) for k in CURVE_FIELDS[3:]})
        evals = [m["eval_return"] for m in metrics if m.get("eval_return") is not None]
        last10 = evals[-10:]
        summary.append(
            {
                "env": env,
                "run": label,
                "overrides": " ".join(overrides) or "-",
                "iterations": metrics[-1]["iteration"],
                "timesteps": metrics[-1]["timesteps"],
                "episodes": metrics[-1]["episodes"],
                "final_eval": evals[-1],
                "last10_eval_mean": sum(last10) / len(last10),
                "best_eval": max(evals),
                "wall_time_s": metrics[-1]["wall_time_s"],
                "finished": (logdir(label, env) / "policy_final.npz").exists(),
            }
        )
    with open(out / "curves.csv", "w", newline="") as fh:
        writer = csv.DictWriter(fh, CURVE_FIELDS)
        writer.writeheader()
        for row in rows:
            writer.writerow({k: (f"{v:.6g}" if isinstance(v, float) else v) for k, v in row.items()})
    with open(out / "summary.csv", "w", newline="") as fh:
        writer = csv.DictWriter(fh, list(summary[0]))
        writer.writeheader()
        writer.writerows(summary)
    lines = [
        "| task | run | --set | iterations | env steps | episodes | final eval | mean eval, last 10 it. | best eval | "
        "wall time (s) |",
        "|---|---|---|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for s in summary:
        lines.append(
            f"| {s['env']} | {s['run']} | {s['overrides']} | {s['iterations']} | {s['timesteps']:,} | "
            f"{s['episodes']:,} "
            "| "
            f"{s['final_eval']:.1f} | {s['last10_eval_mean']:.1f} | {s['best_eval']:.1f} | {s['wall_time_s']:.0f}"
            + ("" if s["finished"] else " (unfinished)")
            + " |"
        )
    (out / "summary.md").write_text(
        f"Seed {SEED}, `--preset paper`, serial executor, one run per process, {machine()}.\n\n"
        + "\n".join(lines)
        + "\n"
    )
    plot(rows, out / "curves.png")


def plot(rows, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    envs = sorted({r["env"] for r in rows}, key=lambda e: [x[2] for x in RUNS].index(e))
    fig, axes = plt.subplots(1, len(envs), figsize=(6 * len(envs), 4), squeeze=False)
    for ax, env in zip(axes[0], envs):
        for label in dict.fromkeys(r["label"] for r in rows if r["env"] == env):
            pts = [
                (r["timesteps"], r["eval_return"])
                for r in rows
                if r["env"] == env and r["label"] == label and r["eval_return"] is not None
            ]
            ax.plot([p[0] for p in pts], [p[1] for p in pts], label=label, lw=1.2)
        ax.set_title(f"{env}, seed {SEED}, paper presets")
        ax.set_xlabel("environment steps (training + evaluation)")
        ax.set_ylabel("eval return (mean policy, no noise)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=80)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--jobs", type=int, default=2, help="runs at once (one core each)")
    parser.add_argument("--out", default=str(ROOT / "experiments" / "results" / "learning"))
    parser.add_argument("--report-only", action="store_true", help="only rebuild the CSV, table and plot")
    args = parser.parse_args()
    if not args.report_only:
        with ThreadPoolExecutor(args.jobs) as pool:
            for message, _ in pool.map(run_one, RUNS):
                print(message, flush=True)
    report(Path(args.out))
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
