"""Learning curves as in the paper's Fig. 2: one panel per task, one line per algorithm (or
group), the mean over seeds with a band of one standard deviation, each seed's curve smoothed
with a right-aligned moving average over the last `smooth` iterations."""

from __future__ import annotations

import textwrap
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from meps_dist.engine.run_dir import CONFIG, METRICS, RunDir, read_metrics
from meps_dist.errors import LogdirError


@dataclass
class RunData:
    path: Path
    config: dict[str, Any]
    rows: list[dict[str, Any]] = field(repr=False)

    @property
    def env_id(self) -> str:
        return self.config["run"]["env_id"]

    @property
    def algo(self) -> str:
        return self.config["run"]["algo"]

    def value(self, dotted: str) -> Any:
        node: Any = self.config
        for part in dotted.split("."):
            node = node.get(part) if isinstance(node, dict) else None
        return node


def find_runs(paths: Sequence[str | Path]) -> list[RunData]:
    """Every run directory (config.json + metrics.jsonl with at least one row) at or under `paths`."""
    runs, seen = [], set()
    for root in map(Path, paths):
        if not root.exists():
            raise LogdirError(f"{str(root)!r} does not exist")
        candidates = [root] if (root / CONFIG).is_file() else sorted(p.parent for p in root.rglob(CONFIG))
        for run_path in candidates:
            if run_path.resolve() in seen or not (run_path / METRICS).is_file():
                continue
            seen.add(run_path.resolve())
            try:
                config = RunDir(run_path).read_config()
                rows = read_metrics(run_path)
            except (OSError, ValueError, LogdirError):
                continue
            if rows and isinstance(config, dict) and "run" in config:
                runs.append(RunData(run_path, config, rows))
    if not runs:
        raise LogdirError(
            f"no runs found under {', '.join(map(str, paths))}: a run directory holds config.json and a "
            f"metrics.jsonl with at least one iteration"
        )
    return runs


def trailing_mean(values: np.ndarray, window: int) -> np.ndarray:
    """y_s[i] = mean(y[i - window + 1 : i + 1]) (fewer points at the start)."""
    values = np.asarray(values, dtype=np.float64)
    if window <= 1 or values.size == 0:
        return values
    csum = np.cumsum(np.insert(values, 0, 0.0))
    idx = np.arange(1, values.size + 1)
    lo = np.maximum(0, idx - window)
    return (csum[idx] - csum[lo]) / (idx - lo)


def curve(run: RunData, x: str, smooth: int) -> tuple[np.ndarray, np.ndarray]:
    points = [(r[x], r["eval_return"]) for r in run.rows if r.get("eval_return") is not None]
    xs = np.array([p[0] for p in points], dtype=np.float64)
    return xs, trailing_mean(np.array([p[1] for p in points]), smooth)


def label_of(run: RunData, group_by: Sequence[str]) -> str:
    parts = [f"{key.split('.')[-1]}={run.value(key)}" for key in group_by if run.value(key) is not None]
    return " ".join([run.algo, *parts])


LOG_X_RATIO = 8  # a panel whose lines end this far apart on x gets a log x axis (MEPS on Ant: 10x ARS)


@dataclass
class MeanCurve:
    """What one line of a figure shows: the mean over runs of their smoothed eval curves, on a
    common x grid that ends where the shortest run ends, and the std across the runs."""

    task: str
    label: str
    x: np.ndarray
    mean: np.ndarray
    std: np.ndarray
    runs: int


def mean_curves(
    runs: Sequence[RunData], run_labels: Sequence[str], x: str = "episodes", smooth: int = 50, points: int = 200
) -> list[MeanCurve]:
    """Per task and label (each in order of first appearance), the runs' MeanCurve."""
    out = []
    for task in dict.fromkeys(r.env_id for r in runs):
        groups: dict[str, list[RunData]] = {}
        for run, name in zip(runs, run_labels):
            if run.env_id == task:
                groups.setdefault(name, []).append(run)
        for name, members in groups.items():
            curves = [(cx, cy) for cx, cy in (curve(r, x, smooth) for r in members) if cx.size]
            if not curves:
                continue
            end = min(cx[-1] for cx, _ in curves)
            grid = np.linspace(max(min(cx[0] for cx, _ in curves), 0), end, points) if len(curves) > 1 else curves[0][0]
            ys = np.array([np.interp(grid, cx, cy) for cx, cy in curves])
            out.append(MeanCurve(task, name, grid, ys.mean(axis=0), ys.std(axis=0), len(curves)))
    return out


def plot_runs(
    runs: Sequence[RunData],
    out: str | Path,
    x: str = "episodes",
    smooth: int = 50,
    group_by: Sequence[str] = (),
    title: str | None = None,
    labels: Sequence[str] | None = None,
) -> Path:
    """One panel per task, one line per label: the mean over the runs with a band of one std.
    Labels are the algorithm and group_by values, panels and legends sorted; or `labels`, one per
    run, and then panels and legends in the runs' order."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    tasks = list(dict.fromkeys(r.env_id for r in runs)) if labels is not None else sorted({r.env_id for r in runs})
    run_labels = list(labels) if labels is not None else [label_of(r, group_by) for r in runs]
    names = list(dict.fromkeys(run_labels)) if labels is not None else sorted(set(run_labels))  # the legend's order
    palette = plt.get_cmap("tab10" if len(names) <= 10 else "tab20")
    colors = {name: palette(i % palette.N) for i, name in enumerate(names)}  # one colour per label on every panel
    width = max(7.0, 5.2 * len(tasks))
    fig, axes = plt.subplots(1, len(tasks), figsize=(width, 3.8 + 0.3 * bool(title)), squeeze=False)
    lines = mean_curves(runs, run_labels, x, smooth)
    for ax, task in zip(axes[0], tasks):
        panel = sorted((c for c in lines if c.task == task), key=lambda c: names.index(c.label))
        for line in panel:
            color = colors[line.label]
            ax.plot(
                line.x,
                line.mean,
                lw=1.4,
                color=color,
                label=f"{line.label} ({line.runs} seed{'s' if line.runs > 1 else ''})",
            )
            if line.runs > 1:
                ax.fill_between(line.x, line.mean - line.std, line.mean + line.std, color=color, alpha=0.2, lw=0)
        ends = [float(c.x[-1]) for c in panel if c.x.size and c.x[-1] > 0]
        # NOTE: runs of one budget can differ 100-fold in episodes (MEPS learns to fall on Hopper: 7
        # steps an episode); on a linear axis the others would be squeezed against the left edge
        log_x = len(ends) > 1 and max(ends) > LOG_X_RATIO * min(ends)
        if log_x:
            ax.set_xscale("log")
        ax.set_title(task)
        ax.set_xlabel(("episodes" if x == "episodes" else "environment steps") + (" (log scale)" if log_x else ""))
        ax.set_ylabel(f"eval return (moving average, {smooth} it.)" if smooth > 1 else "eval return")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    if title:
        fig.suptitle(textwrap.fill(title, int(width * 11)), fontsize=11)  # about 11 characters an inch
    fig.tight_layout()
    out = Path(out)
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(out, dpi=90)
    except (OSError, ValueError) as exc:
        raise LogdirError(f"cannot write the figure {str(out)!r}: {exc}") from None
    finally:
        plt.close(fig)
    return out
