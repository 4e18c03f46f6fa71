"""The held-out reproduction (experiments/specs/heldout/PROTOCOL.md): its data and its report.

    python experiments/reproduction/heldout.py export ROOT   # finished runs under ROOT -> results/heldout/data/
    python experiments/reproduction/heldout.py report        # results/heldout/data/ -> tables.json, claims.md, figures
    python experiments/reproduction/heldout.py todo SPEC     # --only globs of SPEC's runs not exported (a new machine)

`export` copies what each finished run of the four held-out specs decides with (its config.json,
its metrics rows and its final_eval.json) into one gzip-compressed JSON file per run, and checks
that the run is one the protocol admits: seeds 6-10, the pre-registration's commit with no local
change, the CPU type of the other runs. `report` computes every number of PROTOCOL.md's
statistics and verdicts from those files alone, writes them to tables.json (which
tests/test_heldout.py recomputes) and renders claims.md, summary.md and the figures from it.
"""

from __future__ import annotations

import argparse
import functools
import gzip
import json
import math
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np

from meps_dist_cli.intervals import (
    MIN_SEEDS,
    mean_and_iqm,
    performance_profile,
    probability_of_improvement,
    std_ratio,
    two_sample_interval,
)

HERE = Path(__file__).resolve().parents[1]  # experiments/
DATA = HERE / "results" / "heldout" / "data"
OUT = HERE / "results" / "heldout"
SPECS = {
    "heldout-fig2": "fig2",
    "heldout-ant10m": "ant10m",
    "heldout-fig3-alpha": "fig3-alpha",
    "heldout-fig3-v": "fig3-v",
}
SEEDS = (6, 7, 8, 9, 10)
EVAL_EVERY = 50_000
THRESHOLDS = {"Swimmer-v5": 325.0, "HalfCheetah-v5": 3430.0, "Hopper-v5": 3120.0, "Ant-v5": 3580.0}
FIG2_TASKS = tuple(THRESHOLDS)
FIG2_RUNS = ("meps", "ars", "ars-authors", "ves", "cmaes")
TAUS = np.round(np.arange(0.0, 1.5 + 1e-9, 0.025), 3)

# (experiment, task, group) -> (spec, the run name's label part): the groups the protocol compares.
# Fig. 3's preset values and its ARS are heldout-fig2's runs, included rather than run twice.
GROUPS: dict[tuple[str, str, str], tuple[str, str]] = {
    **{("fig2", task, label): ("heldout-fig2", label) for task in FIG2_TASKS for label in FIG2_RUNS},
    ("ant10m", "Ant-v5", "meps"): ("heldout-ant10m", "meps"),
    ("ant10m", "Ant-v5", "ars"): ("heldout-ant10m", "ars"),
    **{
        ("fig3-alpha", "HalfCheetah-v5", f"alpha={a}"): ("heldout-fig3-alpha", f"meps__alpha={a}")
        for a in ("0", "0.001", "1")
    },
    ("fig3-alpha", "HalfCheetah-v5", "alpha=0.1"): ("heldout-fig2", "meps"),
    ("fig3-alpha", "HalfCheetah-v5", "ars"): ("heldout-fig2", "ars"),
    **{
        ("fig3-v", "HalfCheetah-v5", f"v={v}"): ("heldout-fig3-v", f"meps__policy_std={v}")
        for v in ("0.001", "0.1", "1")
    },
    ("fig3-v", "HalfCheetah-v5", "v=0.01"): ("heldout-fig2", "meps"),
}


# --- export ---------------------------------------------------------------------------------
def run_record(logdir: Path, spec: str) -> dict[str, Any]:
    """What a finished run decides with, as one JSON-able record."""
    rows = [json.loads(line) for line in (logdir / "metrics.jsonl").read_text().splitlines() if line.strip()]
    return {
        "spec": spec,
        "name": logdir.name,
        "config": json.loads((logdir / "config.json").read_text()),
        "final_eval": json.loads((logdir / "final_eval.json").read_text()),
        "rows": rows,
    }


def admissible(record: dict[str, Any], commit: str | None, cpu: str | None) -> str | None:
    """Why the protocol does not admit this run (None where it does)."""
    config = record["config"]
    source = config.get("source") or {}
    run = config["run"]
    if run["seed"] not in SEEDS:
        return f"seed {run['seed']} is not one of {SEEDS}"
    if source.get("dirty") is not False:
        return "its code is not a clean checkout of a commit (source.dirty)"
    if commit is not None and source.get("commit") != commit:
        return f"it ran from commit {source.get('commit')}, the others from {commit}"
    signature = config.get("machine", {}).get("learner", {}).get("model")
    if cpu is not None and signature != cpu:
        return f"it ran on {signature!r}, the others on {cpu!r}"
    if (
        run["eval_every_steps"],
        run["eval_episodes"],
        run["eval_seeds"],
        run["final_eval_episodes"],
        run["budget_steps"],
    ) != (EVAL_EVERY, 10, "per_evaluation", 100, "training"):
        return "its evaluation settings are not the protocol's"
    if record["rows"][-1]["train_timesteps"] < run["timesteps"]:
        return "it did not finish its budget"
    return None


def write_record(record: dict[str, Any], out: Path) -> Path:
    """data/<spec>/<name>.json.gz, byte for byte the same for the same record (no time stamp)."""
    path = out / record["spec"] / f"{record['name']}.json.gz"
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "wb") as raw, gzip.GzipFile(fileobj=raw, mode="wb", mtime=0, filename="") as fh:
        fh.write(json.dumps(record, sort_keys=True).encode())
    return path


def export(root: Path, out: Path = DATA) -> list[str]:
    """Copy every finished, admissible run of the held-out specs under ROOT into OUT; lines to print."""
    existing = list(load_records(out))
    commit = existing[0]["config"]["source"]["commit"] if existing else None
    cpu = existing[0]["config"]["machine"]["learner"]["model"] if existing else None
    lines = []
    for spec in SPECS:
        for logdir in sorted((root / spec).glob("*")) if (root / spec).is_dir() else []:
            if not (logdir / "final_eval.json").is_file():
                continue
            record = run_record(logdir, spec)
            commit = commit or record["config"]["source"]["commit"]
            cpu = cpu or record["config"]["machine"]["learner"]["model"]
            why = admissible(record, commit, cpu)
            lines.append(
                f"{spec}/{logdir.name}: " + (f"not admitted: {why}" if why else str(write_record(record, out)))
            )
    return lines


def todo(spec_path: Path, data: Path = DATA) -> list[str]:
    """`meps-dist sweep SPEC` --only arguments for the spec's own runs that are not exported yet:
    on a machine without the run directories of the runs already exported, a sweep that is given
    them runs only what is left (a seed fixes a run, so a finished one would only repeat itself)."""
    from meps_dist_cli.sweep import load_spec

    spec = load_spec(spec_path)
    done = {(r["spec"], r["name"]) for r in load_records(data)}
    return [
        arg for run in spec.own_runs(Path(".")) if (spec.name, run.name) not in done for arg in ("--only", run.name)
    ]


def load_records(data: Path = DATA):
    for path in sorted(data.glob("*/*.json.gz")):
        with gzip.open(path, "rt") as fh:
            yield json.load(fh)


# --- what a run contributes -------------------------------------------------------------------
@dataclass(frozen=True)
class Run:
    spec: str
    name: str
    task: str
    seed: int
    budget: int
    final: float  # the 100-episode score of the final policy
    evals: tuple[tuple[int, float], ...]  # (training steps the scored mean's iteration starts at, 10-episode mean)

    @property
    def last10(self) -> float:
        return float(np.mean([r for _, r in self.evals[-10:]]))

    def instability(self) -> float:
        """The sample std of the evaluations of iterations starting at or past half the budget."""
        late = [r for start, r in self.evals if start >= self.budget / 2]
        return float(np.std(late, ddof=1)) if len(late) >= 2 else math.nan


def to_run(record: dict[str, Any]) -> Run:
    rows, start, evals = record["rows"], 0, []
    for row in rows:
        if row["eval_return"] is not None:
            evals.append((start, float(row["eval_return"])))
        start = row["train_timesteps"]
    run = record["config"]["run"]
    return Run(
        record["spec"],
        record["name"],
        run["env_id"],
        run["seed"],
        run["timesteps"],
        float(record["final_eval"]["eval_return"]),
        tuple(evals),
    )


def group_runs(runs: Sequence[Run]) -> dict[tuple[str, str, str], list[Run]]:
    """The protocol's groups, each its runs in seed order (only those exported)."""
    by_name = {(r.spec, r.name): r for r in runs}
    out = {}
    for key, (spec, label) in GROUPS.items():
        task = key[1]
        out[key] = [
            by_name[(spec, f"{task}__{label}__s{s}")] for s in SEEDS if (spec, f"{task}__{label}__s{s}") in by_name
        ]
    return out


# --- statistics and verdicts ----------------------------------------------------------------
def sample_std(x: np.ndarray) -> float:
    return float(np.std(x, ddof=1)) if len(x) >= 2 else math.nan


def group_row(key, runs: Sequence[Run]) -> dict[str, Any]:
    finals = np.array([r.final for r in runs])
    row = {
        "experiment": key[0],
        "task": key[1],
        "run": key[2],
        "seeds": [r.seed for r in runs],
        "n": len(runs),
        "finals": finals.tolist(),
        "last10": [r.last10 for r in runs],
    }
    if len(runs) >= MIN_SEEDS:
        row.update(mean_and_iqm(finals), std=sample_std(finals), last10_mean=float(np.mean(row["last10"])))
    return row


def verdict(lo: float, hi: float, ref: float, supported_above: bool) -> str:
    """PROTOCOL.md's rule: an interval entirely on the claimed side of `ref` supports the claim,
    one entirely on the other side refutes it."""
    if not (math.isfinite(lo) and math.isfinite(hi)):
        return "undecided (too few seeds)"
    above, below = lo > ref, hi < ref
    if above or below:
        return "supported" if above == supported_above else "refuted"
    return "undecided"


def similar_verdict(lo: float, hi: float) -> str:
    if not (math.isfinite(lo) and math.isfinite(hi)):
        return "undecided (too few seeds)"
    if lo > 0.5 or hi < 0.5:
        return "refuted"
    return "supported" if 0.25 <= lo and hi <= 0.75 else "undecided"


def comparison(
    claim: str,
    part: str,
    task: str,
    x: Sequence[float],
    y: Sequence[float],
    statistic: str,
    ref: float,
    supported_above: bool | None,
) -> dict[str, Any]:
    """One verdict row: statistic(x, y) with its interval and the rule's verdict
    (supported_above None: the similarity rule)."""
    functions: dict[str, Callable] = {
        "P(X > Y)": probability_of_improvement,
        "std(X) / std(Y)": functools.partial(std_ratio, ddof=1),
    }
    x, y = np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64)
    x, y = x[np.isfinite(x)], y[np.isfinite(y)]
    if len(x) >= MIN_SEEDS and len(y) >= MIN_SEEDS:
        point, lo, hi = two_sample_interval(x, y, functions[statistic])
    else:
        point, lo, hi = math.nan, math.nan, math.nan
    rule = similar_verdict(lo, hi) if supported_above is None else verdict(lo, hi, ref, supported_above)
    return {
        "claim": claim,
        "part": part,
        "task": task,
        "statistic": statistic,
        "seeds": f"{len(x)} v {len(y)}",
        "point": point,
        "lo": lo,
        "hi": hi,
        "verdict": rule,
    }


def claims(groups: dict[tuple[str, str, str], list[Run]]) -> list[dict[str, Any]]:
    """Every verdict of PROTOCOL.md's six claims, in its order."""

    def finals(experiment, task, label):
        return [r.final for r in groups[(experiment, task, label)]]

    rows = []
    for task in FIG2_TASKS:  # 1: the spread of MEPS's finals against ARS (both), VES
        for other in ("ars", "ars-authors", "ves"):
            rows.append(
                comparison(
                    "1",
                    f"MEPS more stable than {other}",
                    task,
                    finals("fig2", task, "meps"),
                    finals("fig2", task, other),
                    "std(X) / std(Y)",
                    1.0,
                    False,
                )
            )
    for task in ("HalfCheetah-v5", "Hopper-v5", "Ant-v5"):  # 2: MEPS outperforms
        for other in ("ars", "ars-authors", "ves", "cmaes"):
            rows.append(
                comparison(
                    "2",
                    f"MEPS above {other}",
                    task,
                    finals("fig2", task, "meps"),
                    finals("fig2", task, other),
                    "P(X > Y)",
                    0.5,
                    True,
                )
            )
    rows.append(
        comparison(
            "2",
            "MEPS above ars at 10M",
            "Ant-v5",
            finals("ant10m", "Ant-v5", "meps"),
            finals("ant10m", "Ant-v5", "ars"),
            "P(X > Y)",
            0.5,
            True,
        )
    )
    for task, above in (("Swimmer-v5", True), ("HalfCheetah-v5", False), ("Ant-v5", False)):  # 3: CMA-ES
        for other in ("meps", "ars", "ars-authors", "ves"):
            part = f"cmaes above {other}" if above else f"cmaes poor against {other}"
            rows.append(
                comparison(
                    "3", part, task, finals("fig2", task, "cmaes"), finals("fig2", task, other), "P(X > Y)", 0.5, above
                )
            )
    swimmer = [[r.instability() for r in groups[("fig2", "Swimmer-v5", label)]] for label in ("ars", "meps")]
    rows.append(
        comparison("4", "ars less stable after convergence than meps", "Swimmer-v5", *swimmer, "P(X > Y)", 0.5, True)
    )
    hc = "HalfCheetah-v5"
    rows += [  # 5: alpha
        comparison(
            "5",
            "alpha=1 below alpha=0.1",
            hc,
            finals("fig3-alpha", hc, "alpha=1"),
            finals("fig3-alpha", hc, "alpha=0.1"),
            "P(X > Y)",
            0.5,
            False,
        ),
        comparison(
            "5",
            "alpha=1 more spread than alpha=0.1",
            hc,
            finals("fig3-alpha", hc, "alpha=1"),
            finals("fig3-alpha", hc, "alpha=0.1"),
            "std(X) / std(Y)",
            1.0,
            True,
        ),
        comparison(
            "5",
            "alpha=0.001 similar to ars",
            hc,
            finals("fig3-alpha", hc, "alpha=0.001"),
            finals("fig3-alpha", hc, "ars"),
            "P(X > Y)",
            0.5,
            None,
        ),
        comparison(
            "5",
            "alpha=0 similar to ars",
            hc,
            finals("fig3-alpha", hc, "alpha=0"),
            finals("fig3-alpha", hc, "ars"),
            "P(X > Y)",
            0.5,
            None,
        ),
    ]
    for v in ("0.1", "1"):  # 6: v
        rows.append(
            comparison(
                "6",
                f"v={v} below v=0.01",
                hc,
                finals("fig3-v", hc, f"v={v}"),
                finals("fig3-v", hc, "v=0.01"),
                "P(X > Y)",
                0.5,
                False,
            )
        )
    rows.append(diverged(groups[("fig3-v", hc, "v=1")]))
    return rows


def diverged(runs: Sequence[Run]) -> dict[str, Any]:
    """Claim 6's 'diverged at v = 1': the mean over seeds of (final return - first evaluation)."""
    change = np.array([r.final - r.evals[0][1] for r in runs])
    if len(change) >= MIN_SEEDS:
        stats = mean_and_iqm(change)
        point, lo, hi = stats["mean"], stats["mean_lo"], stats["mean_hi"]
    else:
        point, lo, hi = math.nan, math.nan, math.nan
    return {
        "claim": "6",
        "part": "v=1 diverges (final below its first evaluation)",
        "task": "HalfCheetah-v5",
        "statistic": "mean(final - first evaluation)",
        "seeds": str(len(change)),
        "point": point,
        "lo": lo,
        "hi": hi,
        "verdict": verdict(lo, hi, 0.0, False),
    }


def profiles(groups) -> list[dict[str, Any]]:
    """The performance profile of each fig2 run over the four tasks (final / threshold > tau)."""
    out = []
    for label in FIG2_RUNS:
        by_task = {
            t: np.array([r.final for r in groups[("fig2", t, label)]]) / THRESHOLDS[t]
            for t in FIG2_TASKS
            if len(groups[("fig2", t, label)]) >= MIN_SEEDS
        }
        if by_task:
            profile, low, high = performance_profile(by_task, TAUS)
            out.append(
                {
                    "run": label,
                    "tasks": list(by_task),
                    "tau": TAUS.tolist(),
                    "profile": profile.tolist(),
                    "low": low.tolist(),
                    "high": high.tolist(),
                }
            )
    return out


def tables(records: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """Every number of the report, from the exported records alone."""
    groups = group_runs([to_run(r) for r in records])
    sources = sorted({(r["config"]["source"]["commit"], r["config"]["machine"]["learner"]["model"]) for r in records})
    return {
        "runs": len(records),
        "sources": [list(s) for s in sources],
        "groups": [group_row(key, runs) for key, runs in groups.items()],
        "claims": claims(groups),
        "profiles": profiles(groups),
    }


# --- the report's documents -------------------------------------------------------------------
def _f(value: Any, digits: int = 1) -> str:
    return "-" if value is None or (isinstance(value, float) and not math.isfinite(value)) else f"{value:,.{digits}f}"


def claims_markdown(table: dict[str, Any]) -> str:
    lines = [
        "| claim | part | task | statistic | seeds | point | 95% interval | verdict |",
        "|---|---|---|---|---|---:|---|---|",
    ]
    for c in table["claims"]:
        digits = 2 if c["statistic"] != "mean(final - first evaluation)" else 1
        lines.append(
            f"| {c['claim']} | {c['part']} | {c['task']} | {c['statistic']} | {c['seeds']} | {_f(c['point'], digits)} "
            f"| [{_f(c['lo'], digits)}, {_f(c['hi'], digits)}] | {c['verdict']} |"
        )
    return "\n".join(lines) + "\n"


def summary_markdown(table: dict[str, Any]) -> str:
    lines = [
        "| experiment | task | run | seeds | final mean [95%] | IQM [95%] | sample std | last-10 mean |",
        "|---|---|---|---|---|---|---:|---:|",
    ]
    for g in table["groups"]:
        if g["n"] < MIN_SEEDS:
            lines.append(f"| {g['experiment']} | {g['task']} | {g['run']} | {g['n']} | - | - | - | - |")
            continue
        lines.append(
            f"| {g['experiment']} | {g['task']} | {g['run']} | {g['n']} | {_f(g['mean'])} [{_f(g['mean_lo'])}, "
            f"{_f(g['mean_hi'])}] | {_f(g['iqm'])} [{_f(g['iqm_lo'])}, {_f(g['iqm_hi'])}] | {_f(g['std'])} "
            f"| {_f(g['last10_mean'])} |"
        )
    return "\n".join(lines) + "\n"


def curves_figure(groups, experiment: str, path: Path) -> Path | None:
    """Per task, each run's mean over seeds of its evaluations (interpolated onto the multiples of
    50,000 training steps), with a band of one sample std either side."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    keys = [k for k in groups if k[0] == experiment and len(groups[k]) >= 1]
    tasks = list(dict.fromkeys(k[1] for k in keys))
    if not tasks:
        return None
    fig, axes = plt.subplots(1, len(tasks), figsize=(4.2 * len(tasks), 3.4), squeeze=False)
    for ax, task in zip(axes[0], tasks):
        for key in [k for k in keys if k[1] == task]:
            runs = groups[key]
            grid = np.arange(0, runs[0].budget + 1, EVAL_EVERY)
            curves = np.array([np.interp(grid, [s for s, _ in r.evals], [v for _, v in r.evals]) for r in runs])
            mean = curves.mean(axis=0)
            std = curves.std(axis=0, ddof=1) if len(runs) > 1 else np.zeros_like(mean)
            ax.plot(grid, mean, label=f"{key[2]} ({len(runs)})")
            ax.fill_between(grid, mean - std, mean + std, alpha=0.15)
        ax.set_title(task, fontsize=10)
        ax.set_xlabel("training steps")
        ax.grid(alpha=0.3)
    axes[0][0].set_ylabel("evaluation return (10 episodes)")
    axes[0][-1].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


def report(data: Path = DATA, out: Path = OUT) -> list[Path]:
    records = list(load_records(data))
    if not records:
        raise SystemExit(
            f"no exported runs under {data}: run `python experiments/reproduction/heldout.py export ROOT` first"
        )
    table = tables(records)
    out.mkdir(parents=True, exist_ok=True)
    (out / "tables.json").write_text(json.dumps(table, indent=1, sort_keys=True) + "\n")
    (out / "claims.md").write_text(claims_markdown(table))
    (out / "summary.md").write_text(summary_markdown(table))
    groups = group_runs([to_run(r) for r in records])
    figures = [curves_figure(groups, name, out / f"{name}.png") for name in ("fig2", "ant10m", "fig3-alpha", "fig3-v")]
    return [out / "tables.json", out / "claims.md", out / "summary.md", *[f for f in figures if f]]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)
    exp = sub.add_parser("export", help="copy the finished held-out runs under ROOT into the results folder")
    exp.add_argument("root", type=Path, help="the sweeps' --root")
    exp.add_argument("--out", type=Path, default=DATA)
    rep = sub.add_parser("report", help="tables.json, claims.md, summary.md and the figures from the exported runs")
    rep.add_argument("--data", type=Path, default=DATA)
    rep.add_argument("-o", "--out", type=Path, default=OUT)
    left = sub.add_parser("todo", help="the --only arguments of a held-out spec's runs not exported yet")
    left.add_argument("spec", type=Path, help="e.g. experiments/specs/heldout/fig2.toml")
    left.add_argument("--data", type=Path, default=DATA)
    args = parser.parse_args(argv)
    if args.command == "todo":
        print(" ".join(todo(args.spec, args.data)))
    elif args.command == "export":
        for line in export(args.root, args.out):
            print(line)
    else:
        for path in report(args.data, args.out):
            print(path)
    return 0


if __name__ == "__main__":
    sys.exit(main())
