"""The user's tools: eval (with video), plot, and the progress display."""

import io
import json
import struct
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from meps_dist_cli.cli import main
from meps_dist_cli.plots import trailing_mean
from meps_dist_cli.progress import Progress

CLI = str(Path(sys.executable).parent / "meps-dist")


@pytest.fixture(scope="module")
def cheetah_run(tmp_path_factory):
    logdir = tmp_path_factory.mktemp("runs") / "hc"
    assert (
        main(
            [
                "train",
                "--algo",
                "ars",
                "--env",
                "HalfCheetah-v5",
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
    return logdir


def test_eval_reproduces_the_runs_own_evaluation(cheetah_run, capsys):
    assert main(["eval", str(cheetah_run)]) == 0  # a logdir brings its run's seed; 10 episodes, as final_eval.json's
    out = capsys.readouterr().out
    final = json.loads((cheetah_run / "final_eval.json").read_text())
    assert len(final["eval_returns"]) == 10
    assert f"episodes: 10  return: {final['eval_return']:.1f} +/- {final['eval_return_std']:.1f}" in out
    assert "length: 1000" in out


def test_eval_reproduces_a_final_evaluation_on_seeds_of_its_own(tmp_path, capsys):
    """eval_seeds = per_evaluation: the final mean's episodes are keyed by the iteration after the
    last, and `meps-dist eval LOGDIR` plays those, not the fixed evaluation seeds."""
    logdir = tmp_path / "run"
    assert (
        main(
            [
                "train",
                "--algo",
                "ars",
                "--env",
                "Swimmer-v5",
                "--iterations",
                "2",
                "--logdir",
                str(logdir),
                "--quiet",
                "--set",
                "max_episode_steps=20",
                "--set",
                "N=2",
                "--set",
                "b=1",
                "--set",
                "noise_table_size=100000",
                "--set",
                "final_eval_episodes=4",
                "--set",
                "eval_seeds=per_evaluation",
            ]
        )
        == 0
    )
    final = json.loads((logdir / "final_eval.json").read_text())
    capsys.readouterr()
    assert main(["eval", str(logdir)]) == 0
    assert (
        f"episodes: 4  return: {final['eval_return']:.1f} +/- {final['eval_return_std']:.1f}" in capsys.readouterr().out
    )
    from meps_dist.engine.evaluation import evaluate_policy, load_policy

    policy = load_policy(logdir)
    assert [r for r, _ in evaluate_policy(policy, 4, 1, max_episode_steps=20, iteration=2)] == final["eval_returns"]
    assert [r for r, _ in evaluate_policy(policy, 4, 1, max_episode_steps=20)] != final["eval_returns"]


def test_final_eval_episodes_is_settable_on_resume_and_eval_plays_them(tmp_path, capsys):
    """final_eval.json holds final_eval_episodes episodes, a resume may change how many, and
    `meps-dist eval LOGDIR` plays that many by default, with the same returns."""
    logdir = tmp_path / "run"
    assert (
        main(
            [
                "train",
                "--algo",
                "ars",
                "--env",
                "Swimmer-v5",
                "--iterations",
                "1",
                "--logdir",
                str(logdir),
                "--quiet",
                "--set",
                "max_episode_steps=20",
                "--set",
                "N=2",
                "--set",
                "b=1",
                "--set",
                "noise_table_size=100000",
                "--set",
                "final_eval_episodes=3",
            ]
        )
        == 0
    )
    assert len(json.loads((logdir / "final_eval.json").read_text())["eval_returns"]) == 3
    assert (
        main(["train", "--resume", str(logdir), "--iterations", "2", "--quiet", "--set", "final_eval_episodes=4"]) == 0
    )
    final = json.loads((logdir / "final_eval.json").read_text())
    assert final["iteration"] == 2 and len(final["eval_returns"]) == 4
    capsys.readouterr()
    assert main(["eval", str(logdir)]) == 0
    out = capsys.readouterr().out
    assert f"episodes: 4  return: {final['eval_return']:.1f} +/- {final['eval_return_std']:.1f}" in out


def test_eval_renders_a_video_whose_frames_change(cheetah_run, tmp_path):
    video = tmp_path / "hc.mp4"
    proc = subprocess.run(
        [
            CLI,
            "eval",
            str(cheetah_run / "policy_final.npz"),
            "--episodes",
            "2",
            "--max-episode-steps",
            "25",
            "--video",
            str(video),
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stderr
    assert "episodes: 2" in proc.stdout and "video:" in proc.stdout
    import imageio.v2 as imageio

    reader = imageio.get_reader(video)
    frames = [frame for frame in reader]
    reader.close()
    assert len(frames) == 26  # the reset frame and one per step of the first episode
    assert frames[0].shape == (240, 320, 3)
    assert np.abs(frames[0].astype(int) - frames[-1].astype(int)).mean() > 1.0


def test_eval_of_a_policy_for_another_task_says_so(cheetah_run, capsys):
    assert main(["eval", str(cheetah_run), "--env", "Swimmer-v5"]) == 2
    err = capsys.readouterr().err
    assert "maps 17 observations to 6 actions, but 'Swimmer-v5' observes 8 and acts with 2" in err
    assert main(["eval", str(cheetah_run / "nothing.npz")]) == 2
    assert "no policy at" in capsys.readouterr().err
    assert main(["eval", str(cheetah_run), "--max-episode-steps", "0"]) == 2
    assert "--max-episode-steps must be >= 1, got 0" in capsys.readouterr().err


def _png_size(path: Path) -> tuple[int, int]:
    header = path.read_bytes()[:24]
    assert header[:8] == b"\x89PNG\r\n\x1a\n"
    return struct.unpack(">II", header[16:24])


def test_plot_draws_runs_grouped_by_algorithm_and_task(tmp_path, capsys):
    for algo in ("meps", "ars"):
        for seed in (1, 2):
            assert (
                main(
                    [
                        "train",
                        "--algo",
                        algo,
                        "--env",
                        "meps_dist/LinearTarget-v0",
                        "--iterations",
                        "12",
                        "--quiet",
                        "--seed",
                        str(seed),
                        "--set",
                        "noise_table_size=100000",
                        "--logdir",
                        str(tmp_path / f"{algo}-{seed}"),
                    ]
                )
                == 0
            )
    out = tmp_path / "fig.png"
    assert main(["plot", str(tmp_path), "-o", str(out), "--smooth", "3", "--x", "timesteps"]) == 0
    assert "plotted 4 runs of 1 tasks" in capsys.readouterr().out
    width, height = _png_size(out)
    assert width > 300 and height > 200 and out.stat().st_size > 10_000


def test_plot_of_a_directory_without_runs_says_so(tmp_path, capsys):
    assert main(["plot", str(tmp_path), "-o", str(tmp_path / "f.png")]) == 2
    assert "no runs found under" in capsys.readouterr().err
    assert not (tmp_path / "f.png").exists()


def test_trailing_mean_is_right_aligned():
    np.testing.assert_allclose(trailing_mean(np.array([1.0, 3.0, 5.0, 7.0]), 2), [1.0, 2.0, 4.0, 6.0])


ROW = {
    "iteration": 5,
    "timesteps": 500,
    "eval_return": 1.5,
    "train_return_mean": 1.0,
    "train_return_max": 2.0,
    "steps_per_s": 100.0,
}


def test_progress_draws_a_bar_on_a_terminal_and_lines_elsewhere():
    tty = io.StringIO()
    Progress(10, None, stream=tty, tty=True).update(ROW)
    assert tty.getvalue().startswith("\r[############............]  50% iter     5")
    plain = io.StringIO()
    progress = Progress(10, None, stream=plain, tty=False, every_s=3600)
    progress.update(ROW)
    progress.update(dict(ROW, iteration=6))  # within every_s: not printed
    progress.update(dict(ROW, iteration=10))  # the last: printed
    lines = plain.getvalue().splitlines()
    assert len(lines) == 2 and "iter     5" in lines[0] and "iter    10" in lines[1] and "\r" not in plain.getvalue()
    quiet = io.StringIO()
    Progress(10, None, stream=quiet, quiet=True).update(ROW)
    assert quiet.getvalue() == ""
