"""Experiment specs, `meps-dist sweep` and `meps-dist report` on the smoke spec: the outputs exist
and hold the numbers of the runs' logs; a rerun skips finished runs and extends short ones."""

from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from cluster_util import head_args, ray_env, start_ray, stop_ray, wait_for

from meps_dist.engine.run_dir import RunDir, read_metrics
from meps_dist.errors import ConfigError
from meps_dist_cli.plots import trailing_mean
from meps_dist_cli.cli import main
from meps_dist_cli.sweep import load_spec

REPO = Path(__file__).resolve().parents[1]
SPECS = REPO / "experiments" / "specs"
CLI = [sys.executable, "-m", "meps_dist_cli.cli"]


def cli(*args, timeout=600, join=None):
    """`meps-dist ARGS` in a fresh process: on a local cluster of its own, or joining `join`'s."""
    env = ray_env(RAY_ADDRESS=join) if join else ray_env()
    return subprocess.run([*CLI, *args], capture_output=True, text=True, timeout=timeout, cwd=REPO, env=env)


@pytest.fixture(scope="module")
def head(tmp_path_factory):
    """One loopback Ray head (2 CPUs) that this module's sweeps join, but the first: a sweep that
    starts a cluster of its own spends most of its seconds starting it (the smoke sweep, which
    does, covers that path)."""
    tmp = tmp_path_factory.mktemp("head")
    args, addresses = head_args(tmp, dashboard=False)
    proc = start_ray(args, ray_env(RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER="0"), tmp / "head.log")
    try:
        wait_for(lambda: "Ray runtime started" in (tmp / "head.log").read_text(), 120, "the Ray head", 0.2)
        yield addresses["gcs"]
    finally:
        stop_ray(proc)


@pytest.mark.parametrize("name", sorted(path.stem for path in SPECS.glob("*.toml")))  # every shipped spec
def test_the_shipped_specs_load_and_name_their_runs(name):
    spec = load_spec(SPECS / f"{name}.toml")
    runs = spec.runs(Path("root"))
    assert len({r.name for r in runs}) == len(runs)  # every run has its own logdir
    if name == "tune-idp":
        from meps_dist_cli.sweep.search import check_search

        assert check_search(spec).env_id == "InvertedDoublePendulum-v5" and spec.tune["samples"] == 16
    if name == "fig2":
        assert len(runs) == 4 * 4 * 5 and list(spec.budget) == ["Swimmer-v5", "HalfCheetah-v5", "Hopper-v5", "Ant-v5"]
        assert spec.budget["HalfCheetah-v5"] == 5_000_000 and spec.budget["Swimmer-v5"] == 1_000_000
    if name.startswith("fig3"):
        assert len(spec.own_runs(Path("root"))) == 3 * 5 and all(r.env_id == "HalfCheetah-v5" for r in runs)
        # the value the grid leaves out is the paper preset's: fig2's MEPS runs, included, not run twice
        key, preset_value = ("alpha", 0.1) if name == "fig3-alpha" else ("policy_std", 0.01)
        included = [r for r in runs if r.included]
        assert all(r.logdir.parent == Path("root") / "fig2" and r.env_id == "HalfCheetah-v5" for r in included)
        assert {r.label for r in included if r.algo == "meps"} == {f"meps {key}={preset_value}"}
        assert len(included) == 5 * (2 if name == "fig3-alpha" else 1)
    if name == "entropy":
        # per-entry tasks and presets: the eq19 reading on the tasks that end early only, the authors' ARS
        by_name = {r.name: r for r in runs}
        assert (
            by_name["Ant-v5__ars-authors__s3"].preset == "authors" and by_name["Ant-v5__ars-authors__s3"].algo == "ars"
        )
        neutral = by_name["Ant-v5__meps-neutral__entropy=eq19_scalar,reward_shift=1__s1"]
        assert neutral.preset == "paper" and neutral.train_args()[-6:] == [
            "--set",
            "entropy_baseline=iteration_mean",
            "--set",
            "entropy=eq19_scalar",
            "--set",
            "reward_shift=1",
        ]
        assert "Swimmer-v5__meps-neutral__entropy=eq19_scalar,reward_shift=0__s5" in by_name
        assert not any(r.env_id == "Swimmer-v5" and ("eq19," in r.name or "ars" in r.name) for r in runs)
        assert len(runs) == 5 * (2 * 2 + 2 * 1 + 2)
        # what `--preset paper` runs today is exactly the eq19_scalar rows: the runs behind the claims
        from meps_dist.config.resolve import resolve

        for run in runs:
            if "eq19_scalar" in run.name:
                assert resolve("meps", run.env_id, "paper") == resolve("meps", run.env_id, run.preset, run.overrides)
    if name == "entropy-screen":
        assert not any(r.env_id == "Ant-v5" and "exact" in r.name for r in runs)
        assert {r.preset for r in runs if "authors" in r.name} == {"authors"}
        assert len(runs) == 3 * (2 * (2 + 1 + 2 + 1) + 2)


PROTOCOL = (
    "eval_every_steps=50000",
    "eval_episodes=10",
    "eval_seeds=per_evaluation",
    "final_eval_episodes=100",
    "budget_steps=training",
)


@pytest.mark.parametrize("name", sorted(path.stem for path in (SPECS / "heldout").glob("*.toml")))
def test_the_held_out_specs_run_the_registered_protocol_on_seeds_6_to_10(name):
    """experiments/specs/heldout/PROTOCOL.md: seeds no choice has seen, the registered evaluation
    settings on every run, fig2's budgets, pycma's own mean step for CMA-ES."""
    from meps_dist.config.resolve import resolve

    spec = load_spec(SPECS / "heldout" / f"{name}.toml")
    runs = spec.runs(Path("root"))
    assert spec.seeds == [6, 7, 8, 9, 10] and len({r.name for r in runs}) == len(runs)
    for run in runs:
        assert run.overrides[: len(PROTOCOL)] == PROTOCOL and run.seed in range(6, 11)
        run_config, algo_config = resolve(run.algo, run.env_id, run.preset, run.overrides, timesteps=run.timesteps)
        assert (run_config.eval_seeds, run_config.budget_steps, run_config.final_eval_episodes) == (
            "per_evaluation",
            "training",
            100,
        )
        if run.algo == "cmaes":
            assert (
                algo_config.mean_lr == 1.0
                and algo_config.population == resolve("cmaes", run.env_id, "paper")[1].population
            )
        elif run.algo == "meps" and not run.grid:  # the paper preset as it is, nothing else
            assert algo_config == resolve("meps", run.env_id, "paper")[1]
    budgets = {
        "heldout-fig2": {
            "Swimmer-v5": 1_000_000,
            "HalfCheetah-v5": 5_000_000,
            "Hopper-v5": 3_000_000,
            "Ant-v5": 3_000_000,
        },
        "heldout-ant10m": {"Ant-v5": 10_000_000},
    }
    counts = {
        "heldout-fig2": 4 * 5 * 5,
        "heldout-ant10m": 2 * 5,
        "heldout-fig3-alpha": 3 * 5 + 2 * 5,
        "heldout-fig3-v": 3 * 5 + 5,
    }
    assert len(runs) == counts[spec.name] and spec.budget == budgets.get(spec.name, {"HalfCheetah-v5": 5_000_000})
    assert all(r.logdir.parent == Path("root") / ("heldout-fig2" if r.included else spec.name) for r in runs)


def test_a_specs_own_set_reaches_every_run_and_an_entrys_set_wins(tmp_path):
    spec = tmp_path / "s.toml"
    spec.write_text(
        'seeds = [1]\nset = { eval_episodes = 3, N = 9 }\n[budget]\n"HalfCheetah-v5" = 1000\n'
        '[[runs]]\nalgo = "ars"\n[[runs]]\nalgo = "meps"\nset = { N = 10 }\n'
    )
    ars, meps = load_spec(spec).runs(Path("root"))
    assert ars.overrides == ("eval_episodes=3", "N=9") and meps.overrides == ("eval_episodes=3", "N=10")
    spec.write_text('seeds = [1]\nset = 3\n[budget]\n"HalfCheetah-v5" = 1000\n[[runs]]\nalgo = "ars"\n')
    with pytest.raises(ConfigError, match="`set` maps --set keys to values"):
        load_spec(spec)


def test_a_bad_spec_is_refused_before_anything_runs(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text('seeds = [1]\n[budget]\n"HalfCheetah-v5" = 1000\n[[runs]]\nalgo = "meps"\nset = { top_b = 99 }\n')
    with pytest.raises(ConfigError, match="top_b"):
        load_spec(bad)
    bad.write_text('seeds = [1]\n[budget]\n"HalfCheetah-v9" = 1000\n[[runs]]\nalgo = "meps"\n')
    with pytest.raises(Exception, match="HalfCheetah-v9"):
        load_spec(bad)
    with pytest.raises(ConfigError, match="no experiment spec"):
        load_spec(tmp_path / "missing.toml")
    good = 'seeds = [1]\n[budget]\n"HalfCheetah-v5" = 1000\n[[runs]]\nalgo = "meps"\n'
    bad.write_text(good + f'[[include]]\nspec = "{SPECS / "fig2.toml"}"\nonly = ["Walker*"]\n')
    with pytest.raises(ConfigError, match="no run matches"):
        load_spec(bad)
    bad.write_text(good + '[[include]]\nspec = "nowhere.toml"\n')
    with pytest.raises(ConfigError, match="no experiment spec"):
        load_spec(bad)
    bad.write_text(good + '[plot]\ngroup_by = ["algo.alpha"]\n')
    with pytest.raises(ConfigError, match="plot"):
        load_spec(bad)
    bad.write_text('name = "fig2"\n' + good + f'[[include]]\nspec = "{SPECS / "fig2.toml"}"\n')
    with pytest.raises(ConfigError, match="share one directory"):
        load_spec(bad)
    bad.write_text(good.replace('algo = "meps"', 'algo = "meps"\ntasks = ["Ant-v5"]'))
    with pytest.raises(ConfigError, match="`tasks` is a non-empty list of the \\[budget\\]'s tasks"):
        load_spec(bad)
    bad.write_text(good.replace('algo = "meps"', 'algo = "meps"\npreset = "fast"'))
    with pytest.raises(ConfigError, match="unknown preset 'fast'"):
        load_spec(bad)
    bad.write_text(good + '[[runs]]\nalgo = "meps"\npreset = "paper"\n')
    with pytest.raises(ConfigError, match="give runs the same name, so they would share a logdir"):
        load_spec(bad)
    bad.write_text(good + '[[include]]\nspec = "bad.toml"\n')
    with pytest.raises(ConfigError, match="cannot include itself"):
        load_spec(bad)


def test_a_specs_task_kwargs_reach_the_runs_dotted_or_quoted(tmp_path):
    spec = tmp_path / "ant.toml"
    spec.write_text(
        'seeds = [1]\n[budget]\n"Ant-v5" = 1000\n[[runs]]\nalgo = "ars"\n'
        'set = { env.include_cfrc_ext_in_observation = false, "env.healthy_z_range" = [0.3, 1.0] }\n'
    )
    (run,) = load_spec(spec).runs(Path("root"))
    assert run.overrides == ("env.include_cfrc_ext_in_observation=false", "env.healthy_z_range=[0.3, 1.0]")
    from meps_dist.config.resolve import resolve

    run_config, _ = resolve("ars", "Ant-v5", None, run.overrides)
    assert run_config.env_kwargs == {"include_cfrc_ext_in_observation": False, "healthy_z_range": [0.3, 1.0]}
    spec.write_text(spec.read_text().replace("false", "3"))
    with pytest.raises(ConfigError, match="env.include_cfrc_ext_in_observation = 3 does not fit"):
        load_spec(spec)


def test_a_run_configured_otherwise_than_its_spec_says_is_named_not_changed(tmp_path):
    from meps_dist_cli.sweep import config_drift

    spec = tmp_path / "s.toml"
    spec.write_text('name = "s"\nseeds = [1]\n[budget]\n"meps_dist/LinearTarget-v0" = 1000\n[[runs]]\nalgo = "meps"\n')
    (run,) = load_spec(spec).runs(tmp_path)
    run.logdir.mkdir(parents=True)
    # a config.json written before entropy_baseline existed, when eq19 was the default reading
    from meps_dist.algorithms.meps import MEPSConfig
    import dataclasses as dc

    old = {
        k: v for k, v in dc.asdict(MEPSConfig(entropy="eq19")).items() if k not in ("entropy_baseline", "fixed_delta_R")
    }
    (run.logdir / "config.json").write_text(json.dumps({"run": {}, "algo": old}))
    assert config_drift(run) == [
        "entropy='eq19' (spec: 'eq19_scalar')",
        "entropy_baseline='none' (spec: 'iteration_mean')",
    ]


def test_included_runs_are_labelled_with_the_including_specs_grid_values(tmp_path):
    (tmp_path / "base.toml").write_text(
        'seeds = [1]\n[budget]\n"HalfCheetah-v5" = 1000\n[[runs]]\nalgo = "meps"\n'
        'grid = { alpha = [0.5] }\n[[runs]]\nalgo = "ars"\n'
    )
    top = tmp_path / "top.toml"
    # `v` is the paper's symbol for policy_std, as --set takes it; alpha is in the base run's own label already
    top.write_text(
        'seeds = [1]\n[budget]\n"HalfCheetah-v5" = 1000\n[[runs]]\nalgo = "meps"\n'
        'grid = { v = [0.1], alpha = [0.2] }\n[[include]]\nspec = "base.toml"\n'
    )
    labels = {r.display: r.label for r in load_spec(top).runs(Path("root"))}
    assert labels == {
        "HalfCheetah-v5__meps__v=0.1,alpha=0.2__s1": "meps v=0.1 alpha=0.2",
        "base/HalfCheetah-v5__meps__alpha=0.5__s1": "meps alpha=0.5 v=0.01",
        "base/HalfCheetah-v5__ars__s1": "ars",
    }


def test_sweep_and_report_on_the_smoke_spec(tmp_path, capsys, head):
    root, out = tmp_path / "runs", tmp_path / "report"
    spec = load_spec(SPECS / "smoke.toml")
    runs = spec.runs(root)
    # one run exists already with half the budget: the sweep must extend it, not redo it
    short = runs[0]
    assert main(["train", *short.train_args(), "--timesteps", "1500", "--quiet"]) == 0  # (in this process)
    done = cli("sweep", str(SPECS / "smoke.toml"), "--root", str(root), "--max-concurrent", "2")
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    assert "4 to run (1 resume from a checkpoint)" in done.stdout and "2 run(s) at a time" in done.stdout
    assert done.stdout.count("\ndone ") == 4
    # after each finished run but the last: what is left, and how long it takes at this sweep's pace
    progress = [line for line in done.stdout.splitlines() if line.startswith("sweep: ") and " waiting; " in line]
    assert [line.split(",")[0] for line in progress] == [f"sweep: {n} of 4 done" for n in (1, 2, 3)], progress
    assert all(line.endswith("left at this sweep's pace") for line in progress), progress
    for run in runs:
        rows = read_metrics(run.logdir)
        assert rows[-1]["timesteps"] >= run.timesteps > rows[-2]["timesteps"]
        assert (run.logdir / "policy_final.npz").exists() and (run.logdir / "final_eval.json").exists()
    assert "resuming" in (short.logdir / "train.log").read_text()
    # a Tune trial trains a run exactly as `meps-dist train` does: the same seed, the same numbers
    plain = tmp_path / "plain"
    args = runs[1].train_args()
    args[args.index("--logdir") + 1] = str(plain)
    assert main(["train", *args, "--quiet"]) == 0
    assert [r["train_return_mean"] for r in read_metrics(plain)] == [
        r["train_return_mean"] for r in read_metrics(runs[1].logdir)
    ]
    swept, trained = np.load(runs[1].logdir / "policy_final.npz"), np.load(plain / "policy_final.npz")
    assert all(np.array_equal(swept[k], trained[k]) for k in ("mu", "obs_mean", "obs_std")), list(swept.keys())

    capsys.readouterr()
    assert main(["sweep", str(SPECS / "smoke.toml"), "--root", str(root)]) == 0  # nothing to run: no cluster starts
    assert "4 finished, 0 to run" in capsys.readouterr().out

    assert main(["report", str(SPECS / "smoke.toml"), "-o", str(out), "--root", str(root)]) == 0
    assert (out / "smoke.png").stat().st_size > 10_000
    per_seed = {row["run"]: row for row in csv.DictReader(open(out / "per_seed.csv"))}
    summary = list(csv.DictReader(open(out / "summary.csv")))
    assert len(per_seed) == 4 and len(summary) == 2
    finals = {}
    for run in runs:
        rows = read_metrics(run.logdir)
        evals = [r["eval_return"] for r in rows if r["eval_return"] is not None]
        row = per_seed[run.name]
        assert float(row["final"]) == pytest.approx(np.mean(evals[-10:]), rel=1e-12)
        assert float(row["best"]) == pytest.approx(max(evals), rel=1e-12)
        assert int(row["timesteps"]) == rows[-1]["timesteps"] and row["finished"] == "True"
        finals.setdefault(run.name.split("__")[1], []).append(np.mean(evals[-10:]))
    for row in summary:
        values = finals[row["run"]]
        assert float(row["final_mean"]) == pytest.approx(np.mean(values), rel=1e-12)
        assert float(row["final_std"]) == pytest.approx(np.std(values), rel=1e-9, abs=1e-12)
        assert row["seeds_finished"] == "2" and row["seeds_partial"] == "0"
    md = (out / "summary.md").read_text()
    assert "| meps_dist/LinearTarget-v0 | ars |" in md and "meps-dist report" in md
    # the figure's lines as numbers: each group's last point is the seeds' mean smoothed return there
    curves = list(csv.DictReader(open(out / "curves.csv")))
    assert list(dict.fromkeys(r["run"] for r in curves)) == ["ars", "meps"]
    for label in ("ars", "meps"):
        last = [r for r in curves if r["run"] == label][-1]
        seeds = [
            [
                (row["episodes"], row["eval_return"])
                for row in read_metrics(run.logdir)
                if row["eval_return"] is not None
            ]
            for run in runs
            if run.algo == label
        ]
        assert int(last["episodes"]) == min(points[-1][0] for points in seeds) and last["seeds"] == "2"
        ends = [
            np.interp(int(last["episodes"]), [p[0] for p in points], trailing_mean(np.array([p[1] for p in points]), 3))
            for points in seeds
        ]
        assert float(last["mean"]) == pytest.approx(np.mean(ends), abs=0.051)
        assert float(last["std"]) == pytest.approx(np.std(ends), abs=0.051)
    json.dumps(per_seed)  # plain values only

    # a spec that includes the smoke spec's runs runs only its own, and reports both; a run that
    # another process is training (its logdir's lock) is left alone
    combo = tmp_path / "combo.toml"
    combo.write_text(
        'name = "combo"\nseeds = [1]\n[budget]\n"meps_dist/LinearTarget-v0" = 3000\n[[runs]]\nalgo = "meps"\n'
        "set = { n_directions = 2, top_b = 2, noise_table_size = 100000 }\ngrid = { n_draws = [10, 2] }\n"
        f'[[include]]\nspec = "{SPECS / "smoke.toml"}"\n'
    )
    held = RunDir(root / "combo" / "meps_dist-LinearTarget-v0__meps__n_draws=10__s1")
    held.path.mkdir(parents=True)
    held.lock()
    try:
        partly = cli("sweep", str(combo), "--root", str(root), join=head)
    finally:
        held.unlock()
    assert partly.returncode == 1, partly.stdout[-3000:] + partly.stderr[-3000:]
    assert "6 runs selected (4 included from other specs), 4 finished, 2 to run" in partly.stdout
    assert f"busy      meps_dist-LinearTarget-v0__meps__n_draws=10__s1 (pid {os.getpid()} on" in partly.stdout
    assert partly.stdout.count("\ndone ") == 1 and "rerun once it ends" in partly.stdout
    done = cli("sweep", str(combo), "--root", str(root), join=head)
    assert done.returncode == 0 and "1 to run" in done.stdout and done.stdout.count("\ndone ") == 1, done.stdout[-3000:]
    capsys.readouterr()  # (a dry run and a report start no cluster: in this process)
    assert main(["sweep", str(combo), "--root", str(root), "--dry-run", "--only", "smoke/*__ars__*"]) == 0
    assert "smoke/meps_dist-LinearTarget-v0__ars__s1" in capsys.readouterr().out
    assert main(["report", str(combo), "-o", str(tmp_path / "combo"), "--root", str(root)]) == 0
    rows = list(csv.DictReader(open(tmp_path / "combo" / "summary.csv")))
    # the spec's algorithms in order, grid values as numbers (not the alphabet's 1, 10, 2)
    assert [row["run"] for row in rows] == [
        "meps n_draws=1 (smoke)",
        "meps n_draws=2",
        "meps n_draws=10",
        "ars (smoke)",
    ]
    # one seed has no across-seed std (the stability measure): blank, not 0
    assert [row["final_std"] == "" for row in rows] == [False, True, True, False]
    md_row = next(
        line for line in (tmp_path / "combo" / "summary.md").read_text().splitlines() if "| meps n_draws=2 |" in line
    )
    assert md_row.split(" | ")[5] == "-", md_row  # the final std column
    smoke_meps = [float(per_seed[r.name]["final"]) for r in runs if r.algo == "meps"]
    assert float(rows[0]["final_mean"]) == pytest.approx(np.mean(smoke_meps), rel=1e-12)
    assert "Rows marked (smoke) are runs of smoke.toml" in (tmp_path / "combo" / "summary.md").read_text()


def test_a_signal_stops_the_sweep_and_a_rerun_resumes(tmp_path, capsys, head):
    """Ctrl-C checkpoints the running run, starts no other and ends the sweep (it used to wait
    forever on the runs it had not started); the rerun resumes where it stopped."""
    spec = tmp_path / "long.toml"
    spec.write_text(
        'name = "long"\nseeds = [1, 2]\n[budget]\n"meps_dist/LinearTarget-v0" = 1_000_000_000\n'
        '[[runs]]\nalgo = "ars"\nset = { n_directions = 2, top_b = 1, noise_table_size = 100000, checkpoint_every = 2 '
        "}\n"
    )
    root = tmp_path / "runs"
    first = root / "long" / "meps_dist-LinearTarget-v0__ars__s1"
    proc = subprocess.Popen(
        [*CLI, "sweep", str(spec), "--root", str(root), "--max-concurrent", "1"],
        cwd=REPO,
        env=ray_env(RAY_ADDRESS=head),
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        start_new_session=True,
    )
    try:
        deadline = time.monotonic() + 180
        while not list((first / "checkpoints").glob("ckpt_*")) and time.monotonic() < deadline and proc.poll() is None:
            time.sleep(0.5)
        assert proc.poll() is None, proc.communicate()[0][-3000:]
        proc.send_signal(signal.SIGINT)
        out, _ = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    assert proc.returncode == 128 + signal.SIGINT, out[-3000:]
    assert (
        "stopped   meps_dist-LinearTarget-v0__ars__s1" in out
        and "start     meps_dist-LinearTarget-v0__ars__s2" not in out
    )
    assert "left at this sweep's pace" not in out.split("stopping the running runs")[1]  # nothing more will run
    capsys.readouterr()
    assert main(["sweep", str(spec), "--root", str(root), "--dry-run"]) == 0
    assert "2 to run (1 resume from a checkpoint)" in capsys.readouterr().out


def test_time_left_is_measured_per_task_and_algorithm_and_names_the_tasks_not_timed_yet():
    from meps_dist_cli.sweep import time_left

    # (task, algo) -> wall seconds and steps of the runs finished: ARS steps HalfCheetah at 8000/s, Hopper at 4000/s
    timed = {("HalfCheetah-v5", "ars"): (625.0, 5_000_000), ("Hopper-v5", "ars"): (750.0, 3_000_000)}
    # 2 runs at a time: 4 HalfCheetah runs of 5M steps and 1 Hopper run of 3M = (2500 + 750) s / 2
    left = [("HalfCheetah-v5", "ars", 5_000_000)] * 4 + [("Hopper-v5", "ars", 3_000_000)]
    assert time_left(left, timed, 2) == "about 27 min left at this sweep's pace"
    assert time_left(left * 4, timed, 1) == "about 3.6 h left at this sweep's pace"
    assert (
        time_left([("Hopper-v5", "ars", 100), ("Hopper-v5", "ars", -50)], timed, 2)
        == "under a minute left at this sweep's pace"
    )
    assert time_left(left + [("Ant-v5", "ars", 3_000_000)], timed, 2) == (
        "about 27 min for the timed tasks, plus Ant-v5, not timed yet (no run of it finished in this sweep)"
    )
    assert (
        time_left([("Ant-v5", "ars", 3_000_000)], {}, 2)
        == "Ant-v5, not timed yet (no run of it finished in this sweep)"
    )
    assert time_left([("Ant-v5", "ars", 1), ("Walker2d-v5", "ars", 1), ("Ant-v5", "meps", 1)], {}, 2).startswith(
        "Ant-v5, Walker2d-v5, not timed yet (no run of them"
    )
    # the last run alone on 2 slots takes its own time, not half of it
    assert time_left([("Ant-v5", "ars", 3_000_000)], {("Ant-v5", "ars"): (1200.0, 3_000_000)}, 2) == (
        "about 20 min left at this sweep's pace"
    )
    # each algorithm at its own pace on a task; one not timed yet at the task's pace over the timed ones
    ant = {("Ant-v5", "ars"): (1200.0, 3_000_000), ("Ant-v5", "cmaes"): (1800.0, 3_000_000)}
    assert time_left([("Ant-v5", "cmaes", 3_000_000)], ant, 2) == "about 30 min left at this sweep's pace"
    assert time_left([("Ant-v5", "ars", 3_000_000)], ant, 2) == "about 20 min left at this sweep's pace"
    assert time_left([("Ant-v5", "meps", 3_000_000)], ant, 2) == "about 25 min left at this sweep's pace"


def test_a_trial_looks_at_its_run_directory_again_when_it_starts(tmp_path, monkeypatch):
    """The sweep looks at every run's state when it starts, but Tune starts a trial later: a run
    that another process (a sweep of a spec that includes it, say) finished or holds meanwhile must
    not be retrained with --overwrite, which would delete the finished run; after the sweep's stop
    signal a trial starts nothing."""
    from meps_dist_cli.sweep import trials

    spec_file = tmp_path / "two.toml"
    spec_file.write_text(
        'name = "two"\nseeds = [1]\n[budget]\n"meps_dist/LinearTarget-v0" = 1000\n[[runs]]\nalgo = "ars"\n'
    )
    (run,) = load_spec(spec_file).runs(tmp_path / "runs")

    def no_train(*args, **kwargs):
        raise AssertionError(f"the trial trained a run it should have left alone: {args}")

    import meps_dist.engine.run as engine

    monkeypatch.setattr(engine, "train", no_train)
    stop = tmp_path / "stop"
    stop.touch()
    assert trials.train_run(run, 1, str(stop)) == {"outcome": trials.NOT_STARTED}
    stop.unlink()
    monkeypatch.setattr(trials, "run_status", lambda r: "finished")
    assert trials.train_run(run, 1, str(stop)) == {"outcome": trials.FINISHED_ELSEWHERE}
    held = RunDir(run.logdir)
    run.logdir.mkdir(parents=True)
    held.lock()
    try:
        outcome = trials.train_run(run, 1, str(stop))
    finally:
        held.unlock()
    assert outcome["outcome"] == trials.BUSY and outcome["holder"].startswith(f"pid {os.getpid()} on ")


def test_a_runs_status_is_read_from_its_run_directory(tmp_path):
    """'new' without a readable config.json; 'resume' with a checkpoint; 'finished' with
    policy_final.npz and at least the spec's budget, else 'extend' (with a checkpoint) or 'new'."""
    from meps_dist_cli.sweep import run_status

    spec = tmp_path / "s.toml"
    spec.write_text('name = "s"\nseeds = [1]\n[budget]\n"meps_dist/LinearTarget-v0" = 1000\n[[runs]]\nalgo = "ars"\n')
    (run,) = load_spec(spec).runs(tmp_path)
    assert run_status(run) == "new"
    run.logdir.mkdir(parents=True)
    (run.logdir / "config.json").write_text('{"run": {"timesteps": 1000}')  # torn
    assert run_status(run) == "new"
    (run.logdir / "config.json").write_text(json.dumps({"run": {"timesteps": 500}, "algo": {}}))
    assert run_status(run) == "new"
    (run.logdir / "checkpoints").mkdir()
    (run.logdir / "checkpoints" / "ckpt_00000002.pkl").write_bytes(b"")
    assert run_status(run) == "resume"
    (run.logdir / "metrics.jsonl").write_text(json.dumps({"iteration": 2, "timesteps": 520}) + "\n")
    (run.logdir / "policy_final.npz").write_bytes(b"")
    assert run_status(run) == "extend"
    # config.json names a larger budget than the last row reached: an extension under way, or one
    # interrupted before this version removed policy_final.npz on resume: not finished
    (run.logdir / "config.json").write_text(json.dumps({"run": {"timesteps": 1000}, "algo": {}}))
    assert run_status(run) == "resume"
    with open(run.logdir / "metrics.jsonl", "a") as fh:
        fh.write(json.dumps({"iteration": 4, "timesteps": 1040}) + "\n")
    assert run_status(run) == "finished"


TINY_SEARCH = """name = "tiny"
seeds = [1]
[budget]
"meps_dist/LinearTarget-v0" = 4000
[[runs]]
algo = "meps"
set = { n_directions = 2, top_b = 2, n_draws = 1, noise_table_size = 100000, checkpoint_every = 2 }
[search]
alpha = { log_uniform = [0.001, 1.0] }
lr = { choice = [0.01, 0.05] }
[tune]
samples = 4
grace_timesteps = 1000
reduction_factor = 2
"""


def test_tune_searches_with_asha_and_writes_the_best_as_a_command_and_a_spec(tmp_path, head):
    """On a head bound to 127.0.0.1 that `tune` joins (it imported Ray before it chose loopback,
    and then waited forever for the GCS at this host's network address)."""
    spec = tmp_path / "tiny.toml"
    spec.write_text(TINY_SEARCH)
    root, out = tmp_path / "runs", tmp_path / "out"
    done = cli("tune", str(spec), "--root", str(root), "-o", str(out), join=head)
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    rows = list(csv.DictReader(open(out / "results.csv")))
    assert len(rows) == 4 and {r["trial"] for r in rows} == {"0", "1", "2", "3"}
    for row in rows:  # each trial a real run with its drawn values, which its config.json holds
        config = json.loads((root / "tiny" / row["run"] / "config.json").read_text())
        assert config["algo"]["alpha"] == float(row["alpha"]) and config["algo"]["lr"] == float(row["lr"])
        assert 0.001 <= float(row["alpha"]) <= 1.0 and row["lr"] in ("0.01", "0.05")
        evals = [r["eval_return"] for r in read_metrics(root / "tiny" / row["run"]) if r["eval_return"] is not None]
        assert float(row["final"]) == pytest.approx(np.mean(evals[-10:]), rel=1e-12)
        assert (row["finished"] == "True") == (int(row["timesteps"]) >= 4000)
    finished = [r for r in rows if r["finished"] == "True"]
    best = max(finished, key=lambda r: float(r["final"]))
    assert f"tune: best: trial {best['trial']}, final eval return {float(best['final']):,.1f}:" in done.stdout
    command = next(line.strip() for line in done.stdout.splitlines() if line.strip().startswith("meps-dist train "))
    assert command.endswith(f"--set alpha={best['alpha']} --set lr={best['lr']}"), command
    # best.toml is a spec that runs the best configuration on 5 seeds
    again = load_spec(out / "best.toml")
    (entry,) = again.entries
    assert (
        again.seeds == [1, 2, 3, 4, 5]
        and entry["set"]["alpha"] == float(best["alpha"])
        and entry["set"]["n_draws"] == 1
    )
    # a rerun draws the same configurations and reads the finished trials back instead of training them
    rerun = cli("tune", str(spec), "--root", str(root), "-o", str(out), join=head)
    assert rerun.returncode == 0, rerun.stdout[-3000:] + rerun.stderr[-3000:]
    assert sum(f"({'finished'})" in line for line in rerun.stdout.splitlines() if line.startswith("start ")) == len(
        finished
    )
    # ... and the trials ASHA cut stay cut (trained on, a later rung alone would judge them)
    assert [
        json.loads(line)["timesteps"]
        for r in rows
        if r["finished"] != "True"
        for line in (root / "tiny" / r["run"] / "metrics.jsonl").read_text().splitlines()[-1:]
    ] == [int(r["timesteps"]) for r in rows if r["finished"] != "True"]
    assert all((root / "tiny" / r["run"] / "asha_cut.json").is_file() for r in rows if r["finished"] != "True")
    assert (out / "best.toml").is_file() and "Incomplete" not in (out / "results.md").read_text()


@pytest.mark.parametrize(
    "change, message",
    [
        ("seeds = [1, 2]", "one task and one seed"),
        ("[search]\nalpha = { log_uniform = [0.0, 1.0] }", "0 < low < high"),
        ("[search]\nnot_a_key = { uniform = [0.0, 1.0] }", "not_a_key"),
        ("[search]\nalpha = { normal = [0.0, 1.0] }", "log_uniform"),
        ("[tune]\nsamples = 0", "integer >= 1"),
    ],
)
def test_tune_refuses_a_bad_search_before_anything_runs(tmp_path, change, message):
    text = TINY_SEARCH
    key = change.split("\n")[-1].split(" = ")[0]
    lines = [line for line in text.splitlines() if not line.startswith(key + " =") and not line.startswith("seeds")]
    head = change if change.startswith("seeds") else "seeds = [1]"
    body = "\n".join(lines).replace("[search]", change if change.startswith("[search]") else "[search]")
    if change.startswith("[tune]"):
        body = body.replace("[tune]", change)
    spec = tmp_path / "bad.toml"
    spec.write_text(head + "\n" + body + "\n")
    done = cli("tune", str(spec), "--root", str(tmp_path / "runs"))
    assert done.returncode == 2 and message in done.stderr, done.stdout[-2000:] + done.stderr[-2000:]
    assert "Ray cluster" not in done.stdout and not (tmp_path / "runs").exists()
