"""Checkpoints and exact resume: a run killed by a real SIGTERM and resumed gives the same mu and
the same metrics rows as a run that was never interrupted, for every algorithm."""

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

from meps_dist.algorithms import ALGORITHMS
from meps_dist_cli.cli import main
from meps_dist.engine.checkpoint import checkpoint_files
from meps_dist.engine.learner import WALL_CLOCK_FIELDS
from meps_dist.engine.run_dir import read_metrics
from meps_dist.observe.tensorboard import SCALAR_TAGS

CLI = str(Path(sys.executable).parent / "meps-dist")
# the toy task with long episodes: an iteration takes a tenth of a second or more, so that a signal
# sent after the fifth lands well before the tenth
BASE = ["--env", "meps_dist/LinearTarget-v0", "--set", "noise_table_size=100000", "--set", "max_episode_steps=800"]
ALGO_SETS = {"meps": ["N=8", "b=4"], "ars": ["N=8", "b=4"], "ves": ["N=8"], "cmaes": ["population=16"]}


def train_args(algo, logdir, iterations, *extra):
    sets = sum((["--set", s] for s in ALGO_SETS[algo]), [])
    return ["train", "--algo", algo, *BASE, *sets, "--iterations", str(iterations), "--logdir", str(logdir), *extra]


def strip(rows):
    return [{k: v for k, v in r.items() if k not in WALL_CLOCK_FIELDS} for r in rows]


# A real SIGTERM on the serial executor (ARS; CMA-ES, whose state is pycma's own object) and on Ray;
# every algorithm's state across a checkpoint is test_resume_extends_a_finished_run_exactly's.
@pytest.mark.parametrize("algo, executor", [("ars", "serial"), ("cmaes", "serial"), ("ars", "ray")])
def test_sigterm_then_resume_equals_an_uninterrupted_run(tmp_path, capsys, algo, executor):
    straight, interrupted = tmp_path / "straight", tmp_path / "interrupted"
    assert main([*train_args(algo, straight, 10), "--quiet"]) == 0  # the reference, in this process

    # checkpoint_every is large: the only checkpoint is the one the signal makes. On Ray, the
    # trainer's handler must survive ray.init's own (which would exit at once)
    proc = subprocess.Popen(
        [
            CLI,
            *train_args(
                algo, interrupted, 10, "--set", "checkpoint_every=1000", "--executor", executor, "--workers", "1"
            ),
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline:
        if (interrupted / "metrics.jsonl").exists() and len(read_metrics(interrupted)) >= 5:
            break
        time.sleep(0.02)
    proc.send_signal(signal.SIGTERM)
    out, err = proc.communicate(timeout=120)
    assert proc.returncode == 128 + signal.SIGTERM, err
    stopped_at = len(read_metrics(interrupted))
    assert 5 <= stopped_at < 10, "the signal came too late to interrupt the run"
    assert f"stopped by SIGTERM after iteration {stopped_at}" in err
    assert [p.name for p in checkpoint_files(interrupted)] == [f"ckpt_{stopped_at:08d}.pkl"]
    assert not (interrupted / "policy_final.npz").exists() and (interrupted / "policy_last.npz").exists()

    capsys.readouterr()
    assert main(["train", "--resume", str(interrupted)]) == 0  # (in this process: the signal is what needed one)
    assert f"resuming {interrupted} from ckpt_{stopped_at:08d}.pkl" in capsys.readouterr().out

    a, b = np.load(straight / "policy_final.npz"), np.load(interrupted / "policy_final.npz")
    for key in ("mu", "obs_mean", "obs_std"):
        assert np.array_equal(a[key], b[key]), key
    assert strip(read_metrics(straight)) == strip(read_metrics(interrupted))
    assert not (interrupted / "policy_last.npz").exists()

    # TensorBoard shows each iteration once, with metrics.jsonl's values
    events = EventAccumulator(str(interrupted))
    events.Reload()
    rows = read_metrics(interrupted)
    for key in ("eval_return", "train_return_mean", "mu_norm", "iteration"):
        scalars = events.Scalars(SCALAR_TAGS[key])
        assert [s.step for s in scalars] == [r["timesteps"] for r in rows], key
        np.testing.assert_allclose([s.value for s in scalars], [r[key] for r in rows], rtol=1e-6)


def test_tensorboard_has_the_tags_the_config_and_hparams(tmp_path):
    logdir = tmp_path / "run"
    assert main(train_args("meps", logdir, 3, "--quiet")) == 0
    events = EventAccumulator(str(logdir))
    events.Reload()
    tags = set(events.Tags()["scalars"])
    required = {
        "eval/return",
        "train/return_mean",
        "train/return_max",
        "train/return_std",
        "train/entropy_bonus",
        "train/episode_length",
        "perf/steps_per_s",
        "perf/iteration_s",
        "counts/episodes",
        "counts/iterations",
        "policy/mu_norm",
    }
    assert required <= tags, required - tags
    rows = read_metrics(logdir)
    for tag in required:
        key = next(k for k, t in SCALAR_TAGS.items() if t == tag)
        values = events.Scalars(tag)
        assert [v.step for v in values] == [r["timesteps"] for r in rows]
        np.testing.assert_allclose([v.value for v in values], [r[key] for r in rows], rtol=1e-6)
    text = events.Tensors("config/resolved")[0].tensor_proto.string_val[0].decode()
    assert "| algo.alpha | 0.1 |" in text and "| run.env_id | meps_dist/LinearTarget-v0 |" in text
    assert set(events.PluginTagToContent("hparams")) == {"_hparams_/experiment", "_hparams_/session_start_info"}


def test_periodic_checkpoints_keep_the_last_few(tmp_path):
    logdir = tmp_path / "run"
    assert (
        main(train_args("ars", logdir, 7, "--quiet", "--set", "checkpoint_every=2", "--set", "keep_checkpoints=2")) == 0
    )
    assert [p.name for p in checkpoint_files(logdir)] == ["ckpt_00000007.pkl", "ckpt_00000006.pkl"]


@pytest.mark.parametrize("algo", list(ALGORITHMS))
def test_resume_extends_a_finished_run_exactly(tmp_path, algo):
    """Every algorithm's state (mu, pycma's object, ...) and the normaliser across a checkpoint."""
    short, long = tmp_path / "short", tmp_path / "long"
    quick = ("--quiet", "--set", "max_episode_steps=100")  # (the last --set of a key wins)
    assert main(train_args(algo, short, 3, *quick)) == 0
    assert main(["train", "--resume", str(short), "--quiet"]) == 2  # already finished
    assert main(["train", "--resume", str(short), "--iterations", "6", "--quiet"]) == 0
    assert main(train_args(algo, long, 6, *quick)) == 0
    assert np.array_equal(np.load(short / "policy_final.npz")["mu"], np.load(long / "policy_final.npz")["mu"])
    assert strip(read_metrics(short)) == strip(read_metrics(long))


def test_resume_extends_a_run_that_evaluates_by_steps_exactly(tmp_path):
    """The held-out protocol's settings: an evaluation due by training steps (its schedule is in the
    checkpoint), seeds per evaluation, the budget in training steps."""
    short, long = tmp_path / "short", tmp_path / "long"
    protocol = [
        "--set",
        "max_episode_steps=100",
        "--set",
        "eval_every_steps=3000",
        "--set",
        "eval_seeds=per_evaluation",
        "--set",
        "budget_steps=training",
        "--set",
        "eval_episodes=2",
        "--set",
        "final_eval_episodes=3",
        "--quiet",
    ]
    assert main(train_args("ars", short, 3, *protocol)) == 0
    assert main(["train", "--resume", str(short), "--iterations", "6", "--quiet"]) == 0
    assert main(train_args("ars", long, 6, *protocol)) == 0
    rows = strip(read_metrics(long))
    scored = [r["eval_return"] is not None for r in rows]
    assert True in scored[3:] and False in scored  # the resumed part evaluates, and not every iteration does
    assert strip(read_metrics(short)) == rows
    assert json.loads((short / "final_eval.json").read_text()) == json.loads((long / "final_eval.json").read_text())


def test_a_corrupt_latest_checkpoint_falls_back_to_the_previous_one(tmp_path, capsys):
    logdir = tmp_path / "run"
    assert main(train_args("ars", logdir, 4, "--quiet", "--set", "checkpoint_every=2")) == 0
    latest = checkpoint_files(logdir)[0]
    latest.write_bytes(latest.read_bytes()[:100])  # as if the machine died mid-write without the rename
    with open(logdir / "metrics.jsonl", "a") as fh:
        fh.write('{"iteration": 5, "timest')  # a torn last line
    assert main(["train", "--resume", str(logdir), "--iterations", "5", "--quiet"]) == 0
    captured = capsys.readouterr()
    assert "skipped a checkpoint that does not load: ckpt_00000004.pkl" in captured.err
    assert "from ckpt_00000002.pkl" in captured.out
    assert [r["iteration"] for r in read_metrics(logdir)] == [1, 2, 3, 4, 5]


RESUME_ERRORS = [
    ("missing", "no run to resume at"),
    ("empty", "holds no meps-dist run (no config.json)"),
    ("corrupt-config", "config.json in"),
    ("no-checkpoint", "no usable checkpoint in"),
    ("other-algo", "is a ars run on meps_dist/LinearTarget-v0, not meps on meps_dist/LinearTarget-v0"),
    ("with-set", "--resume continues a run as it was configured"),
    ("bad-timeout", "worker_timeout_s = inf is out of range: a finite number of seconds > 0"),
]


@pytest.mark.parametrize("case, message", RESUME_ERRORS, ids=[c for c, _ in RESUME_ERRORS])
def test_bad_resume_says_which_and_why(tmp_path, capsys, case, message):
    logdir = tmp_path / "run"
    extra = []
    if case != "missing":
        logdir.mkdir()
    if case in ("corrupt-config", "no-checkpoint", "other-algo", "with-set", "bad-timeout"):
        assert main(train_args("ars", logdir, 2, "--quiet")) == 0
        capsys.readouterr()
    if case == "corrupt-config":
        (logdir / "config.json").write_text("{ not json")
    if case == "no-checkpoint":
        for path in checkpoint_files(logdir):
            path.unlink()
    if case == "other-algo":
        extra = ["--algo", "meps"]
    if case == "with-set":
        extra = ["--set", "sigma=1"]
    if case == "bad-timeout":
        extra = ["--set", "worker_timeout_s=inf"]
    assert main(["train", "--resume", str(logdir), "--iterations", "4", *extra]) == 2
    err = capsys.readouterr().err
    assert message in err, err
    assert "Traceback" not in err


def test_resume_may_change_what_happens_on_errors(tmp_path):
    logdir = tmp_path / "run"
    assert main(train_args("ars", logdir, 2, "--quiet")) == 0
    assert main(["train", "--resume", str(logdir), "--iterations", "3", "--quiet", "--set", "nan_policy=skip"]) == 0
    assert json.loads((logdir / "config.json").read_text())["run"]["nan_policy"] == "skip"


def test_a_kill_after_a_checkpoint_resumes_from_it_whatever_rows_came_after(tmp_path):
    """SIGKILL at iteration 7 of a run checkpointing every 5: rows 6 and (torn) 7 outlive the
    checkpoint of iteration 5. The checkpoint is the one source: resume drops both and rewrites them."""
    reference, killed = tmp_path / "reference", tmp_path / "killed"
    for logdir in (reference, killed):
        assert main(train_args("ars", logdir, 7, "--quiet", "--set", "checkpoint_every=5")) == 0
    # what the kill leaves: no final checkpoint, policy or evaluation; a torn last line
    (killed / "checkpoints" / "ckpt_00000007.pkl").unlink()
    for name in ("policy_final.npz", "final_eval.json"):
        (killed / name).unlink()
    text = (killed / "metrics.jsonl").read_text()
    (killed / "metrics.jsonl").write_text(text[: len(text) - len(text.splitlines()[-1]) // 2 - 1])
    assert [r["iteration"] for r in read_metrics(killed)] == [1, 2, 3, 4, 5, 6]
    assert main(["train", "--resume", str(killed), "--quiet"]) == 0
    assert strip(read_metrics(killed)) == strip(read_metrics(reference))
    assert np.array_equal(np.load(killed / "policy_final.npz")["mu"], np.load(reference / "policy_final.npz")["mu"])


@pytest.mark.skipif(
    sys.platform != "linux" or not hasattr(__import__("os"), "geteuid") or __import__("os").geteuid() != 0,
    reason="mounting a small tmpfs needs root on Linux (CI runs as root)",
)
def test_a_full_disk_stops_the_run_clearly_and_the_last_checkpoint_resumes_exactly(tmp_path, capsys):
    disk = tmp_path / "disk"
    disk.mkdir()
    subprocess.run(["mount", "-t", "tmpfs", "-o", "size=256k", "tmpfs", str(disk)], check=True, timeout=30)
    try:
        (disk / "filler").write_bytes(b"\0" * 160 * 1024)  # room for about 55 of the 120 iterations
        logdir = disk / "run"
        args = train_args("ars", logdir, 120, "--quiet", "--set", "checkpoint_every=2", "--set", "max_episode_steps=50")
        assert main(args) == 2
        err = capsys.readouterr().err
        assert "the disk is full" in err and f"meps-dist train --resume {logdir}" in err, err[-2000:]
        assert not list(logdir.rglob("*.tmp")), "a half-written file was left behind"
        stopped_at = read_metrics(logdir)[-1]["iteration"]
        assert 2 <= stopped_at < 120, stopped_at
        (disk / "filler").unlink()
        assert main(["train", "--resume", str(logdir), "--quiet"]) == 0
        reference = tmp_path / "reference"
        assert (
            main(
                [
                    *train_args(
                        "ars", reference, 120, "--quiet", "--set", "checkpoint_every=2", "--set", "max_episode_steps=50"
                    )
                ]
            )
            == 0
        )
        assert strip(read_metrics(logdir)) == strip(read_metrics(reference))
        assert np.array_equal(np.load(logdir / "policy_final.npz")["mu"], np.load(reference / "policy_final.npz")["mu"])
    finally:
        subprocess.run(["umount", "-l", str(disk)], timeout=30)
