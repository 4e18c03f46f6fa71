"""Checks of the experiment scripts' own logic (experiments/ are scripts, not the package)."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

EXPERIMENTS = Path(__file__).resolve().parents[1] / "experiments" / "reproduction"


def _script(name: str):
    spec = importlib.util.spec_from_file_location(name, EXPERIMENTS / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_humanoid_v1_observation_entries_map_onto_v5s():
    """ars_authors_humanoid.V5_FROM_V1: v1's 376 entries (qpos[2:], qvel, and cinert, cvel,
    qfrc_actuator, cfrc_ext whole), taken at those indices, are v5's observation, entry by entry."""
    script = _script("ars_authors_humanoid")
    env = gym.make("Humanoid-v5")
    obs, _ = env.reset(seed=3)
    env.action_space.seed(3)
    for _ in range(5):
        obs, *_ = env.step(env.action_space.sample())
    data = env.unwrapped.data
    v1 = np.concatenate(
        [data.qpos[2:], data.qvel, data.cinert.ravel(), data.cvel.ravel(), data.qfrc_actuator, data.cfrc_ext.ravel()]
    )
    assert v1.shape == (376,) and script.V5_FROM_V1.shape == obs.shape == (348,)
    np.testing.assert_array_equal(v1[script.V5_FROM_V1], obs)
    env.close()


def test_compare_at_steps_weights_rows_by_their_evaluation_episodes(tmp_path):
    """compare_at_steps.at: the last rows up to a step count that hold 10 evaluation episodes: 10
    one-episode rows of a run's curve, or one row of 100 (experiments/reproduction/ars_authors_code.py's CSV);
    a run short of the step count has no cell."""
    script = _script("compare_at_steps")
    curve = tmp_path / "curve.csv"
    curve.write_text(
        "iteration,timesteps,eval_return,train_episode_length\n"
        + "".join(f"{i},{1000 * i},{float(i)},{10.0 * i}\n" for i in range(1, 21))
    )
    rows = script.rows_of(curve)
    assert script.at(rows, 15_000) == (sum(range(6, 16)) / 10, 10.0 * sum(range(6, 16)) / 10, 15_000)
    assert script.at(rows, 30_000) is None
    theirs = [
        {"timesteps": 1000.0 * i, "eval_return": float(i), "train_episode_length": 5.0, "eval_episodes": 100.0}
        for i in (10, 20)
    ]
    assert script.at(theirs, 19_999) == (10.0, 5.0, 10_000)
    assert script.at(theirs + [{"timesteps": 25_000.0, "eval_return": 1.0, "train_episode_length": 5.0}], 25_000) == (
        (1.0 + 100 * 20.0) / 101,
        5.0,
        25_000,
    )


def test_ars_authors_start_runs_their_policy_from_iteration_0(tmp_path):
    """ars_authors_start: a file in the ARS authors' format ([W (act x obs), mean, std] as a pickled
    object array) becomes a run at iteration 0 whose policy acts as their run_policy.py does,
    W @ ((obs - mean) / std); it resumes; a policy of another shape, or a filter where the variant
    does not normalise, is refused."""
    from meps_dist.core.policy import act, normalise
    from meps_dist.engine.evaluation import load_policy
    from meps_dist.engine.run import resume, train
    from meps_dist.errors import MepsError

    script = _script("ars_authors_start")
    rng = np.random.default_rng(0)
    W, mean, std = rng.normal(size=(2, 8)), rng.normal(size=8), rng.uniform(0.5, 2.0, size=8)
    theirs = tmp_path / "lin_policy_plus.npz"
    np.savez(theirs, np.array([W, mean, std], dtype=object))
    with pytest.raises(MepsError, match="does not normalise"):  # the paper's Swimmer preset is V1
        script.start(theirs, "Swimmer-v5", tmp_path / "v1", count=1000)
    assert not (tmp_path / "v1").exists()
    logdir = script.start(theirs, "Swimmer-v5", tmp_path / "run", count=1000, overrides=["variant=V2-t"])

    policy = load_policy(logdir)
    np.testing.assert_allclose(policy.mu, W.T)
    np.testing.assert_allclose(policy.obs_mean, mean)
    np.testing.assert_allclose(policy.obs_std, std, rtol=1e-12)
    obs = rng.normal(size=8)
    np.testing.assert_allclose(
        act(policy.mu, normalise(obs, policy.obs_mean, policy.obs_std)), W @ ((obs - mean) / std)
    )

    session = resume(logdir, iterations=1, executor="serial")
    assert (session.start["iteration"], session.start["timesteps"]) == (0, 0)
    result = train(session)
    assert result.iterations == 1 and result.finished

    with pytest.raises(MepsError, match="another task"):
        script.start(theirs, "Hopper-v5", tmp_path / "hopper", count=1000)
    assert not (tmp_path / "hopper").exists()
    junk = tmp_path / "junk.npz"
    junk.write_bytes(b"not a zip")
    with pytest.raises(MepsError, match="not an ARS policy file"):
        script.start(junk, "Swimmer-v5", tmp_path / "junk", count=1000, overrides=["variant=V2-t"])

    # --overwrite over the run trained above: its checkpoints and metrics go; a V1 policy's
    # file (their NoFilter saves the scalars 0 and 1) starts a V1 run
    W1 = rng.normal(size=(2, 8))
    v1 = tmp_path / "v1_policy.npz"
    np.savez(v1, np.array([W1, 0.0, 1.0], dtype=object))
    script.start(v1, "Swimmer-v5", logdir, count=1000, overwrite=True)
    assert not (logdir / "metrics.jsonl").exists()
    session = resume(logdir, iterations=1, executor="serial")
    assert (session.start["iteration"], session.start["timesteps"]) == (0, 0)
    np.testing.assert_array_equal(load_policy(logdir).mu, W1.T)


def test_reeval_replays_a_run_and_scores_its_means_on_more_episodes(tmp_path):
    """reeval.replay: from a checkpoint, the replayed rows are the run's own (checked), the first
    scored episode is the run's own evaluation, the other episodes are those `meps-dist eval`
    plays for that mean, and the run's directory is left untouched; a replay that differs from
    metrics.jsonl, or iterations before the checkpoint, are refused."""
    import json
    import shutil

    from meps_dist.engine.evaluation import evaluate_policy, load_policy
    from meps_dist.errors import MepsError
    from meps_dist_cli.cli import main

    from conftest import SMALL_TABLE

    script = _script("reeval")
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
                "4",
                "--logdir",
                str(logdir),
                "--quiet",
                "--executor",
                "serial",
                "--set",
                "N=4",
                "--set",
                "b=2",
                "--set",
                "max_episode_steps=20",
                "--set",
                f"noise_table_size={SMALL_TABLE}",
                "--set",
                "checkpoint_every=1",
                "--set",
                "keep_checkpoints=10",
                "--set",
                "final_eval_episodes=2",
            ]
        )
        == 0
    )
    ckpts = logdir / "checkpoints"
    before = sorted((p.name, p.stat().st_mtime_ns) for p in logdir.rglob("*"))
    result = script.replay(
        str(logdir),
        str(ckpts / "ckpt_00000001.pkl"),
        [3, 4],
        3,
        executor="serial",
        threshold=0.0,
        save=str(tmp_path / "scored"),
        say=lambda *_: None,
    )
    assert sorted((p.name, p.stat().st_mtime_ns) for p in logdir.rglob("*")) == before
    rows = {r["iteration"]: r for r in map(json.loads, (logdir / "metrics.jsonl").read_text().splitlines())}
    assert [s["iteration"] for s in result["scored"]] == [3, 4]
    for s in result["scored"]:
        assert len(s["returns"]) == 3 and s["returns"][0] == rows[s["iteration"]]["eval_return"] == s["run_eval_return"]
        assert s["mean"] == pytest.approx(np.mean(s["returns"])) and s["lengths"] == [20, 20, 20]
        assert s["share_at_least_threshold"] == np.mean(np.asarray(s["returns"]) >= 0.0)

    # iteration 4 scores the mean iteration 3 ended with: checkpoint 3's, and the saved file's,
    # which `meps-dist eval` plays the same episodes for
    alone = tmp_path / "alone"
    (alone / "checkpoints").mkdir(parents=True)
    shutil.copy(logdir / "config.json", alone)
    shutil.copy(ckpts / "ckpt_00000003.pkl", alone / "checkpoints")
    saved = load_policy(tmp_path / "scored" / "policy_iter00004.npz")
    np.testing.assert_array_equal(saved.mu, load_policy(alone).mu)
    played = evaluate_policy(saved, 3, seed=1, max_episode_steps=20)
    assert [r for r, _ in played] == result["scored"][1]["returns"]
    assert sorted(p.name for p in (tmp_path / "scored").iterdir()) == ["policy_iter00003.npz", "policy_iter00004.npz"]

    # the last checkpoint: the mean the run ended with, scored with nothing to replay
    ended = json.loads((logdir / "final_eval.json").read_text())
    final = script.replay(str(logdir), str(ckpts / "ckpt_00000004.pkl"), [5], 3, executor="serial", say=lambda *_: None)
    (s,) = final["scored"]
    assert s["final"] and s["returns"][:2] == ended["eval_returns"] and s["run_eval_return"] == ended["eval_return"]
    assert s["returns"] == [r for r, _ in evaluate_policy(load_policy(logdir), 3, seed=1, max_episode_steps=20)]
    with pytest.raises(MepsError, match=r"ends at iteration 4: 5, 6 are past it .*--score 5\)"):
        script.replay(str(logdir), str(ckpts / "ckpt_00000004.pkl"), [5, 6], 3, executor="serial", say=lambda *_: None)

    with pytest.raises(MepsError, match="not a usable checkpoint"):
        script.replay(str(logdir), str(logdir / "config.json"), [2], 3, executor="serial", say=lambda *_: None)
    with pytest.raises(MepsError, match="give iterations after it"):
        script.replay(str(logdir), str(ckpts / "ckpt_00000003.pkl"), [2, 4], 3, executor="serial", say=lambda *_: None)
    lines = (logdir / "metrics.jsonl").read_text().splitlines()
    second = json.loads(lines[1])
    second["eval_return"] += 1.0
    (logdir / "metrics.jsonl").write_text("\n".join([lines[0], json.dumps(second), *lines[2:]]) + "\n")
    with pytest.raises(MepsError, match="differs from the run at iteration 2"):
        script.replay(str(logdir), str(ckpts / "ckpt_00000001.pkl"), [3], 3, executor="serial", say=lambda *_: None)


def test_humanoid_summary_thresholds_cpu_hours_and_rescored_means(tmp_path):
    """humanoid_summary: the first row at or above each threshold, its CPU-hours (wall x CPUs), the
    ARS paper's figures beside 6,000, and the means reeval.py scored on more episodes."""
    import json

    script = _script("humanoid_summary")
    run = tmp_path / "run"
    run.mkdir()
    (run / "config.json").write_text(
        json.dumps({"run": {"env_id": "Humanoid-v5", "algo": "ars", "seed": 1, "eval_episodes": 1}})
    )
    returns = [400.0, 1200.0, 900.0, 6100.0, 3000.0]
    rows = [
        {
            "iteration": i + 1,
            "timesteps": 1000 * (i + 1),
            "episodes": 10 * (i + 1),
            "train_episodes": 9 * (i + 1),
            "wall_time_s": 1800.0 * (i + 1),
            "eval_return": r,
            "eval_episode_length": 100.0,
        }
        for i, r in enumerate(returns)
    ]
    (run / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    scores = tmp_path / "reeval.json"
    scores.write_text(
        json.dumps(
            {
                "scored": [
                    {
                        "iteration": 4,
                        "timesteps": 4000,
                        "run_eval_return": 6100.0,
                        "eval_episodes": 4,
                        "mean": 3550.0,
                        "median": 3500.0,
                        "min": 1000.0,
                        "max": 6100.0,
                        "returns": [6100.0, 1000.0, 3000.0, 4100.0],
                        "full_length_share": 0.25,
                    },
                    {
                        "iteration": 6,
                        "timesteps": 5000,
                        "run_eval_return": None,
                        "eval_episodes": 2,
                        "mean": 6500.0,
                        "median": 6500.0,
                        "min": 6000.0,
                        "max": 7000.0,
                        "final": True,
                        "returns": [6000.0, 7000.0],
                        "full_length_share": 1.0,
                    },
                ]
            }
        )
    )
    out = tmp_path / "out"
    assert script.main([str(run), "--cpus", "2", "--reeval", str(scores), "-o", str(out)]) == 0
    summary = (out / "summary.md").read_text()
    assert "| 1,000 | 2 | 2,000 | 20 | 60.0 | 2.00 |  |" in summary
    assert "| 4,000 | 4 | 4,000 | 40 | 120.0 | 4.00 |  |" in summary
    assert "| 6,000 | 4 | 4,000 | 40 | 120.0 | 4.00 | 0.24 of its CPU-hours, 0.00 of its episodes |" in summary
    assert "one episode, on the run's fixed evaluation seed" in summary
    assert "| 4 | 4,000 | 6,100.0 | 4 | 3,550.0 | 3,500.0 | 1,000.0-6,100.0 | 25% | 25% |" in summary
    assert "| the final mean (after 5) | 5,000 | - | 2 | 6,500.0 | 6,500.0 | 6,000.0-7,000.0 | 100% | 100% |" in summary
    assert len((out / "curve.csv").read_text().splitlines()) == 1 + len(rows)
