"""The policy families (meps_dist/core/policy.py): the MLP's batched forward pass, MEPS's entropy
term on its last layer's input, training and resuming with it, and a trained policy loaded with
meps_dist.load_policy and run in a plain gymnasium loop."""

from __future__ import annotations

import json

import gymnasium as gym
import numpy as np
import pytest

import meps_dist
from conftest import make_learner, strip_wall_clock, train_rows
from meps_dist.config import RunConfig
from meps_dist.core.policy import PolicyShape, policy_action
from meps_dist.engine.run_dir import read_metrics
from meps_dist.errors import ConfigError
from meps_dist_cli.cli import main

MLP = ["policy=mlp", "hidden=8,5"]


@pytest.mark.parametrize("bias, activation", [(True, "tanh"), (False, "relu")])
def test_a_batch_of_rows_gives_each_row_what_it_gives_alone(bias, activation):
    """The rollouts' forward pass, every row with its own parameters: a row's action and features
    do not depend on the rows beside it, and are policy_action's (what `eval` and load_policy run)."""
    shape = PolicyShape(6, 3, "mlp", (7, 4), activation, bias)
    rng = np.random.default_rng(0)
    theta, s = rng.standard_normal((9, shape.size)), rng.standard_normal((9, 6))
    actions, features = shape.forward(theta, s)
    assert actions.shape == (9, 3) and features.shape == (9, 4)
    for row in range(9):
        alone, alone_features = shape.forward(theta[row : row + 1], s[row : row + 1])
        assert np.array_equal(alone[0], actions[row]) and np.array_equal(alone_features[0], features[row])
        assert np.array_equal(policy_action(shape, theta[row], s[row]), actions[row])
    batch = s[:6].reshape(2, 3, 6)  # observations of any batch shape (..., obs_dim)
    assert np.array_equal(policy_action(shape, theta[0], batch)[1, 2], policy_action(shape, theta[0], s[5]))
    # the layout by hand: layer after layer, weights (fan_in x fan_out) then the bias
    w1, w2, w3 = (theta[0, w : w + i * o].reshape(i, o) for w, i, o, _ in shape.layers)
    b1, b2, b3 = (theta[0, b : b + o] if b >= 0 else np.zeros(o) for _, _, o, b in shape.layers)
    f = np.tanh if activation == "tanh" else (lambda x: np.maximum(x, 0.0))
    h = f(f(s[0] @ w1 + b1) @ w2 + b2)
    np.testing.assert_allclose(actions[0], h @ w3 + b3, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(features[0], h, rtol=1e-12, atol=1e-12)
    assert shape.size == 6 * 7 + 7 * 4 + 4 * 3 + (7 + 4 + 3 if bias else 0)


def test_given_the_hidden_draws_the_action_is_gaussian_with_the_closed_form_variance():
    """Monte Carlo: with the hidden layers' parameters fixed (one draw), the last layer's weights
    and bias drawn N(mu, v^2 I) give actions of covariance v^2 (h's + 1) I, h the last layer's
    input: so the entropy term is eq. 19's with s replaced by h (log(h's + 1) per step)."""
    shape = PolicyShape(5, 2, "mlp", (6,), "tanh", True)
    rng = np.random.default_rng(1)
    theta, s, v = rng.standard_normal(shape.size), rng.standard_normal(5), 0.3
    w_last, fan_in, fan_out, _ = shape.layers[-1]
    draws = 200_000
    thetas = np.broadcast_to(theta, (draws, shape.size)).copy()
    thetas[:, w_last:] += v * rng.standard_normal((draws, shape.size - w_last))  # the last layer only
    actions, features = shape.forward(thetas, np.broadcast_to(s, (draws, 5)))
    h = features[0]
    assert np.array_equal(features, np.broadcast_to(h, features.shape))  # the hidden layers did not move
    covariance = np.cov(actions.T)
    expected = v * v * (h @ h + 1.0)
    np.testing.assert_allclose(np.diag(covariance), expected, rtol=0.02)
    assert abs(covariance[0, 1]) < 0.02 * expected
    # the entropy of that Gaussian, from the samples' covariance, against the closed form (eq. 15)
    sampled = 0.5 * np.log(np.linalg.det(2 * np.pi * np.e * covariance))
    closed = fan_out / 2 * np.log(2 * np.pi * np.e * expected)
    assert sampled == pytest.approx(closed, abs=0.03)


def test_meps_reads_its_entropy_term_on_the_last_layers_input(learner_factory):
    """A MEPS rollout's entropy sum (the `exact` reading) from the rollout engine against
    sum_t of the closed form on the features its own drawn parameters give, replayed here."""
    from meps_dist.core.envs import make_env
    from meps_dist.core.messages import RolloutJob
    from meps_dist.core.noise import NoiseTable
    from meps_dist.core.rollout import job_theta, run_jobs
    from meps_dist.core.sims import make_sims

    learner = learner_factory("meps", overrides=[*MLP, "N=2", "b=2", "M=1", "entropy=exact", "max_episode_steps=30"])
    context = learner.context(learner.strategy.rollout_needs())
    job = RolloutJob(job_id=0, candidate_id=0, noise_offset=5, sign=1, params=None, param_std=0.2)
    table = NoiseTable(learner.run.noise_seed, learner.run.noise_table_size)
    sims = make_sims(lambda: make_env("meps_dist/LinearTarget-v0", 30))
    (result,) = run_jobs(sims, table, context, [job])
    theta = job_theta(table, context, job, job.seeds(context.run_seed, context.iteration)[1])
    env = make_env("meps_dist/LinearTarget-v0", 30)
    obs, _ = env.reset(seed=job.seeds(context.run_seed, context.iteration)[0])
    shape, total, done = context.policy, 0.0, False
    n, v = shape.act_dim, job.param_std
    while not done:
        s = (obs - context.obs_mean) / context.obs_std
        action, h = shape.forward(theta[None], s[None])
        total += n / 2 * np.log(2 * np.pi * np.e * v * v * (h[0] @ h[0] + 1.0))
        obs, _, terminated, truncated, _ = env.step(np.clip(action[0], env.action_space.low, env.action_space.high))
        done = terminated or truncated
    assert result.steps == 30 and result.entropy_sum == pytest.approx(total, rel=1e-10)


@pytest.mark.parametrize(
    "algo, overrides",
    [
        ("meps", ["N=8", "b=4", "M=2"]),
        ("ars", ["N=8", "b=4"]),
        ("ves", ["N=8"]),
        ("cmaes", ["population=8", "sigma0=0.3"]),  # (pycma's first steps at the default 0.5 lose ground)
    ],
)
def test_every_algorithm_trains_an_mlp(algo, overrides):
    """Better than the first evaluation (the MLP's first action is 0, as the linear policy's) after
    20 iterations on the toy task; the mean is the MLP's flat vector."""
    learner = make_learner(algo, overrides=[*overrides, *MLP], iterations=20)
    rows = train_rows(learner)
    assert learner.strategy.mean.shape == (PolicyShape(4, 2, "mlp", (8, 5), "tanh", True).size,)
    assert max(r["eval_return"] for r in rows[-5:]) > rows[0]["eval_return"] + 5


def test_the_first_mlp_is_the_stated_one_and_the_linear_policy_starts_at_zero():
    linear = make_learner("ars", iterations=1)
    assert np.array_equal(linear.strategy.mean, np.zeros((4, 2)))
    learner, again = (make_learner("ars", overrides=MLP, iterations=1) for _ in range(2))
    mean, shape = learner.strategy.mean, learner.policy
    assert np.array_equal(mean, again.strategy.mean)  # a function of the run seed
    (w1, i1, o1, b1), (w2, i2, o2, b2), (w3, i3, o3, b3) = shape.layers
    assert mean[w1 : w1 + i1 * o1].std() == pytest.approx(1 / np.sqrt(i1), rel=0.5)
    assert np.all(mean[b1 : b1 + o1] == 0) and np.all(mean[w3:] == 0)  # biases and the last layer zero
    other = make_learner("ars", overrides=MLP, iterations=1, seed=2)
    assert not np.array_equal(other.strategy.mean, mean)


def test_an_mlp_run_resumes_exactly(tmp_path):
    short, long = tmp_path / "short", tmp_path / "long"
    args = ["--algo", "meps", "--env", "meps_dist/LinearTarget-v0", "--quiet", "--set", "N=4", "--set", "b=2"]
    args += ["--set", "noise_table_size=100000", *sum((["--set", o] for o in MLP), [])]
    assert main(["train", *args, "--iterations", "3", "--logdir", str(short)]) == 0
    assert main(["train", "--resume", str(short), "--iterations", "6", "--quiet"]) == 0
    assert main(["train", *args, "--iterations", "6", "--logdir", str(long)]) == 0
    assert np.array_equal(np.load(short / "policy_final.npz")["mu"], np.load(long / "policy_final.npz")["mu"])
    assert strip_wall_clock(read_metrics(short)) == strip_wall_clock(read_metrics(long))
    assert json.loads((short / "config.json").read_text())["run"]["policy"] == "mlp"


def test_a_loaded_policy_runs_in_a_plain_gymnasium_loop_and_scores_what_the_run_scored(tmp_path):
    """meps_dist.load_policy and act(obs) in the user's own loop, with no engine and no Ray: the
    returns of the run's final 100-episode score, episode by episode (the same seeds)."""
    result = meps_dist.train(
        "ars", "Hopper-v5", iterations=2, logdir=str(tmp_path / "run"), N=4, b=2, policy="mlp", hidden=(16,),
        noise_table_size=100_000, final_eval_episodes=3,
    )  # fmt: skip
    policy = meps_dist.load_policy(result.logdir)
    assert policy.policy.describe().startswith("mlp 11 -> 16 -> 3") and policy.env_id == "Hopper-v5"
    from meps_dist.core.seeding import eval_seed

    env = gym.make("Hopper-v5")
    returns = []
    for episode in range(3):
        obs, _ = env.reset(seed=eval_seed(1, episode))
        total, done = 0.0, False
        while not done:
            obs, reward, terminated, truncated, _ = env.step(policy.act(obs))
            total += reward
            done = terminated or truncated
        returns.append(total)
    env.close()
    assert np.mean(returns) == pytest.approx(result.final_eval["eval_return"], rel=1e-9)
    assert np.all(np.abs(policy.act(np.full(11, 1e6))) <= 1.0)  # clipped into Hopper's bounds


def test_a_policy_read_from_a_checkpoint_keeps_its_shape_bounds_and_clipping(tmp_path):
    """A run that has no policy file yet (in progress) is loaded from its latest checkpoint, which
    records the family and the action bounds; act() clips as the run did (clip_actions)."""
    for policy, clip in ((MLP, True), ([], False), ([], True)):
        logdir = tmp_path / f"{len(policy)}-{clip}"
        args = ["train", "--algo", "ars", "--env", "meps_dist/LinearTarget-v0", "--iterations", "2", "--quiet"]
        sets = ["N=2", "b=1", "noise_table_size=100000", "checkpoint_every=1", f"clip_actions={clip}", *policy]
        assert main([*args, "--logdir", str(logdir), *sum((["--set", o] for o in sets), [])]) == 0
        final = meps_dist.load_policy(logdir)
        (logdir / "policy_final.npz").unlink()
        from_checkpoint = meps_dist.load_policy(logdir)
        assert from_checkpoint.source.name.startswith("ckpt_") and from_checkpoint.policy == final.policy
        assert np.array_equal(from_checkpoint.act_high, final.act_high) and final.act_high is not None
        far = np.array([1e6, -1e6, 1e6, -1e6])  # (a linear policy's action there is far out of bounds)
        assert np.array_equal(from_checkpoint.act(far), final.act(far))
        inside = bool(np.all((final.act_low <= final.act(far)) & (final.act(far) <= final.act_high)))
        assert inside if clip or policy else not inside


def test_a_policy_file_that_does_not_fit_together_is_named_not_half_read(tmp_path):
    from meps_dist.errors import LogdirError

    path = tmp_path / "flat.npz"
    task, algo = np.array("meps_dist/LinearTarget-v0"), np.array("ars")
    np.savez(path, mu=np.zeros(8), obs_mean=np.zeros(4), obs_std=np.ones(4), env_id=task, algo=algo)
    with pytest.raises(LogdirError, match="no action size"):  # a flat mu and no shape recorded
        meps_dist.load_policy(path)
    shape = PolicyShape(4, 2, "mlp", (3,), "tanh", True).to_json()
    np.savez(path, mu=np.zeros(7), obs_mean=np.zeros(4), obs_std=np.ones(4), env_id=task, algo=algo,
             policy=np.array(json.dumps(shape)))  # fmt: skip
    with pytest.raises(LogdirError, match=r"its mu has shape \(7,\), not the mlp 4 -> 3 -> 2"):
        meps_dist.load_policy(path)


def test_cmaes_may_keep_a_diagonal_covariance_for_a_large_policy():
    samplers = {}
    for diagonal in ("true", "false"):
        overrides = ["population=8", "sigma0=0.3", f"diagonal={diagonal}", *MLP]
        learner = make_learner("cmaes", overrides=overrides, iterations=2)
        train_rows(learner)
        samplers[diagonal] = type(learner.strategy.es.sm).__name__  # pycma's: no full covariance kept
    assert samplers == {"true": "GaussStandardConstant", "false": "GaussFullSampler"}


def test_a_policy_file_from_before_policy_families_loads_as_the_linear_policy(tmp_path):
    path = tmp_path / "policy_final.npz"
    mu, mean, std = np.arange(8.0).reshape(4, 2), np.ones(4), 2 * np.ones(4)
    task = np.array("meps_dist/LinearTarget-v0")
    np.savez(path, mu=mu, obs_mean=mean, obs_std=std, env_id=task, algo=np.array("ars"))
    policy = meps_dist.load_policy(path)
    assert policy.policy.linear and policy.policy.param_shape == (4, 2)
    obs = np.array([3.0, 1.0, -1.0, 5.0])
    assert np.array_equal(policy.act(obs, clip=False), ((obs - mean) / std) @ mu)


@pytest.mark.parametrize(
    "setting, message",
    [
        ("policy=cnn", "policy"),
        ("hidden=0", "layer sizes >= 1"),
        ("hidden=64,x", "layer sizes >= 1"),
        ("activation=sigmoid", "activation"),
        ("hidden=32", "hidden is a setting of the mlp policy; add --set policy=mlp"),
        ("activation=relu", "activation is a setting of the mlp policy"),
        ("hidden=²", "layer sizes >= 1"),
    ],
)
def test_a_bad_policy_setting_is_refused_with_what_it_takes(setting, message):
    with pytest.raises(ConfigError, match=message):
        make_learner("ars", overrides=[setting], iterations=1)


def test_the_policy_settings_are_documented_and_the_linear_policy_is_the_default():
    assert RunConfig().policy == "linear" and RunConfig(hidden="64, 64").policy == "linear"  # (the default sizes)
    assert RunConfig(policy="mlp", hidden="32").policy_shape(3, 1).describe() == (
        "mlp 3 -> 32 -> 1 (tanh, biases; 161 parameters)"
    )
