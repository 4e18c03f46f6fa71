"""Fig. 2 under the `paper` preset's entropy reading: MEPS from the entropy spec's report, the
baselines (and MEPS read literally) from fig2's, drawn from their curves.csv and tabulated from
their summary.csv, so no run directory is needed; and MEPS against each baseline with 95%
bootstrap intervals from their per_seed.csv (meps_dist_cli/intervals.py).

    python experiments/reproduction/fig2_default.py     (after `make report`)

writes experiments/results/entropy/fig2-default.png and fig2-default.md.
"""

from __future__ import annotations

import csv
from pathlib import Path

import matplotlib
import numpy as np

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

RESULTS = Path(__file__).resolve().parents[1] / "results"
TASKS = ["Swimmer-v5", "HalfCheetah-v5", "Hopper-v5", "Ant-v5"]
COLORS = {"ars": "tab:green", "ves": "tab:red", "cmaes": "tab:purple"}
DEFAULT = "entropy=eq19_scalar"  # the entropy spec's rows that `--preset paper` runs today
LITERAL = "meps-literal (fig2: eq19, no baseline, no shift)"


def _rows(path: Path) -> list[dict[str, str]]:
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def _label(run: str, task: str) -> str | None:
    if DEFAULT in run and run.startswith("meps-neutral"):
        return "meps (paper: eq19_scalar, length-neutral, ARS's shift)"
    if run == "meps":
        return LITERAL
    return run if run in ("ars", "ves", "cmaes") else None


def _fmt(value: str, digits: int = 1) -> str:
    return "-" if value in ("", None) else f"{float(value):,.{digits}f}"


def table(entropy: list[dict], fig2: list[dict]) -> str:
    lines = [
        "| task | run | seeds | final mean | final std | final min .. max | best | reached | median episodes to it |",
        "|---|---|---|---:|---:|---|---:|---|---:|",
    ]
    for task in TASKS:
        for source in (entropy, fig2):
            for r in source:
                label = _label(r["run"], task) if r["task"] == task else None
                if label is None:
                    continue
                lines.append(
                    f"| {task} | {label} | {r['seeds_finished']} / {r['seeds']} | {_fmt(r['final_mean'])} | "
                    f"{_fmt(r['final_std'])} | {_fmt(r['final_min'])} .. {_fmt(r['final_max'])} | {_fmt(r['best'])} | "
                    f"{r['seeds_reaching_threshold']}/{r['seeds_finished']} | "
                    f"{_fmt(r['median_episodes_to_threshold'], 0)} |"
                )
    return "\n".join(lines) + "\n"


def interval_table(entropy: list[dict], fig2: list[dict]) -> str:
    """Per task: each algorithm's mean and IQM with intervals; MEPS (paper) against each baseline."""
    from meps_dist_cli.intervals import mean_and_iqm, std_ratio, probability_of_improvement, two_sample_interval

    def finals(source, task):
        groups: dict[str, list[float]] = {}
        for r in source:
            label = _label(r["label"], task) if r["task"] == task and r["finished"] == "True" and r["final"] else None
            if label is not None:
                groups.setdefault(label, []).append(float(r["final"]))
        return {k: np.array(v) for k, v in groups.items()}

    f = lambda v, d=1: f"{v:,.{d}f}"  # noqa: E731
    lines = [
        "| task | run | seeds | mean [95% CI] | IQM [95% CI] | P(MEPS paper > it) [95% CI] | std ratio MEPS / it [95% "
        "CI] |",
        "|---|---|---:|---|---|---|---|",
    ]
    for task in TASKS:
        groups = {**finals(entropy, task), **finals(fig2, task)}
        meps = next((v for k, v in groups.items() if k.startswith("meps (paper")), None)
        for label, x in groups.items():
            m = mean_and_iqm(x)
            versus = "-", "-"
            if meps is not None and not label.startswith("meps (paper"):
                p = two_sample_interval(meps, x, probability_of_improvement)
                ratio = two_sample_interval(meps, x, std_ratio)
                versus = (
                    f"{f(p[0], 2)} [{f(p[1], 2)}, {f(p[2], 2)}]",
                    f"{f(ratio[0], 2)} [{f(ratio[1], 2)}, {f(ratio[2], 2)}]",
                )
            lines.append(
                f"| {task} | {label} | {len(x)} | {f(m['mean'])} [{f(m['mean_lo'])}, {f(m['mean_hi'])}] | "
                f"{f(m['iqm'])} [{f(m['iqm_lo'])}, {f(m['iqm_hi'])}] | {versus[0]} | {versus[1]} |"
            )
    return "\n".join(lines) + "\n"


def figure(entropy: list[dict], fig2: list[dict], out: Path) -> None:
    fig, axes = plt.subplots(1, 4, figsize=(18, 4.2))
    for ax, task in zip(axes, TASKS):
        ends = []
        for r_source in (entropy, fig2):
            groups: dict[str, list[dict]] = {}
            for r in r_source:
                label = _label(r["run"], task) if r["task"] == task else None
                if label is not None:
                    groups.setdefault(label, []).append(r)
            for label, points in groups.items():
                x = [float(p["episodes"]) for p in points]
                mean = [float(p["mean"]) for p in points]
                std = [float(p["std"]) for p in points]
                default = label.startswith("meps (paper")
                color = "tab:blue" if default else "tab:orange" if label == LITERAL else COLORS[label]
                ax.plot(x, mean, label=label, color=color, linewidth=2.2 if default else 1.2)
                ax.fill_between(
                    x, [m - s for m, s in zip(mean, std)], [m + s for m, s in zip(mean, std)], color=color, alpha=0.15
                )
                ends.append(x[-1])
        if ends and max(ends) > 8 * min(ends):
            ax.set_xscale("log")
        ax.set_title(task)
        ax.set_xlabel("episodes" + (" (log scale)" if ax.get_xscale() == "log" else ""))
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("eval return")
    handles, labels = axes[2].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=5, fontsize=9, frameon=False)
    fig.suptitle(
        "Fig. 2 with MEPS under the paper preset's entropy reading (results/entropy), the baselines of results/fig2: "
        "mean over 5 seeds, band = 1 std, moving average 50 it."
    )
    fig.tight_layout(rect=(0, 0.08, 1, 0.95))
    fig.savefig(out, dpi=110)
    plt.close(fig)


def main() -> None:
    entropy_dir, fig2_dir = RESULTS / "entropy", RESULTS / "fig2"
    table_md = table(_rows(entropy_dir / "summary.csv"), _rows(fig2_dir / "summary.csv"))
    (entropy_dir / "fig2-default.md").write_text(
        "# Fig. 2 with MEPS under the `paper` preset's entropy reading\n\n"
        "Written by `python experiments/reproduction/fig2_default.py` from results/entropy/summary.csv "
        "(MEPS under today's "
        "`paper` preset) and results/fig2/summary.csv (the baselines, and MEPS with Table II read literally). "
        "*final*: a seed's mean eval return over its last 10 iterations, then mean and std over seeds.\n\n"
        + table_md
        + "\n## With intervals\n\nThe same finals (finished seeds) with 95% bootstrap intervals (20,000 replications, "
        "meps_dist_cli/intervals.py): mean and IQM per run; P(MEPS paper > it), the chance that a seed of MEPS under "
        "the "
        "paper preset ends above a seed of the other (0.5: level); the ratio of their stds over seeds (below 1: MEPS "
        "steadier). MEPS's seeds ran on an Intel Xeon, fig2's on an AMD EPYC: two samples, not seed pairs.\n\n"
        + interval_table(_rows(entropy_dir / "per_seed.csv"), _rows(fig2_dir / "per_seed.csv"))
    )
    figure(_rows(entropy_dir / "curves.csv"), _rows(fig2_dir / "curves.csv"), entropy_dir / "fig2-default.png")
    print(f"wrote {entropy_dir / 'fig2-default.md'} and {entropy_dir / 'fig2-default.png'}")


if __name__ == "__main__":
    main()
