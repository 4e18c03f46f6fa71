"""`meps-dist sweep`: every (task, algorithm, override, seed) of an experiment spec as a Ray
Tune trial on one Ray cluster, as many at once as its CPUs allow; `meps-dist tune`: a search.

spec.py: the spec format (experiments/specs/*.toml) and its loader; status.py: a run's state on
disk (finished, to extend, to resume, new) and the lines that report it; runner.py: the runner, on
Ray Tune; trials.py: one run in a Tune trial; search.py: `meps-dist tune`, a search over a spec's
[search] space with ASHA.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from meps_dist_cli.sweep.runner import sweep
from meps_dist_cli.sweep.spec import RunSpec, Spec, check_runs, load_spec
from meps_dist_cli.sweep.status import config_drift, run_status, run_summary, summary_table, time_left
from meps_dist.errors import MepsError

__all__ = [
    "RunSpec",
    "Spec",
    "add_parser",
    "add_tune_parser",
    "cmd_tune",
    "check_runs",
    "cmd_sweep",
    "config_drift",
    "load_spec",
    "run_status",
    "run_summary",
    "summary_table",
    "sweep",
    "time_left",
]


def _cluster_options(parser, runs: str, run: str) -> None:
    """The options sweep and tune share: how many at once, workers each, where, which cluster."""
    parser.add_argument(
        "--max-concurrent",
        type=int,
        default=None,
        metavar="K",
        help=f"{runs} at a time (default: the cluster's CPUs / --workers-per-run)",
    )
    parser.add_argument(
        "--workers-per-run", type=int, default=1, metavar="W", help=f"Ray workers of each {run} (default 1)"
    )
    parser.add_argument(
        "--root", default="experiments/runs", metavar="DIR", help="where run directories go (default experiments/runs)"
    )
    parser.add_argument(
        "--ray-address",
        default=None,
        metavar="HOST:PORT",
        help="the cluster to use (default RAY_ADDRESS, else a local cluster)",
    )


def add_parser(sub) -> None:
    sweep = sub.add_parser(
        "sweep",
        help="run every run of an experiment spec on a Ray cluster",
        description="Run every (task, algorithm, override, seed) of an experiment spec (experiments/specs/*.toml) as "
        "a Ray Tune trial on one Ray cluster (RAY_ADDRESS or --ray-address, else a local one), trained as `meps-dist "
        "train` trains it, with a placement group of --workers-per-run CPUs each, as many at once as the cluster "
        "holds, each into ROOT/SPEC/RUN. Rerunning resumes: finished runs are skipped, interrupted ones continue from "
        "their checkpoint; Ctrl-C or SIGTERM checkpoints the running runs and starts no other.",
    )
    sweep.add_argument("spec", metavar="SPEC", help="an experiment spec, e.g. experiments/specs/fig2.toml")
    sweep.add_argument(
        "--only",
        action="append",
        default=[],
        metavar="PATTERN",
        help="only runs whose name matches this glob, e.g. 'Swimmer-v5__*' (repeatable)",
    )
    _cluster_options(sweep, "runs", "run")
    sweep.add_argument(
        "--dry-run", action="store_true", help="list the runs, their state and their commands; run nothing"
    )


def add_tune_parser(sub) -> None:
    tune = sub.add_parser(
        "tune",
        help="search hyperparameters over a spec's [search] space (Ray Tune, ASHA)",
        description="Draw [tune] samples configurations from the spec's [search] space (Ray Tune's random search, "
        "seeded by the spec's seed) and train each as a run of its one [[runs]] entry, task and seed, into "
        "ROOT/SPEC/RUN; "
        "ASHA stops the trials whose evaluation return trails at its rungs. Writes results.md/.csv and best.toml (a "
        "spec "
        "that runs the best configuration on 5 seeds) and prints the best as a `meps-dist train` command. Rerunning "
        "continues: finished trials are read back, interrupted ones resume.",
    )
    tune.add_argument(
        "spec", metavar="SPEC", help="an experiment spec with a [search] table, e.g. experiments/specs/tune-idp.toml"
    )
    tune.add_argument(
        "-o",
        "--out",
        default=None,
        metavar="DIR",
        help="where results.md, results.csv and best.toml go (default ROOT/SPEC)",
    )
    _cluster_options(tune, "trials", "trial")


def cmd_tune(args: argparse.Namespace) -> int:
    import sys

    from meps_dist_cli.sweep.search import search

    if args.max_concurrent is not None and args.max_concurrent < 1:
        raise MepsError(f"--max-concurrent must be >= 1, got {args.max_concurrent}")
    if args.workers_per_run < 1:
        raise MepsError(f"--workers-per-run must be >= 1, got {args.workers_per_run}")
    spec = load_spec(args.spec)
    return search(
        spec,
        Path(args.root),
        Path(args.out) if args.out else None,
        args.workers_per_run,
        args.max_concurrent,
        args.ray_address,
        say=lambda m: print(m, flush=True),
        command="meps-dist " + " ".join(sys.argv[1:]),
    )


def cmd_sweep(args: argparse.Namespace) -> int:
    if args.max_concurrent is not None and args.max_concurrent < 1:
        raise MepsError(f"--max-concurrent must be >= 1, got {args.max_concurrent}")
    spec = load_spec(args.spec)
    return sweep(
        spec,
        Path(args.root),
        args.only,
        args.max_concurrent,
        args.workers_per_run,
        args.ray_address,
        args.dry_run,
        say=lambda m: print(m, flush=True),
    )
