"""`meps-dist train`: its options, and the signals and terminal output around engine/run.py."""

from __future__ import annotations

import argparse
import json
import math
import signal
import sys

from meps_dist.algorithms import ALGORITHMS
from meps_dist.config import ALIASES, RESUME_SETTABLE, RUN_SETTABLE, RunConfig, field_docs
from meps_dist.config.resolve import DEFAULT_TIMESTEPS
from meps_dist.errors import MepsError

EPILOG = """\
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
    lines.append(
        "    env.KEY (default: the task's own): a keyword argument of the task's gymnasium.make, e.g.\n"
        "      env.include_cfrc_ext_in_observation=false for Ant-v5, env.healthy_z_range=[0.8,inf];\n"
        "      the fast MuJoCo path honours those it reproduces, the rest step through gymnasium"
    )
    lines.append("  aliases: " + ", ".join(f"{k}={v}" for k, v in ALIASES.items()))
    return "\n".join(lines)


def add_parser(sub) -> None:
    run = field_docs(RunConfig)  # defaults and help come from the config dataclass
    train = sub.add_parser(
        "train",
        help="train a policy (linear, or an MLP)",
        epilog=EPILOG + _keys_help(),
        formatter_class=argparse.RawDescriptionHelpFormatter,
        description="Train a policy (linear, or an MLP with --set policy=mlp) on a gymnasium task and write "
        "config.json, metrics.jsonl and policy_final.npz into the logdir.",
    )
    train.add_argument("--algo", choices=list(ALGORITHMS), help="algorithm (required unless --resume)")
    train.add_argument(
        "--env",
        metavar="ENV_ID",
        help="gymnasium task id with continuous actions, e.g. HalfCheetah-v5 (required unless --resume)",
    )
    train.add_argument(
        "--resume",
        metavar="LOGDIR",
        default=None,
        help="continue the run in LOGDIR from its latest checkpoint (give a larger --iterations/--timesteps to extend "
        "it)",
    )
    train.add_argument(
        "--preset",
        default=None,
        metavar="NAME",
        help="hyperparameter preset, e.g. 'paper' (see `meps-dist presets`); default: documented defaults",
    )
    train.add_argument(
        "--seed", type=int, default=None, help=f"run seed (default {run['seed'][0]}); fixes the whole run"
    )
    budget = train.add_argument_group(f"budget (default: --timesteps {DEFAULT_TIMESTEPS})")
    budget.add_argument("--iterations", type=count, default=None, metavar="K", help="stop after K iterations")
    budget.add_argument(
        "--timesteps",
        type=count,
        default=None,
        metavar="T",
        help="stop once T environment steps are done (evaluation included; training steps only with --set "
        "budget_steps=training)",
    )
    train.add_argument(
        "--logdir", default=None, metavar="DIR", help="where results go (default runs/{env}__{algo}__{seed}__{time})"
    )
    train.add_argument("--overwrite", action="store_true", help="replace a run already in --logdir")
    train.add_argument(
        "--executor",
        default=None,
        choices=["serial", "ray"],
        help="where rollouts run: in this process (serial), or on Ray workers (default: ray where --workers is more "
        "than 1 or --ray-address is given, else serial)",
    )
    train.add_argument(
        "--workers",
        type=count,
        default=None,
        help=f"rollout workers on Ray, one CPU each (default {run['workers'][0]}); more than 1 runs on Ray: a local "
        "cluster of that many CPUs unless --ray-address or RAY_ADDRESS names one",
    )
    train.add_argument(
        "--ray-address",
        default=None,
        metavar="HOST:PORT",
        help="Ray cluster to join (default: RAY_ADDRESS, as set by `ray job submit`; else a local cluster of --workers "
        "CPUs)",
    )
    train.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override one config value; repeatable (keys below)",
    )
    train.add_argument(
        "--env-kwargs",
        default=None,
        metavar="JSON",
        help="the task's keyword arguments as a JSON object, e.g. "
        "'{\"include_cfrc_ext_in_observation\": false}' (the same as --set env.KEY=VALUE for each)",
    )
    train.add_argument("--quiet", action="store_true", help="print nothing but errors and the results path")


def count(text: str) -> int:
    """An --iterations/--timesteps/--workers value: a whole number, written 1000000, 1_000_000 or 1e6."""
    try:
        value = float(text.replace("_", ""))
    except ValueError:
        value = math.nan
    if not (value.is_integer() and value >= 1):
        raise argparse.ArgumentTypeError(f"expects a whole number >= 1 (e.g. 1000000, 1_000_000 or 1e6), got {text!r}")
    return int(value)


def executor_of(args) -> tuple[str, int]:
    """(executor, workers): more than one worker, or a cluster's address, means Ray; the serial
    executor with either is refused (it has no workers and joins no cluster)."""
    workers = args.workers or 1
    if args.executor == "serial" and (workers > 1 or args.ray_address):
        raise MepsError(
            "--executor serial runs every episode in this process: it takes no --workers and joins no "
            "--ray-address; drop them, or use --executor ray (a local cluster of --workers CPUs, or the one at "
            "--ray-address)"
        )
    if args.executor is not None:
        return args.executor, workers
    return ("ray" if workers > 1 or args.ray_address else "serial"), workers


def env_kwargs_overrides(text: str | None) -> list[str]:
    """--env-kwargs JSON as --set env.KEY=VALUE pairs."""
    if text is None:
        return []
    try:
        kwargs = json.loads(text)
    except ValueError as exc:
        raise MepsError(
            f"--env-kwargs takes a JSON object, e.g. '{{\"healthy_reward\": 2.0}}'; got {text!r} ({exc})"
        ) from None
    if not isinstance(kwargs, dict):
        raise MepsError(f"--env-kwargs takes a JSON object of keyword arguments, got {text!r}")
    return [f"env.{key}={json.dumps(value)}" for key, value in kwargs.items()]


def session_of(args):
    """The run to train, every input checked before any work starts."""
    from meps_dist.engine import run as run_module

    executor, workers = executor_of(args)
    where = dict(
        executor=executor,
        workers=workers,
        ray_address=args.ray_address,
        iterations=args.iterations,
        timesteps=args.timesteps,
    )
    if args.resume:
        if args.preset or args.seed is not None or args.logdir or args.overwrite or args.env_kwargs is not None:
            raise MepsError(
                "--resume continues a run as it was configured: only --iterations/--timesteps, --executor, "
                f"--workers, --ray-address, --quiet and --set {'/'.join(RESUME_SETTABLE)} may be given with it"
            )
        return run_module.resume(args.resume, args.algo, args.env, args.overrides, **where)
    if not args.algo or not args.env:
        raise MepsError("train needs --algo and --env (or --resume LOGDIR to continue a run)")
    return run_module.create(
        args.algo,
        args.env,
        args.preset,
        env_kwargs_overrides(args.env_kwargs) + args.overrides,
        logdir=args.logdir,
        overwrite=args.overwrite,
        command=["meps-dist", *sys.argv[1:]],
        seed=args.seed,
        **where,
    )


def cmd_train(args: argparse.Namespace) -> int:
    from meps_dist.engine import run as run_module
    from meps_dist_cli.progress import Progress

    session = session_of(args)
    for note in session.skipped:
        print(f"meps-dist: skipped a checkpoint that does not load: {note}", file=sys.stderr)
    if session.resumed_from:
        print(session.resumed_from, flush=True)
    run = session.run
    progress = Progress(
        run.iterations,
        run.timesteps,
        quiet=args.quiet,
        start_iteration=session.start["iteration"],
        start_timesteps=session.start["timesteps"],
    )
    stop_signal: list[int] = []

    def on_signal(signum, _frame):
        if stop_signal:  # a second signal: stop now; the last checkpoint stands
            raise KeyboardInterrupt
        stop_signal.append(signum)
        progress.message(
            f"meps-dist: {signal.Signals(signum).name}: finishing the current iteration, then checkpointing "
            f"(again to stop at once)"
        )

    previous = {}

    def install():  # once the executor is up: ray.init installs handlers of its own
        previous.update({sig: signal.signal(sig, on_signal) for sig in (signal.SIGINT, signal.SIGTERM)})

    try:
        result = run_module.train(
            session,
            on_row=progress.update,
            say=progress.message,
            should_stop=lambda: bool(stop_signal),
            on_ready=install,
        )
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
        progress.close()
    if not result.finished:  # stopped by a signal between iterations
        print(
            f"meps-dist: stopped by {signal.Signals(stop_signal[0]).name} after iteration {result.iterations} "
            f"({result.timesteps:,} steps); continue with: meps-dist train --resume {result.logdir}",
            file=sys.stderr,
        )
        return 128 + stop_signal[0]
    progress.message(result.summary())
    print(f"results: {result.logdir}", flush=True)
    return 0
