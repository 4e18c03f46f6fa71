"""The command line end to end, and every bad input refused before any work starts."""

import json
import subprocess
import time
import sys
from pathlib import Path

import numpy as np
import pytest

from meps_dist_cli.cli import main
from tests.fault_envs import task as fault_task
from meps_dist.core.envs import make_env
from meps_dist.core.seeding import eval_seed
from meps_dist.engine.run_dir import RUN_FILES, read_metrics

REQUIRED_METRICS = {
    "iteration",
    "timesteps",
    "episodes",
    "eval_return",
    "train_return_mean",
    "train_return_max",
    "wall_time_s",
    "steps_per_s",
}
CLI = str(Path(sys.executable).parent / "meps-dist")


def test_train_end_to_end_writes_config_metrics_and_a_usable_policy(tmp_path):
    logdir = tmp_path / "run"
    proc = subprocess.run(
        [
            CLI,
            "train",
            "--algo",
            "meps",
            "--env",
            "Swimmer-v5",
            "--preset",
            "paper",
            "--iterations",
            "2",
            "--set",
            "N=2",
            "--set",
            "b=1",
            "--set",
            "M=1",
            "--logdir",
            str(logdir),
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stderr
    assert f"results: {logdir}" in proc.stdout

    config = json.loads((logdir / "config.json").read_text())
    assert config["run"]["env_id"] == "Swimmer-v5" and config["run"]["preset"] == "paper"
    assert config["algo"]["n_directions"] == 2 and config["algo"]["alpha"] == 0.001  # preset, then --set
    assert config["task"] == {"env_id": "Swimmer-v5", "obs_dim": 8, "act_dim": 2, "max_episode_steps": 1000}

    rows = read_metrics(logdir)
    assert [r["iteration"] for r in rows] == [1, 2]
    assert all(REQUIRED_METRICS | {"entropy_bonus_mean"} <= set(r) for r in rows)

    policy = np.load(logdir / "policy_final.npz")
    assert policy["mu"].shape == (8, 2) and str(policy["env_id"]) == "Swimmer-v5" and str(policy["algo"]) == "meps"
    # A user runs the policy without the trainer and gets the run's final evaluation exactly.
    final = json.loads((logdir / "final_eval.json").read_text())
    assert final["iteration"] == 2 and final["eval_episode_length"] == 1000
    env = make_env("Swimmer-v5")
    obs, _ = env.reset(seed=eval_seed(1, 0))
    total, done = 0.0, False
    while not done:
        action = np.clip(((obs - policy["obs_mean"]) / policy["obs_std"]) @ policy["mu"], -1, 1)
        obs, reward, terminated, truncated, _ = env.step(action)
        total += reward
        done = terminated or truncated
    assert total == final["eval_returns"][0]
    # the final mean is scored on final_eval_episodes (10), the first of them this episode
    assert len(final["eval_returns"]) == 10 and final["eval_return"] == np.mean(final["eval_returns"])


def preset_blocks(out: str) -> dict[tuple[str, str, str], str]:
    """`meps-dist presets`' blocks by (preset, algo, task): a line naming them, then the values."""
    return {tuple(block.split()[:3]): block for block in out.strip().split("\n\n")}


def test_presets_lists_every_algorithm_for_the_paper_tasks(capsys):
    assert main(["presets"]) == 0
    out = capsys.readouterr().out
    blocks = preset_blocks(out)
    for algo in ("meps", "ars", "ves", "cmaes"):
        for task in ("HalfCheetah", "Hopper", "Swimmer", "Ant"):
            assert ("paper", algo, task) in blocks, (algo, task)
    assert "variant=V2 " in blocks[("paper", "ars", "Humanoid")]
    assert max(len(line) for line in out.splitlines()) <= 80  # an 80-column terminal
    meps = blocks[("paper", "meps", "HalfCheetah")].splitlines()
    assert meps[0] == "paper meps HalfCheetah" and meps[1].startswith("    [MEPS paper, Table II; ")
    assert any(line.startswith("    lr=0.02  n_directions=16  ") for line in meps)


def test_help_documents_every_option(capsys):
    with pytest.raises(SystemExit):
        main(["train", "--help"])
    out = capsys.readouterr().out
    for option in (
        "--algo",
        "--env",
        "--preset",
        "--seed",
        "--iterations",
        "--timesteps",
        "--logdir",
        "--executor",
        "--workers",
        "--set",
        "--overwrite",
        "policy_std",
        "step_scale",
        "nan_policy",
    ):
        assert option in out


BAD_INPUTS = [
    (["--env", "HalfCheetah-v55"], "unknown task id 'HalfCheetah-v55'. Did you mean 'HalfCheetah-v5'"),
    (["--env", "CartPole-v1"], "Discrete actions"),
    (["--env", "no_such_module:Mine-v0"], "cannot import its module 'no_such_module'"),
    (["--set", "b=20"], "top_b (b) = 20 is out of range: <= n_directions (N) = 16"),
    (["--set", "b=0"], "top_b (b) = 0 is out of range: an integer >= 1"),
    (["--set", "sigma=0"], "sigma = 0.0 is out of range: > 0"),
    (["--set", "sigma=-0.1"], "sigma = -0.1 is out of range: > 0"),
    (["--set", "v=-1"], "policy_std (v) = -1.0 is out of range: >= 0"),
    (["--set", "M=0"], "n_draws (M) = 0 is out of range: an integer >= 1"),
    (["--set", "alpha=-0.5"], "alpha = -0.5 is out of range: >= 0"),
    (["--set", "sigmaa=1"], "unknown config key 'sigmaa' for MEPSConfig. Did you mean sigma"),
    (["--set", "N=abc"], "n_directions = 'abc' is not a valid int"),
    (["--set", "nonsense"], "--set expects key=value"),
    (["--preset", "fast"], "unknown preset 'fast'; available: authors, paper, paper-literal"),
    (["--env", "Walker2d-v5", "--preset", "paper"], "preset 'paper' has no meps values for 'Walker2d-v5'"),
    (["--executor", "ray", "--ray-address", "127.0.0.1:1"], "cannot reach the Ray cluster at '127.0.0.1:1'"),
    (
        ["--set", "env.forward_reward_wieght=2"],
        "'HalfCheetah-v5' takes no keyword argument 'forward_reward_wieght'. "
        "Did you mean forward_reward_weight? It accepts: xml_file, frame_skip",
    ),
    (["--set", "env.ctrl_cost_weight=high"], "env.ctrl_cost_weight = 'high' does not fit 'HalfCheetah-v5'"),
    (["--env-kwargs", "[1, 2]"], "--env-kwargs takes a JSON object"),
    (
        ["--set", "entropy_baseline=running"],
        "entropy_baseline = 'running' is out of range: choose one of none, iteration_mean",
    ),
    (["--set", "obs_std_floor=0"], "obs_std_floor = 0.0 is out of range: a finite number > 0"),
    (["--set", "final_eval_episodes=0"], "final_eval_episodes = 0 is out of range: an integer >= 1"),
    (
        ["--set", "eval_every_steps=1000", "--set", "eval_every=2"],
        "the run evaluates by steps or by iterations, not both",
    ),
    (["--set", "eval_seeds=random"], "eval_seeds = 'random' is out of range: choose one of fixed, per_evaluation"),
    (["--set", "budget_steps=eval"], "budget_steps = 'eval' is out of range: choose one of all, training"),
    # more than one worker, or a cluster's address, means Ray (here: a cluster that is not there)
    (["--workers", "2", "--ray-address", "127.0.0.1:1"], "cannot reach the Ray cluster at '127.0.0.1:1'"),
    (["--ray-address", "notahost"], "Ray address 'notahost' is not HOST:PORT: give the head's GCS address"),
    (["--executor", "serial", "--workers", "2"], "--executor serial runs every episode in this process"),
    (["--executor", "serial", "--ray-address", "127.0.0.1:6379"], "it takes no --workers and joins no --ray-address"),
    (["--algo", "ars", "--set", "alpha=0.1"], "alpha is a setting of meps, not of this algorithm"),
    (["--set", "dealing=feed"], "the job feed was removed, for stealing left less idle wherever both were measured"),
]


@pytest.mark.parametrize("extra, message", BAD_INPUTS, ids=[m[:30] for _, m in BAD_INPUTS])
def test_bad_input_is_refused_with_a_clear_message_before_any_work(tmp_path, capsys, extra, message):
    logdir = tmp_path / "run"
    args = ["train", "--algo", "meps", "--env", "HalfCheetah-v5", "--iterations", "1", "--logdir", str(logdir)]
    # a later --env replaces the first
    assert main(args + extra) == 2
    err = capsys.readouterr().err
    assert message in err, err
    assert "Traceback" not in err
    assert not any((logdir / name).exists() for name in RUN_FILES)


def test_task_kwargs_reach_the_task_config_json_and_eval(tmp_path, capsys):
    logdir = tmp_path / "ant"
    args = [
        "train",
        "--algo",
        "ars",
        "--env",
        "Ant-v5",
        "--iterations",
        "1",
        "--logdir",
        str(logdir),
        "--set",
        "N=1",
        "--set",
        "b=1",
        "--set",
        "noise_table_size=10000",
        "--set",
        "max_episode_steps=20",
        "--set",
        "env.include_cfrc_ext_in_observation=false",
        "--env-kwargs",
        '{"healthy_z_range": [0.2, 1.0]}',
    ]
    assert main(args) == 0
    config = json.loads((logdir / "config.json").read_text())
    assert config["run"]["env_kwargs"] == {"healthy_z_range": [0.2, 1.0], "include_cfrc_ext_in_observation": False}
    assert config["task"]["obs_dim"] == 27  # without the 78 contact forces
    assert "fast MuJoCo path (ant)" in capsys.readouterr().out
    assert main(["eval", str(logdir), "--episodes", "1"]) == 0  # eval makes the task with the run's kwargs
    assert "return" in capsys.readouterr().out


def test_an_infinite_task_kwarg_survives_config_json_resume_and_eval(tmp_path, capsys):
    logdir = tmp_path / "hopper"
    base = ["--logdir", str(logdir), "--quiet", "--set", "N=1", "--set", "b=1", "--set", "noise_table_size=10000"]
    assert (
        main(
            [
                "train",
                "--algo",
                "ars",
                "--env",
                "Hopper-v5",
                "--iterations",
                "1",
                *base,
                "--set",
                "env.healthy_z_range=[0.7,inf]",
            ]
        )
        == 0
    )
    assert json.loads((logdir / "config.json").read_text())["run"]["env_kwargs"] == {"healthy_z_range": [0.7, "inf"]}
    assert main(["train", "--resume", str(logdir), "--iterations", "2", "--quiet"]) == 0
    config = json.loads((logdir / "config.json").read_text())
    assert config["run"]["env_kwargs"] == {"healthy_z_range": [0.7, "inf"]} and config["run"]["iterations"] == 2
    assert main(["eval", str(logdir), "--episodes", "1"]) == 0
    assert main(["eval", str(logdir / "policy_final.npz"), "--episodes", "1", "--env", "Hopper-v5"]) == 0
    capsys.readouterr()


def test_authors_preset_replays_the_authors_scripts(capsys):
    assert main(["presets", "--preset", "authors"]) == 0
    out = capsys.readouterr().out
    blocks = preset_blocks(out)
    assert {key[0] for key in blocks} == {"authors"} and {key[1] for key in blocks} == {"meps", "ars"}
    assert main(["presets", "--preset", "author"]) == 2
    assert "unknown preset 'author'; available: " in capsys.readouterr().err
    hopper = blocks[("authors", "meps", "Hopper")]
    for value in (
        "policy_std=0.02",
        "entropy=eq19_scalar",
        "step_scale=fixed",
        "fixed_delta_R=100.0",
        "obs_std_floor=0.1",
        "reward_shift=0.0",
        "hopper_meARS.py",
    ):
        assert value in hopper, value
    from meps_dist.config.resolve import resolve

    run, algo = resolve("meps", "Ant-v5", "authors")
    assert run.obs_std_floor == 0.1 and algo.n_draws == 1 and algo.fixed_delta_R == 200.0  # their M = 2 ran one draw
    run, _ = resolve("meps", "Ant-v5", "authors", ["obs_std_floor=0.5"])
    assert run.obs_std_floor == 0.5  # --set wins over the preset


def test_ars_v2_needs_all_directions(capsys):
    assert (
        main(["train", "--algo", "ars", "--env", "Swimmer-v5", "--set", "variant=V2", "--set", "N=4", "--set", "b=2"])
        == 2
    )
    assert "use variant V2-t for top-b" in capsys.readouterr().err


def _tiny(logdir, *extra):
    return [
        "train",
        "--algo",
        "ars",
        "--env",
        "meps_dist/LinearTarget-v0",
        "--iterations",
        "1",
        "--quiet",
        "--set",
        "noise_table_size=10000",
        "--logdir",
        str(logdir),
        *extra,
    ]


def test_finished_logdir_is_refused_unless_overwrite(tmp_path, capsys):
    logdir = tmp_path / "run"
    assert main(_tiny(logdir)) == 0
    first = (logdir / "metrics.jsonl").read_text()
    assert main(_tiny(logdir)) == 2
    assert "already holds a finished run" in capsys.readouterr().err
    assert (logdir / "metrics.jsonl").read_text() == first
    assert main(_tiny(logdir, "--overwrite")) == 0
    assert len(read_metrics(logdir)) == 1


def test_a_logdir_another_process_trains_into_is_left_alone(tmp_path, capsys):
    logdir = tmp_path / "run"
    assert main(_tiny(logdir)) == 0
    first = (logdir / "metrics.jsonl").read_text()
    holder = subprocess.Popen(
        [
            sys.executable,
            "-c",
            "import sys, time\nfrom meps_dist.engine.run_dir import RunDir\n"
            "held = RunDir(sys.argv[1])\nheld.lock()\nprint('held', flush=True)\ntime.sleep(600)",
            str(logdir),
        ],
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        assert holder.stdout.readline().strip() == "held"
        assert main(_tiny(logdir, "--overwrite")) == 2
        assert f"pid {holder.pid} on " in capsys.readouterr().err
        assert main(["train", "--resume", str(logdir), "--iterations", "2", "--quiet"]) == 2
        assert "is training into" in capsys.readouterr().err
        assert (logdir / "metrics.jsonl").read_text() == first
    finally:
        holder.kill()
        holder.wait()
    # the lock goes with the process that held it, however it ended
    assert main(["train", "--resume", str(logdir), "--iterations", "2", "--quiet"]) == 0
    assert len(read_metrics(logdir)) == 2


def test_unwritable_logdir_is_refused(tmp_path, capsys):
    blocker = tmp_path / "file"
    blocker.write_text("not a directory")
    assert main(_tiny(blocker / "run")) == 2
    assert "cannot write to logdir" in capsys.readouterr().err
    assert main(_tiny(blocker)) == 2
    assert "is a file, not a directory" in capsys.readouterr().err


def test_nan_return_stops_with_the_job_named_and_keeps_the_results(tmp_path, capsys):
    logdir = tmp_path / "run"
    args = [
        "train",
        "--algo",
        "ars",
        "--env",
        fault_task("NaNReward"),
        "--iterations",
        "3",
        "--quiet",
        "--set",
        "noise_table_size=10000",
        "--set",
        "N=8",
        "--set",
        "b=4",
        "--logdir",
        str(logdir),
    ]
    assert main(args) == 2
    err = capsys.readouterr().err
    assert "returned env_return=nan" in err and "nan_policy=skip" in err and "Traceback" not in err
    assert (logdir / "config.json").exists() and (logdir / "policy_last.npz").exists()
    assert not (logdir / "policy_final.npz").exists()
    assert np.isfinite(np.load(logdir / "policy_last.npz")["mu"]).all()


def test_an_unreachable_ray_address_fails_within_seconds(tmp_path, capsys):
    start = time.monotonic()
    assert (
        main(
            [
                "train",
                "--algo",
                "ars",
                "--env",
                "Swimmer-v5",
                "--executor",
                "ray",
                "--ray-address",
                "127.0.0.1:9",
                "--logdir",
                str(tmp_path / "run"),
            ]
        )
        == 2
    )
    assert time.monotonic() - start < 10
    assert "cannot reach the Ray cluster at '127.0.0.1:9'" in capsys.readouterr().err


def test_a_dashboard_address_is_explained(tmp_path, capsys, monkeypatch):
    monkeypatch.setenv("RAY_ADDRESS", "http://127.0.0.1:8265")
    assert (
        main(["train", "--algo", "ars", "--env", "Swimmer-v5", "--executor", "ray", "--logdir", str(tmp_path / "r")])
        == 2
    )
    assert "is the dashboard / job-submission address" in capsys.readouterr().err


def test_counts_are_taken_as_people_write_them_and_anything_else_is_refused(capsys):
    from meps_dist_cli.train import count

    assert count("1e6") == count("1_000_000") == count("1000000") == 1_000_000 and count("2.5e3") == 2500
    for text in ("1.5", "0", "-3", "many"):
        with pytest.raises(SystemExit) as stop:
            main(["train", "--algo", "ars", "--env", "Swimmer-v5", "--timesteps", text])
        assert stop.value.code == 2
        assert f"argument --timesteps: expects a whole number >= 1 (e.g. 1000000, 1_000_000 or 1e6), got {text!r}" in (
            capsys.readouterr().err
        )


def test_version_and_python_m_meps_dist(capsys):
    import meps_dist

    with pytest.raises(SystemExit) as stop:
        main(["--version"])
    assert stop.value.code == 0 and capsys.readouterr().out.strip() == f"meps-dist {meps_dist.__version__}"
    done = subprocess.run([sys.executable, "-m", "meps_dist", "--version"], capture_output=True, text=True, timeout=60)
    assert done.returncode == 0 and done.stdout.strip() == f"meps-dist {meps_dist.__version__}", done.stderr


def test_eval_of_a_file_that_is_no_policy_says_what_a_policy_is(tmp_path, capsys):
    notes = tmp_path / "notes.txt"
    notes.write_text("not a policy\n")
    assert main(["eval", str(notes)]) == 2
    err = capsys.readouterr().err
    assert "is not a meps-dist policy file: that is an .npz archive written by meps-dist train" in err, err
    assert "pickle" not in err and "Traceback" not in err


def test_a_run_leaves_no_lock_and_plot_refuses_a_key_no_run_has(tmp_path, capsys):
    logdir = tmp_path / "run"
    assert (
        main(
            [
                "train",
                "--algo",
                "ars",
                "--env",
                "meps_dist/LinearTarget-v0",
                "--iterations",
                "2",
                "--quiet",
                "--set",
                "N=2",
                "--set",
                "b=1",
                "--set",
                "noise_table_size=100000",
                "--logdir",
                str(logdir),
            ]
        )
        == 0
    )
    assert not (logdir / ".lock").exists()  # held while the run trains, gone with it
    capsys.readouterr()
    assert main(["plot", str(logdir), "-o", str(tmp_path / "p.png"), "--group-by", "algo.nope"]) == 2
    err = capsys.readouterr().err
    assert "--group-by algo.nope: no run's config.json has it" in err and "algo.lr" in err, err
    assert main(["plot", str(logdir), "-o", str(tmp_path / "p.png"), "--group-by", "algo.lr"]) == 0
