"""The `meps-dist` command line: train, eval, plot, bench, sweep, report, presets."""

from __future__ import annotations

import argparse
import os
import signal
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

from meps_dist.algorithms import ALGORITHMS
from meps_dist.config import (
    ALIASES,
    RESUME_SETTABLE,
    RUN_SETTABLE,
    RunConfig,
    coerce,
    env_kwargs_from_json,
    field_docs,
    parse_overrides,
    saved_config,
)
from meps_dist.errors import MepsError

EPILOG_TRAIN = """\
examples:
  meps-dist train --algo meps --env HalfCheetah-v5 --preset paper --timesteps 1000000
  meps-dist train --algo ars --env Swimmer-v5 --preset paper --iterations 200 --seed 3
  meps-dist train --algo meps --env Hopper-v5 --set alpha=0 --set v=0.02 --set step_scale=paper

--set keys (paper symbols N, b, M, v, nu are accepted as aliases):
"""


def _keys_help() -> str:
    lines = []
    for algo, (config_cls, _) in ALGORITHMS.items():
        lines.append(f"  {algo}:")
        for name, (default, doc) in field_docs(config_cls).items():
            lines.append(f"    {name} (default {default!r}): {doc}")
    lines.append("  any algorithm:")
    run_docs = field_docs(RunConfig)
    for name in RUN_SETTABLE:
        default, doc = run_docs[name]
        lines.append(f"    {name} (default {default!r}): {doc}")
    lines.append("    env.KEY (default: the task's own): a keyword argument of the task's gymnasium.make, e.g.\n"
                 "      env.include_cfrc_ext_in_observation=false for Ant-v5, env.healthy_z_range=[0.8,inf];\n"
                 "      the fast MuJoCo path honours those it reproduces, the rest step through gymnasium")
    lines.append("  aliases: " + ", ".join(f"{k}={v}" for k, v in ALIASES.items()))
    return "\n".join(lines)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="meps-dist",
        description="Evolution-strategies RL on MuJoCo: MEPS (maximum-entropy ES), ARS, vanilla ES and CMA-ES.",
    )
    sub = parser.add_subparsers(dest="command", required=True)

    train = sub.add_parser(
        "train",
        help="train a linear policy",
        description="Train a static linear policy on a gymnasium task and write config.json, "
        "metrics.jsonl and policy_final.npz into the logdir.",
        epilog=EPILOG_TRAIN + _keys_help(),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    train.add_argument("--algo", choices=list(ALGORITHMS), help="algorithm (required unless --resume)")
    train.add_argument("--env", metavar="ENV_ID", help="gymnasium task id with continuous actions, e.g. HalfCheetah-v5 (required unless --resume)")
    train.add_argument("--resume", metavar="LOGDIR", default=None, help="continue the run in LOGDIR from its latest checkpoint (give a larger --iterations/--timesteps to extend it)")
    train.add_argument("--preset", default=None, metavar="NAME", help="hyperparameter preset, e.g. 'paper' (see `meps-dist presets`); default: documented defaults")
    train.add_argument("--seed", type=int, default=None, help="run seed (default 1); fixes the whole run")
    budget = train.add_argument_group("budget (default: --timesteps 1000000)")
    budget.add_argument("--iterations", type=int, default=None, metavar="K", help="stop after K iterations")
    budget.add_argument("--timesteps", type=int, default=None, metavar="T", help="stop once T environment steps are done (evaluation included)")
    train.add_argument("--logdir", default=None, metavar="DIR", help="where results go (default runs/{env}__{algo}__{seed}__{time})")
    train.add_argument("--overwrite", action="store_true", help="replace a run already in --logdir")
    train.add_argument("--executor", default="serial", choices=["serial", "ray"], help="where rollouts run (default serial)")
    train.add_argument("--workers", type=int, default=1, help="rollout workers for the Ray executor, one CPU each (default 1)")
    train.add_argument("--ray-address", default=None, metavar="HOST:PORT", help="Ray cluster to join (default: RAY_ADDRESS, as set by `ray job submit`; else a local cluster of --workers CPUs)")
    train.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE", help="override one config value; repeatable (keys below)")
    train.add_argument("--env-kwargs", default=None, metavar="JSON", help="the task's keyword arguments as a JSON object, e.g. "
                       "'{\"include_cfrc_ext_in_observation\": false}' (the same as --set env.KEY=VALUE for each)")
    train.add_argument("--quiet", action="store_true", help="print nothing but errors and the results path")

    evaluate = sub.add_parser(
        "eval", help="score a trained policy (and render a video)",
        description="Run the mean policy without noise for K episodes and print the return and episode lengths; "
        "--video renders the first episode offscreen (MUJOCO_GL=egl by default) to MP4, or GIF for a .gif path.",
    )
    evaluate.add_argument("path", metavar="PATH", help="a policy .npz, or a run's logdir (policy_final.npz, else policy_last.npz, else its latest checkpoint)")
    evaluate.add_argument("--episodes", type=int, default=10, help="episodes (default 10)")
    evaluate.add_argument("--seed", type=int, default=None, help="seed of the episodes' resets (default: the run's seed for a logdir, else 0)")
    evaluate.add_argument("--env", default=None, metavar="ENV_ID", help="run on this task instead of the policy's own")
    evaluate.add_argument("--max-episode-steps", type=int, default=None, help="cut episodes at this length")
    evaluate.add_argument("--video", default=None, metavar="OUT.mp4", help="render the first episode to this file (.mp4 or .gif)")
    evaluate.add_argument("--width", type=int, default=320, help="video width (default 320)")
    evaluate.add_argument("--height", type=int, default=240, help="video height (default 240)")

    plot = sub.add_parser(
        "plot", help="learning curves of runs",
        description="Learning curves as in the paper's Fig. 2: one panel per task, runs grouped by algorithm, "
        "the mean over seeds with a band of one std, each seed smoothed with a right-aligned moving average.",
    )
    plot.add_argument("logdirs", nargs="+", metavar="LOGDIR", help="run directories, or directories holding runs")
    plot.add_argument("-o", "--out", required=True, metavar="FIG.png", help="output image")
    plot.add_argument("--x", choices=["episodes", "timesteps"], default="episodes", help="x axis (default episodes)")
    plot.add_argument("--smooth", type=int, default=50, help="moving-average window in iterations (default 50; 1 for none)")
    plot.add_argument("--group-by", action="append", default=[], metavar="KEY", help="also split lines by a config key, e.g. algo.alpha (repeatable)")
    plot.add_argument("--title", default=None)

    bench = sub.add_parser(
        "bench", help="trainer env-steps/s against the raw MuJoCo ceiling",
        description="On the same Ray worker processes: the raw simulator rate (mj_step with the task's frame_skip, "
        "every worker at once, before and after) and a real training run of K iterations with the paper preset, "
        "evaluation included; prints both rates, their ratio, the workers' idle fraction, the learner's share and "
        "the share of worker time inside mj_step, and writes them to a JSON file.",
    )
    bench.add_argument("--task", action="append", default=[], metavar="ENV_ID", help="MuJoCo task (repeatable; default HalfCheetah-v5)")
    bench.add_argument("--algo", choices=list(ALGORITHMS), default="meps", help="algorithm (default meps)")
    bench.add_argument("--workers", default="2", metavar="W[,W...]", help="worker counts, comma-separated; with several, "
                       "the speedup is against the first (default 2; e.g. 1,2)")
    bench.add_argument("--iterations", type=int, default=20, metavar="K", help="training iterations per row (default 20)")
    bench.add_argument("--seconds", type=float, default=5.0, help="seconds of each ceiling probe (default 5)")
    bench.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE", help="config override for the training run (repeatable)")
    bench.add_argument("--json", default="bench.json", metavar="OUT.json", help="where the results go (default bench.json)")

    sweep = sub.add_parser(
        "sweep", help="run every run of an experiment spec on a Ray cluster",
        description="Run every (task, algorithm, override, seed) of an experiment spec (experiments/specs/*.toml) as "
        "`meps-dist train` runs on one Ray cluster (RAY_ADDRESS or --ray-address, else a local one), as many at once as "
        "its CPUs allow, each into ROOT/SPEC/RUN. Rerunning resumes: finished runs are skipped, interrupted ones "
        "continue from their checkpoint.",
    )
    sweep.add_argument("spec", metavar="SPEC", help="an experiment spec, e.g. experiments/specs/fig2.toml")
    sweep.add_argument("--only", action="append", default=[], metavar="PATTERN", help="only runs whose name matches this glob, e.g. 'Swimmer-v5__*' (repeatable)")
    sweep.add_argument("--max-concurrent", type=int, default=None, metavar="K", help="runs at a time (default: the cluster's CPUs / --workers-per-run)")
    sweep.add_argument("--workers-per-run", type=int, default=1, metavar="W", help="Ray workers of each run (default 1)")
    sweep.add_argument("--root", default="experiments/runs", metavar="DIR", help="where run directories go (default experiments/runs)")
    sweep.add_argument("--ray-address", default=None, metavar="HOST:PORT", help="the cluster to use (default RAY_ADDRESS, else a local cluster)")
    sweep.add_argument("--dry-run", action="store_true", help="list the runs, their state and their commands; run nothing")

    report = sub.add_parser(
        "report", help="figures and tables of an experiment spec's runs",
        description="From the runs' logs: the Fig. 2/3-style plot, per_seed.csv, and summary.csv/.md per task and "
        "algorithm (final return mean and std over seeds, best, episodes to the ARS paper's thresholds).",
    )
    report.add_argument("spec", metavar="SPEC", help="an experiment spec")
    report.add_argument("-o", "--out", required=True, metavar="DIR", help="output directory")
    report.add_argument("--root", default="experiments/runs", metavar="DIR", help="where the run directories are (default experiments/runs)")

    presets = sub.add_parser("presets", help="list hyperparameter presets", description="List the hyperparameter presets by algorithm and task.")
    presets.add_argument("--algo", choices=list(ALGORITHMS), default=None, help="only this algorithm")
    return parser


@dataclass
class _Session:
    """A run about to start or continue."""

    run: RunConfig
    algo_config: object
    task: object
    run_dir: object
    config: dict
    state: dict | None = None  # the checkpoint a resumed run continues from


def _env_kwargs_overrides(text: str | None) -> list[str]:
    """--env-kwargs JSON as --set env.KEY=VALUE pairs."""
    import json

    if text is None:
        return []
    try:
        kwargs = json.loads(text)
    except ValueError as exc:
        raise MepsError(f"--env-kwargs takes a JSON object, e.g. '{{\"healthy_reward\": 2.0}}'; got {text!r} ({exc})") from None
    if not isinstance(kwargs, dict):
        raise MepsError(f"--env-kwargs takes a JSON object of keyword arguments, got {text!r}")
    return [f"env.{key}={json.dumps(value)}" for key, value in kwargs.items()]


def _new_session(args) -> _Session:
    from meps_dist.core.envs import task_info
    from meps_dist.engine.configure import build_configs, resolved_config
    from meps_dist.engine.run_dir import RunDir, default_logdir

    if not args.algo or not args.env:
        raise MepsError("train needs --algo and --env (or --resume LOGDIR to continue a run)")
    run, algo_config = build_configs(
        args.algo, args.env, args.preset, _env_kwargs_overrides(args.env_kwargs) + args.overrides,
        seed=args.seed if args.seed is not None else 1,
        iterations=args.iterations, timesteps=args.timesteps,
        executor=args.executor, workers=args.workers, ray_address=args.ray_address,
    )
    task = task_info(run.env_id, run.max_episode_steps, run.env_kwargs)
    logdir = Path(args.logdir) if args.logdir else default_logdir(run.env_id, run.algo, run.seed)
    run_dir = RunDir.prepare(logdir, overwrite=args.overwrite)
    config = resolved_config(run, algo_config, task)
    config["command"] = ["meps-dist", *sys.argv[1:]]
    return _Session(run, algo_config, task, run_dir, config)


def _resume_session(args) -> _Session:
    from meps_dist.core.envs import task_info
    from meps_dist.engine.checkpoint import load_latest_checkpoint
    from meps_dist.engine.configure import run_json
    from meps_dist.engine.run_dir import POLICY_FINAL, RunDir

    overrides = parse_overrides(args.overrides)
    if (args.preset or args.seed is not None or args.logdir or args.overwrite or args.env_kwargs is not None
            or set(overrides) - set(RESUME_SETTABLE)):
        raise MepsError(
            "--resume continues a run as it was configured: only --iterations/--timesteps, --executor, --workers, "
            f"--ray-address, --quiet and --set {'/'.join(RESUME_SETTABLE)} may be given with it"
        )
    run_dir = RunDir.open_existing(args.resume)
    config = run_dir.read_config()
    run_fields = dict(config["run"])
    if (args.algo and args.algo != run_fields["algo"]) or (args.env and args.env != run_fields["env_id"]):
        raise MepsError(
            f"{str(run_dir.path)!r} is a {run_fields['algo']} run on {run_fields['env_id']}, not "
            f"{args.algo or run_fields['algo']} on {args.env or run_fields['env_id']}; drop --algo/--env or choose another run"
        )
    state, path, skipped = load_latest_checkpoint(run_dir.path)
    if (state["algo"], state["env_id"]) != (run_fields["algo"], run_fields["env_id"]):
        raise MepsError(f"checkpoint {path.name} is of a {state['algo']} run on {state['env_id']}, but config.json is "
                        f"{run_fields['algo']} on {run_fields['env_id']}; the run directory is inconsistent")
    if args.iterations is not None or args.timesteps is not None:
        run_fields.update(iterations=args.iterations, timesteps=args.timesteps)
    run_fields.update(executor=args.executor, workers=args.workers, ray_address=args.ray_address)
    run_fields.update({key: coerce(RunConfig, key, text) for key, text in overrides.items()})
    run_fields["env_kwargs"] = env_kwargs_from_json(run_fields.get("env_kwargs"))
    try:
        run = RunConfig(**run_fields)
        algo_config = saved_config(ALGORITHMS[run.algo][0], config["algo"])
    except TypeError as exc:
        raise MepsError(f"config.json in {str(run_dir.path)!r} does not match this version of meps-dist ({exc})") from None
    # (a ConfigError from RunConfig names a bad value in config.json or --set)
    counters = state["counters"]
    if run.budget_spent(counters["iteration"], counters["timesteps"]):
        what = "finished" if (run_dir.path / POLICY_FINAL).exists() else "at its budget"
        raise MepsError(
            f"the run in {str(run_dir.path)!r} is {what} (iteration {counters['iteration']}, {counters['timesteps']:,} steps); "
            f"pass a larger --iterations or --timesteps to continue it"
        )
    task = task_info(run.env_id, run.max_episode_steps, run.env_kwargs)
    config["run"] = run_json(run)
    for note in skipped:
        print(f"meps-dist: skipped a checkpoint that does not load: {note}", file=sys.stderr)
    print(f"meps-dist: resuming {run_dir.path} from {path.name} (iteration {counters['iteration']}, "
          f"{counters['timesteps']:,} steps)", flush=True)
    return _Session(run, algo_config, task, run_dir, config, state)


def cmd_train(args: argparse.Namespace) -> int:
    # Everything a user can get wrong is checked here, before any rollout.
    session = _resume_session(args) if args.resume else _new_session(args)
    session.run_dir.lock()  # one writer at a time, taken before anything is cleared or written
    try:
        return _train(args, session)
    finally:
        session.run_dir.unlock()


def _train(args: argparse.Namespace, session: _Session) -> int:
    from meps_dist.core.noise import NoiseTable
    from meps_dist.engine.checkpoint import restore, save_checkpoint
    from meps_dist.engine.executor import WorkerSpec
    from meps_dist.engine.learner import Learner
    from meps_dist.engine.run_dir import POLICY_FINAL, POLICY_LAST
    from meps_dist.observe.progress import Progress
    from meps_dist.observe.tensorboard import TensorBoardWriter

    run, run_dir, state = session.run, session.run_dir, session.state
    start = state["counters"] if state else {"iteration": 0, "timesteps": 0}
    progress = Progress(run.iterations, run.timesteps, quiet=args.quiet,
                        start_iteration=start["iteration"], start_timesteps=start["timesteps"])

    table = NoiseTable(run.noise_seed, run.noise_table_size)
    spec = WorkerSpec(run.env_id, run.noise_seed, run.noise_table_size, run.max_episode_steps, run.rollout_backend,
                      run.env_kwargs)
    progress.message(spec.backend_note() if run.rollout_backend == "auto" else
                     "meps-dist: rollouts step through gymnasium (rollout_backend=gymnasium)")
    executor = _make_executor(run, spec, table, progress.message)  # a cluster that cannot be reached fails here
    learner = Learner(run, session.algo_config, session.task, executor, table)
    if state:
        restore(learner, state)
        run_dir.truncate_metrics(learner.counters.iteration)
        run_dir.write_final_eval(None)  # an extended run is not finished until it ends again
    else:
        run_dir.clear()  # --overwrite: the old run goes only now that the new one can start
    run_dir.write_config(session.config)
    tensorboard = TensorBoardWriter(run_dir.path, purge_step=start["timesteps"] + 1 if state else None)
    if not state:
        tensorboard.config(session.config)
    progress.message(f"meps-dist: {run.algo} on {run.env_id}, seed {run.seed}, preset {run.preset or 'none'}; "
                     f"logdir {run_dir.path} (tensorboard --logdir {run_dir.path})")

    def checkpoint():
        save_checkpoint(run_dir.path, learner, session.config, run.keep_checkpoints)

    def on_metrics(row):
        run_dir.append_metrics(row)
        tensorboard.scalars(row, row["timesteps"])
        progress.update(row)
        if row["iteration"] % run.checkpoint_every == 0:
            checkpoint()

    stop_signal = []

    def on_signal(signum, _frame):
        if stop_signal:  # a second signal: stop now; the last checkpoint stands
            raise KeyboardInterrupt
        stop_signal.append(signum)
        progress.message(f"meps-dist: {signal.Signals(signum).name}: finishing the current iteration, then checkpointing "
                         f"(again to stop at once)")

    previous = {sig: signal.signal(sig, on_signal) for sig in (signal.SIGINT, signal.SIGTERM)}
    t0 = time.perf_counter()

    def save_policy(name):
        obs_mean, obs_std = learner.normaliser()
        run_dir.save_policy(name, learner.strategy.mean, obs_mean, obs_std, run.env_id, run.algo)

    final = None
    try:
        with executor:
            try:
                learner.train(on_metrics, should_stop=lambda: bool(stop_signal))
                if learner.done():
                    final = _final_evaluation(learner, progress.message, run_dir.path)
            except BaseException:
                # Learner.step undoes an iteration that raised: the learner holds the last whole one
                checkpoint()
                save_policy(POLICY_LAST)
                progress.message(f"meps-dist: the run stopped after iteration {learner.counters.iteration}; metrics, "
                                 f"checkpoint and {POLICY_LAST} are in {run_dir.path}")
                raise
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
        tensorboard.close()
        run_dir.close()
        progress.close()

    checkpoint()
    c = learner.counters
    if stop_signal and not learner.done():  # a signal during the last iteration still finishes the run
        save_policy(POLICY_LAST)
        name = signal.Signals(stop_signal[0]).name
        print(f"meps-dist: stopped by {name} after iteration {c.iteration} ({c.timesteps:,} steps); "
              f"continue with: meps-dist train --resume {run_dir.path}", file=sys.stderr)
        return 128 + stop_signal[0]
    save_policy(POLICY_FINAL)
    run_dir.write_final_eval(final)
    (run_dir.path / POLICY_LAST).unlink(missing_ok=True)
    scored = f"; final mean: eval return {final['eval_return']:.1f}" if final else ""
    progress.message(f"done: {c.iteration} iterations, {c.timesteps:,} steps, {c.episodes:,} episodes in "
                     f"{time.perf_counter() - t0:.0f} s{scored}")
    print(f"results: {run_dir.path}", flush=True)
    return 0


def _final_evaluation(learner, say, path) -> dict | None:
    """The final mean's evaluation; a failure of it is reported, and the run still ends finished."""
    try:
        return learner.final_evaluation()
    except MepsError as exc:
        say(f"meps-dist: the final evaluation failed ({exc}); the run is finished and saved: "
            f"score its policy with `meps-dist eval {path}`")
        return None


def _make_executor(run, spec, table, say):
    from meps_dist.engine.executor import SerialExecutor

    if run.executor == "serial":
        return SerialExecutor(spec, table)
    if not (run.ray_address or os.environ.get("RAY_ADDRESS")):
        # NOTE: a local cluster stays on 127.0.0.1 (DESIGN.md); Ray reads this when it is imported
        os.environ.setdefault("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0")
    from workers.ray_executor import RayExecutor

    executor = RayExecutor(spec, run.workers, run.ray_address, run.worker_timeout_s, log=say)
    say(f"meps-dist: {executor.workers} Ray workers: " + "; ".join(w["name"] for w in executor.worker_info()))
    return executor


def cmd_eval(args: argparse.Namespace) -> int:
    import numpy as np

    from meps_dist.engine.evaluation import evaluate_policy, load_policy

    for name in ("episodes", "max_episode_steps", "width", "height"):
        value = getattr(args, name)
        if value is not None and value < 1:
            raise MepsError(f"--{name.replace('_', '-')} must be >= 1, got {value}")
    policy = load_policy(args.path)
    # A run's logdir brings its own seed, time limit and action clipping, so that eval repeats the run's evaluation.
    run_settings = policy.run_settings
    seed = args.seed if args.seed is not None else run_settings.get("seed", 0)
    max_steps = args.max_episode_steps or run_settings.get("max_episode_steps")
    print(f"policy: {policy.source} ({policy.algo} on {policy.env_id}); episodes seeded from {seed}", flush=True)
    results = evaluate_policy(policy, args.episodes, seed, args.env, max_steps,
                              Path(args.video) if args.video else None, args.width, args.height,
                              clip_actions=run_settings.get("clip_actions", True),
                              # another task than the policy's own does not take its run's task arguments
                              env_kwargs=None if args.env not in (None, policy.env_id) else run_settings.get("env_kwargs"))
    returns = np.array([r for r, _ in results])
    lengths = np.array([n for _, n in results])
    print(f"episodes: {len(results)}  return: {returns.mean():.1f} +/- {returns.std():.1f} "
          f"(min {returns.min():.1f}, max {returns.max():.1f})  length: {lengths.mean():.0f} "
          f"(min {lengths.min()}, max {lengths.max()})")
    if args.video:
        print(f"video: {args.video} ({lengths[0] + 1} frames, first episode)")
    return 0


def cmd_plot(args: argparse.Namespace) -> int:
    from meps_dist.observe.plots import find_runs, plot_runs

    if args.smooth < 1:
        raise MepsError(f"--smooth must be >= 1, got {args.smooth}")
    runs = find_runs(args.logdirs)
    out = plot_runs(runs, args.out, args.x, args.smooth, args.group_by, args.title)
    print(f"plotted {len(runs)} runs of {len({r.env_id for r in runs})} tasks: {out}")
    return 0


def cmd_bench(args: argparse.Namespace) -> int:
    try:
        workers = [int(w) for w in args.workers.split(",") if w.strip()]
    except ValueError:
        raise MepsError(f"--workers takes worker counts separated by commas, e.g. 1,2; got {args.workers!r}") from None
    if not workers or min(workers) < 1:
        raise MepsError(f"--workers needs counts >= 1, got {args.workers!r}")
    if args.iterations < 1 or args.seconds <= 0:
        raise MepsError("--iterations must be >= 1 and --seconds > 0")
    tasks = args.task or ["HalfCheetah-v5"]
    from meps_dist.core.envs import task_info

    for task in tasks:
        task_info(task)  # an unknown task id fails here, before Ray starts
    if not os.environ.get("RAY_ADDRESS"):
        os.environ.setdefault("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0")  # a local cluster on 127.0.0.1
    from meps_dist.bench import format_table, run_bench

    rows = run_bench(tasks, args.algo, workers, args.iterations, args.seconds, args.overrides, Path(args.json),
                     say=lambda m: print(m, flush=True))
    print()
    print(format_table(rows))
    print(f"\nworker niceness {rows[0].worker_niceness} (RAY_worker_niceness={os.environ.get('RAY_worker_niceness', 'unset: 15')}); "
          f"{os.cpu_count()} CPUs; results: {args.json}")
    return 0


def cmd_sweep(args: argparse.Namespace) -> int:
    from meps_dist.sweep import load_spec, sweep

    if args.max_concurrent is not None and args.max_concurrent < 1:
        raise MepsError(f"--max-concurrent must be >= 1, got {args.max_concurrent}")
    spec = load_spec(args.spec)
    return sweep(spec, Path(args.root), args.only, args.max_concurrent, args.workers_per_run, args.ray_address,
                 args.dry_run, say=lambda m: print(m, flush=True))


def cmd_report(args: argparse.Namespace) -> int:
    from meps_dist.report import report
    from meps_dist.sweep import load_spec

    spec = load_spec(args.spec)
    command = f"meps-dist report {args.spec} -o {args.out}" + (f" --root {args.root}" if args.root != "experiments/runs" else "")
    report(spec, Path(args.root), Path(args.out), command)
    return 0


def cmd_presets(args: argparse.Namespace) -> int:
    from meps_dist.presets import list_presets

    for preset, algo, family, values, source in list_presets():
        if args.algo and algo != args.algo:
            continue
        body = "  ".join(f"{k}={v}" for k, v in values.items())
        print(f"{preset:13s} {algo:6s} {family:12s} {body}" + (f"  [{source}]" if source else ""))
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        if args.command == "train":
            return cmd_train(args)
        if args.command == "presets":
            return cmd_presets(args)
        if args.command == "eval":
            return cmd_eval(args)
        if args.command == "plot":
            return cmd_plot(args)
        if args.command == "bench":
            return cmd_bench(args)
        if args.command == "sweep":
            return cmd_sweep(args)
        if args.command == "report":
            return cmd_report(args)
    except MepsError as exc:
        print(f"meps-dist: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("meps-dist: interrupted", file=sys.stderr)
        return 130
    parser.error(f"unknown command {args.command!r}")
    return 2


if __name__ == "__main__":
    sys.exit(main())
