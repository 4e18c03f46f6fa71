"""Interval estimates for a spec's final returns (Agarwal et al. 2021, *Deep RL at the Edge of the
Statistical Precipice*), written by `meps-dist report` beside its summary.

Per task and run (over the seeds whose runs finished): the mean and the IQM (the mean of the
middle half, scipy's trim_mean at 25%) of the final return with 95% percentile-bootstrap
intervals over the seeds (within one task, Agarwal et al.'s stratified bootstrap is this one;
20,000 replications from numpy's Generator with a fixed seed, so a report is the same every
time). Per task, the spec's first run against each other run: the probability of improvement
P(X > Y) (a seed of the first beats a seed of the other; ties count half) and the ratio of the
seeds' std ("more stable" is a claim about spread), each with a 95% interval from resampling
each run's seeds independently. And a performance profile across tasks: the fraction of runs
whose final return, over the ARS paper's threshold for the task, exceeds tau, with a 95% band
from resampling the runs within each task.

NOTE: not through `rliable`, which the issue suggested: rliable 1.2.0 needs pandas < 3 and pulls
in arch, statsmodels, seaborn and six more packages, and with arch 7.2 its bootstraps do not
honour the random_state they are given (the same data and RandomState(0) gave a lower bound of
2,473.4 or 2,482.9 from one call to the next), so its reports would not repeat. What it would
do here is a few lines of numpy, tested against bootstraps by hand (tests/test_intervals.py).

With 5 seeds an interval is wide: a claim holds where the intervals say so, not where the means do.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Sequence

import numpy as np

REPS = 20_000
SEED = 0
CONFIDENCE = 0.95
# Fewer seeds than this get no interval: a bootstrap of 2 values is the 2 values (and a std of 0 half the time)
MIN_SEEDS = 3


def _finals(results) -> dict[tuple[str, str], np.ndarray]:
    """(task, label) -> the final returns of its finished seeds, in spec order."""
    out: dict[tuple[str, str], list[float]] = {}
    for r in results:
        if r.finished and r.final is not None:
            out.setdefault((r.run.env_id, r.label), []).append(r.final)
    return {key: np.array(values, dtype=np.float64) for key, values in out.items()}


def iqm(x: np.ndarray, axis: int = -1):
    """The interquartile mean along `axis`: the mean after cutting int(n / 4) values from each end
    (scipy.stats.trim_mean(x, 0.25)); a float for a 1-d `x`."""
    x = np.sort(np.asarray(x, dtype=np.float64), axis=axis)
    n = x.shape[axis]
    cut = int(0.25 * n)
    out = np.take(x, np.arange(cut, n - cut), axis=axis).mean(axis=axis)
    return float(out) if np.ndim(out) == 0 else out


TAILS = [100 * (1 - CONFIDENCE) / 2, 100 - 100 * (1 - CONFIDENCE) / 2]  # the percentiles of a 95% interval


def _percentiles(values: np.ndarray) -> tuple[float, float]:
    values = values[np.isfinite(values)]
    return tuple(float(v) for v in np.percentile(values, TAILS)) if len(values) else (np.nan, np.nan)


def mean_and_iqm(scores: np.ndarray, reps: int = REPS, seed: int = SEED) -> dict[str, float]:
    """The mean and the IQM of `scores` (one task's seeds) with 95% percentile-bootstrap intervals."""
    x = np.sort(np.asarray(scores, dtype=np.float64))  # the same interval whatever order the seeds come in
    samples = x[np.random.default_rng(seed).integers(0, len(x), size=(reps, len(x)))]
    mean_lo, mean_hi = _percentiles(samples.mean(axis=1))
    iqm_lo, iqm_hi = _percentiles(iqm(samples, axis=1))
    return {
        "mean": float(x.mean()),
        "mean_lo": mean_lo,
        "mean_hi": mean_hi,
        "iqm": iqm(x),
        "iqm_lo": iqm_lo,
        "iqm_hi": iqm_hi,
    }


def _scalar(value):
    return float(value) if np.ndim(value) == 0 else value


def probability_of_improvement(x, y):
    """P(X > Y) + P(X = Y) / 2 over all pairs of a seed of x and a seed of y (Mann-Whitney's U / (n m));
    along the last axis, so that a batch of resamples (one per row) is one call."""
    x, y = np.asarray(x, dtype=np.float64)[..., :, None], np.asarray(y, dtype=np.float64)[..., None, :]
    return _scalar(np.mean((x > y) + 0.5 * (x == y), axis=(-2, -1)))


def two_sample_interval(
    x: np.ndarray, y: np.ndarray, statistic, reps: int = REPS, seed: int = SEED
) -> tuple[float, float, float]:
    """(point, low, high): `statistic(x, y)` and its 95% percentile interval, x and y resampled
    independently; `statistic` reduces the last axis, and gets all the resamples in one call."""
    rng = np.random.default_rng(seed)
    x, y = np.sort(np.asarray(x, dtype=np.float64)), np.sort(np.asarray(y, dtype=np.float64))  # order-free, as above
    xs = x[rng.integers(0, len(x), size=(reps, len(x)))]
    ys = y[rng.integers(0, len(y), size=(reps, len(y)))]
    low, high = _percentiles(np.asarray(statistic(xs, ys), dtype=np.float64))
    return float(statistic(x, y)), low, high


def std_ratio(x, y, ddof: int = 0):
    """std(x) / std(y) along the last axis (NaN where std(y) is 0); ddof=1 for sample stds."""
    sx, sy = np.std(x, axis=-1, ddof=ddof), np.std(y, axis=-1, ddof=ddof)
    with np.errstate(divide="ignore", invalid="ignore"):
        return _scalar(np.where(sy > 0, sx / np.where(sy > 0, sy, 1.0), np.nan))


def interval_rows(results) -> list[dict[str, Any]]:
    """Per task and run with at least MIN_SEEDS finished seeds: n, mean and IQM with their intervals."""
    return [
        {"task": task, "run": label, "seeds": len(scores), **mean_and_iqm(scores)}
        for (task, label), scores in _finals(results).items()
        if len(scores) >= MIN_SEEDS
    ]


def comparison_rows(results) -> list[dict[str, Any]]:
    """Per task: the spec's first run with MIN_SEEDS+ seeds there against each other such run."""
    finals = {key: v for key, v in _finals(results).items() if len(v) >= MIN_SEEDS}
    rows = []
    for task in dict.fromkeys(task for task, _ in finals):
        labels = [label for t, label in finals if t == task]
        reference = labels[0]
        for other in labels[1:]:
            x, y = finals[(task, reference)], finals[(task, other)]
            p, p_lo, p_hi = two_sample_interval(x, y, probability_of_improvement)
            ratio, ratio_lo, ratio_hi = two_sample_interval(x, y, std_ratio)
            rows.append(
                {
                    "task": task,
                    "run": reference,
                    "against": other,
                    "seeds": f"{len(x)} v {len(y)}",
                    "p_improvement": p,
                    "p_lo": p_lo,
                    "p_hi": p_hi,
                    "std_ratio": ratio,
                    "std_ratio_lo": ratio_lo,
                    "std_ratio_hi": ratio_hi,
                }
            )
    return rows


def performance_profile(by_task: dict[str, np.ndarray], taus: np.ndarray, reps: int = 2000, seed: int = SEED):
    """(profile, low, high) over `taus`: the fraction of all runs (normalised scores, grouped by
    task) above each tau, and its 95% band from resampling the runs within each task."""
    pooled = np.concatenate(list(by_task.values()))
    profile = (pooled[:, None] > taus[None, :]).mean(axis=0)
    rng = np.random.default_rng(seed)
    boots = np.empty((reps, len(taus)))
    for k in range(reps):
        sample = np.concatenate([v[rng.integers(0, len(v), len(v))] for v in by_task.values()])
        boots[k] = (sample[:, None] > taus[None, :]).mean(axis=0)
    low, high = np.percentile(boots, TAILS, axis=0)
    return profile, low, high


def profile_plot(results, thresholds: dict[str, float | None], path: Path, title: str) -> Path | None:
    """The performance profile across tasks (final return / the task's threshold), one line per
    algorithm (the run label's first word), with 95% bands; None where no task has a threshold."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    by_algo: dict[str, dict[str, list[float]]] = {}
    for (task, label), scores in _finals(results).items():
        if thresholds.get(task):
            by_algo.setdefault(label.split()[0], {}).setdefault(task, []).extend(scores / thresholds[task])
    if not by_algo:
        return None
    taus = np.linspace(0.0, 1.5, 61)
    fig, ax = plt.subplots(figsize=(6.4, 4.0))
    for algo, by_task in by_algo.items():
        profile, low, high = performance_profile({t: np.array(v) for t, v in by_task.items()}, taus)
        ax.plot(taus, profile, label=f"{algo} ({sum(len(v) for v in by_task.values())} runs)")
        ax.fill_between(taus, low, high, alpha=0.2)
    ax.set_xlabel("final return / the ARS paper's threshold for the task (tau)")
    ax.set_ylabel("fraction of runs above tau")
    ax.set_title(title, fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def _f(value: float, digits: int = 1) -> str:
    return "-" if value is None or not np.isfinite(value) else f"{value:,.{digits}f}"


def markdown(spec_name: str, intervals: Sequence[dict], comparisons: Sequence[dict], command: str) -> str:
    lines = [
        f"# {spec_name}: interval estimates",
        "",
        f"Written by `{command}`: the final returns of summary.md (the mean eval return of a seed's last 10 "
        f"iterations, finished seeds only) with 95% bootstrap intervals ({REPS:,} replications, seed {SEED}; "
        f"meps_dist_cli/intervals.py says how). A difference is a finding where the intervals say so.",
        "",
        "| task | run | seeds | mean [95% CI] | IQM [95% CI] |",
        "|---|---|---:|---|---|",
    ]
    lines += [
        f"| {r['task']} | {r['run']} | {r['seeds']} | {_f(r['mean'])} [{_f(r['mean_lo'])}, {_f(r['mean_hi'])}] | "
        f"{_f(r['iqm'])} [{_f(r['iqm_lo'])}, {_f(r['iqm_hi'])}] |"
        for r in intervals
    ]
    if comparisons:
        lines += [
            "",
            "P(improvement): the chance that a seed of the first run ends above a seed of the other (0.5: "
            "level); std ratio: the first run's std over the seeds against the other's (below 1: steadier).",
            "",
            "| task | run | against | seeds | P(improvement) [95% CI] | std ratio [95% CI] |",
            "|---|---|---|---|---|---|",
        ]
        lines += [
            f"| {r['task']} | {r['run']} | {r['against']} | {r['seeds']} | {_f(r['p_improvement'], 2)} "
            f"[{_f(r['p_lo'], 2)}, {_f(r['p_hi'], 2)}] | {_f(r['std_ratio'], 2)} [{_f(r['std_ratio_lo'], 2)}, "
            f"{_f(r['std_ratio_hi'], 2)}] |"
            for r in comparisons
        ]
    return "\n".join(lines) + "\n"
