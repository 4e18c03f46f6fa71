"""The `meps-dist` command line: parses and dispatches. train (train.py), eval, plot, bench
(bench.py), sweep and tune (sweep/), report (report.py), presets."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Sequence

from meps_dist import __version__
from meps_dist.algorithms import ALGORITHMS
from meps_dist_cli import bench, report, sweep, train
from meps_dist.errors import MepsError


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="meps-dist",
        description="Evolution-strategies RL on MuJoCo: MEPS (maximum-entropy ES), ARS, vanilla ES and CMA-ES.",
    )
    parser.add_argument("--version", action="version", version=f"meps-dist {__version__}")
    sub = parser.add_subparsers(dest="command", required=True)
    train.add_parser(sub)
    evaluate = sub.add_parser(
        "eval",
        help="score a trained policy (and render a video)",
        description="Run the mean policy without noise for K episodes and print the return and episode lengths; "
        "--video renders the first episode offscreen (MUJOCO_GL=egl by default) to MP4, or GIF for a .gif path.",
    )
    evaluate.add_argument(
        "path",
        metavar="PATH",
        help="a policy .npz, or a run's logdir (policy_final.npz, else policy_last.npz, else its latest checkpoint)",
    )
    evaluate.add_argument(
        "--episodes",
        type=int,
        default=None,
        help="episodes (default: for a run's logdir or policy file, its final_eval_episodes, the "
        "episodes final_eval.json holds; else 10)",
    )
    evaluate.add_argument(
        "--seed",
        type=int,
        default=None,
        help="seed of the episodes' resets (default: the run's seed for a logdir, else 0)",
    )
    evaluate.add_argument("--env", default=None, metavar="ENV_ID", help="run on this task instead of the policy's own")
    evaluate.add_argument("--max-episode-steps", type=int, default=None, help="cut episodes at this length")
    evaluate.add_argument(
        "--video", default=None, metavar="OUT.mp4", help="render the first episode to this file (.mp4 or .gif)"
    )
    evaluate.add_argument("--width", type=int, default=320, help="video width (default 320)")
    evaluate.add_argument("--height", type=int, default=240, help="video height (default 240)")

    plot = sub.add_parser(
        "plot",
        help="learning curves of runs",
        description="Learning curves as in the paper's Fig. 2: one panel per task, runs grouped by algorithm, "
        "the mean over seeds with a band of one std, each seed smoothed with a right-aligned moving average.",
    )
    plot.add_argument("logdirs", nargs="+", metavar="LOGDIR", help="run directories, or directories holding runs")
    plot.add_argument("-o", "--out", required=True, metavar="FIG.png", help="output image")
    plot.add_argument("--x", choices=["episodes", "timesteps"], default="episodes", help="x axis (default episodes)")
    plot.add_argument(
        "--smooth", type=int, default=50, help="moving-average window in iterations (default 50; 1 for none)"
    )
    plot.add_argument(
        "--group-by",
        action="append",
        default=[],
        metavar="KEY",
        help="also split lines by a config key, e.g. algo.alpha (repeatable)",
    )
    plot.add_argument("--title", default=None)

    bench.add_parser(sub)
    sweep.add_parser(sub)
    sweep.add_tune_parser(sub)
    report.add_parser(sub)
    presets = sub.add_parser(
        "presets",
        help="list hyperparameter presets",
        description="List the hyperparameter presets by algorithm and task.",
    )
    presets.add_argument("--algo", choices=list(ALGORITHMS), default=None, help="only this algorithm")
    presets.add_argument(
        "--preset", default=None, metavar="NAME", help="only this preset, e.g. paper, paper-literal, authors"
    )
    return parser


def cmd_eval(args: argparse.Namespace) -> int:
    import numpy as np

    from meps_dist.engine.evaluation import evaluate_policy, load_policy

    for name in ("episodes", "max_episode_steps", "width", "height"):
        value = getattr(args, name)
        if value is not None and value < 1:
            raise MepsError(f"--{name.replace('_', '-')} must be >= 1, got {value}")
    policy = load_policy(args.path)
    # A run's logdir brings its own seed, time limit, action clipping, final_eval_episodes and evaluation seeds, so
    # that eval repeats the run's final evaluation.
    run_settings = policy.run_settings
    seed = args.seed if args.seed is not None else run_settings.get("seed", 0)
    max_steps = args.max_episode_steps or run_settings.get("max_episode_steps")
    episodes = args.episodes or run_settings.get("final_eval_episodes", 10)
    print(f"policy: {policy.source} ({policy.algo} on {policy.env_id}); episodes seeded from {seed}", flush=True)
    results = evaluate_policy(
        policy,
        episodes,
        seed,
        args.env,
        max_steps,
        Path(args.video) if args.video else None,
        args.width,
        args.height,
        clip_actions=run_settings.get("clip_actions", True),
        # another task than the policy's own does not take its run's task arguments
        env_kwargs=None if args.env not in (None, policy.env_id) else run_settings.get("env_kwargs"),
        iteration=run_settings.get("eval_iteration"),
    )
    returns = np.array([r for r, _ in results])
    lengths = np.array([n for _, n in results])
    print(
        f"episodes: {len(results)}  return: {returns.mean():.1f} +/- {returns.std():.1f} "
        f"(min {returns.min():.1f}, max {returns.max():.1f})  length: {lengths.mean():.0f} "
        f"(min {lengths.min()}, max {lengths.max()})"
    )
    if args.video:
        print(f"video: {args.video} ({lengths[0] + 1} frames, first episode)")
    return 0


def check_group_by(runs, keys: Sequence[str]) -> None:
    """Each --group-by key names a value in some run's config.json, or a MepsError lists those that do."""
    for key in keys:
        if all(run.value(key) is None for run in runs):
            known = sorted(
                {
                    f"{section}.{name}"
                    for run in runs
                    for section in ("algo", "run", "task")
                    for name, value in run.config.get(section, {}).items()
                    if not isinstance(value, (dict, list))
                }
            )
            raise MepsError(
                f"--group-by {key}: no run's config.json has it; keys are SECTION.NAME as config.json holds them, "
                f"e.g. {', '.join(k for k in known if k.startswith('algo.'))[:300]} (and run.*, task.*)"
            )


def cmd_plot(args: argparse.Namespace) -> int:
    from meps_dist_cli.plots import find_runs, plot_runs

    if args.smooth < 1:
        raise MepsError(f"--smooth must be >= 1, got {args.smooth}")
    runs = find_runs(args.logdirs)
    check_group_by(runs, args.group_by)
    out = plot_runs(runs, args.out, args.x, args.smooth, args.group_by, args.title)
    print(f"plotted {len(runs)} runs of {len({r.env_id for r in runs})} tasks: {out}")
    return 0


def cmd_presets(args: argparse.Namespace) -> int:
    from meps_dist.config.presets import PRESETS, list_presets

    if args.preset is not None and args.preset not in PRESETS:
        raise MepsError(f"unknown preset {args.preset!r}; available: {', '.join(sorted(PRESETS))}")
    blocks = [
        _preset_block(preset, algo, family, values, source)
        for preset, algo, family, values, source in list_presets()
        if not ((args.algo and algo != args.algo) or (args.preset and preset != args.preset))
    ]
    print("\n\n".join(blocks))
    return 0


def _preset_block(preset: str, algo: str, family: str, values: dict, source: str, width: int = 80) -> str:
    """One preset for one algorithm and task, for an 80-column terminal: a line naming them and
    the source (on lines of its own where it is long), then the values as --set takes them, wrapped."""
    import textwrap

    head = f"{preset} {algo} {family}"
    if source and len(head) + len(source) + 4 <= width:
        lines = [f"{head}  [{source}]"]
    else:
        lines = [head, *textwrap.wrap(f"[{source}]", width, initial_indent="    ", subsequent_indent="     ")]
    line = ""
    for item in (f"{k}={v}" for k, v in values.items()):
        if line and 4 + len(line) + 2 + len(item) > width:
            lines.append("    " + line)
            line = ""
        line += ("  " if line else "") + item
    if line:
        lines.append("    " + line)
    return "\n".join(lines)


COMMANDS = {
    "train": train.cmd_train,
    "eval": cmd_eval,
    "plot": cmd_plot,
    "bench": bench.cmd_bench,
    "sweep": sweep.cmd_sweep,
    "tune": sweep.cmd_tune,
    "report": report.cmd_report,
    "presets": cmd_presets,
}


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return COMMANDS[args.command](args)
    except MepsError as exc:
        print(f"meps-dist: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("meps-dist: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
