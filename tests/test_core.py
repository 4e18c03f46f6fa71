"""Closed-form tests of the numpy core: noise table, seeds, running statistics, entropy, rollout."""

import math
import pickle

import numpy as np
import pytest

from meps_dist.core.entropy import entropy_sum, gaussian_policy_entropy
from meps_dist.core.envs import make_env
from meps_dist.core.messages import RolloutContext, RolloutJob
from meps_dist.core.noise import NoiseTable
from meps_dist.core.policy import policy_theta
from meps_dist.core.rollout import run_jobs
from meps_dist.core.sims import make_sims
from meps_dist.core.running_stats import ObsStats, merge_all
from meps_dist.core.seeding import eval_seed, generator, rollout_seeds


def test_noise_table_is_a_pure_function_of_its_seed():
    a, b, c = NoiseTable(7, 10_000), NoiseTable(7, 10_000), NoiseTable(8, 10_000)
    assert a.table.dtype == np.float32
    assert np.array_equal(a.table, b.table)
    assert not np.array_equal(a.table, c.table)
    assert np.array_equal(a.get(123, 50), a.table[123:173])
    assert abs(float(a.table.mean())) < 0.05 and abs(float(a.table.std()) - 1) < 0.05
    with pytest.raises(IndexError):
        a.get(9_990, 50)
    offsets = a.sample_offsets(generator(1, 0, 0), 50, 1000)
    assert offsets.min() >= 0 and offsets.max() <= 10_000 - 50


def test_seed_plan_depends_only_on_its_keys():
    assert rollout_seeds(1, 3, 17) == rollout_seeds(1, 3, 17)
    assert len({rollout_seeds(1, 3, j) for j in range(100)}) == 100
    assert rollout_seeds(1, 3, 17) != rollout_seeds(2, 3, 17) != rollout_seeds(1, 4, 17)
    assert eval_seed(1, 0) == eval_seed(1, 0) != eval_seed(1, 1)
    assert np.array_equal(generator(5, 0, 2).standard_normal(4), generator(5, 0, 2).standard_normal(4))


def test_merged_running_statistics_equal_whole_batch_statistics():
    rng = np.random.default_rng(0)
    batches = [rng.normal(loc=100.0, scale=3.0, size=(n, 5)) for n in (1, 7, 250, 3, 40)]
    merged = merge_all(ObsStats.empty(5), (ObsStats.from_batch(b) for b in batches))
    whole = np.concatenate(batches)
    assert merged.count == len(whole)
    np.testing.assert_allclose(merged.mean, whole.mean(axis=0), rtol=1e-12)
    np.testing.assert_allclose(merged.var, whole.var(axis=0), rtol=1e-9)
    mean, std = merged.normaliser()
    np.testing.assert_allclose(std, whole.std(axis=0), rtol=1e-9)
    # The same deltas in the same order give the same bits.
    again = merge_all(ObsStats.empty(5), (ObsStats.from_batch(b) for b in batches))
    assert np.array_equal(again.mean, merged.mean) and np.array_equal(again.m2, merged.m2)


def test_normaliser_is_identity_before_data_and_zeroes_constant_features():
    mean, std = ObsStats.empty(3).normaliser()
    assert np.array_equal(mean, np.zeros(3)) and np.array_equal(std, np.ones(3))
    stats = ObsStats.from_batch(np.array([[1.0, 5.0, 0.0], [3.0, 5.0, 2.0]]))
    mean, std = stats.normaliser()
    assert np.isinf(std[1])
    s = (np.array([2.0, 5.0, 1.0]) - mean) / std
    assert s[1] == 0.0


def test_obs_std_floor_raises_small_stds_and_still_zeroes_constant_features():
    stats = ObsStats.from_batch(np.array([[1.0, 5.0, 0.0], [1.1, 5.0, 2.0]]))  # stds 0.05, 0, 1
    _, std = stats.normaliser(0.1)  # the MEPS authors' variance floor of 1e-2
    assert std[0] == 0.1 and np.isinf(std[1]) and std[2] == 1.0
    _, default = stats.normaliser()
    assert default[0] == pytest.approx(0.05) and np.isinf(default[1])


def _knn_entropy(samples: np.ndarray) -> float:
    """Kozachenko-Leonenko nearest-neighbour estimate of differential entropy (nats)."""
    count, dim = samples.shape
    nearest = np.empty(count)
    for start in range(0, count, 500):
        block = samples[start : start + 500]
        dist = np.sqrt(((block[:, None, :] - samples[None, :, :]) ** 2).sum(-1))
        dist[np.arange(len(block)), np.arange(start, start + len(block))] = np.inf
        nearest[start : start + 500] = dist.min(axis=1)
    euler_gamma = 0.5772156649015329
    log_unit_ball = dim / 2 * math.log(math.pi) - math.lgamma(dim / 2 + 1)
    digamma_count = math.log(count) - 1 / (2 * count)
    return digamma_count + euler_gamma + log_unit_ball + dim * float(np.mean(np.log(nearest)))


def test_entropy_formula_matches_monte_carlo_of_the_action_distribution():
    rng = np.random.default_rng(42)
    m, n, v = 4, 3, 0.3
    mu = rng.normal(size=(m, n))
    s = rng.normal(size=m)
    thetas = mu + v * rng.standard_normal((4000, m, n))
    actions = np.einsum("kmn,m->kn", thetas, s)
    # eq. 14: the action covariance is v^2 (s^T s) I_n
    np.testing.assert_allclose(np.cov(actions.T), v**2 * (s @ s) * np.eye(n), atol=0.08 * v**2 * (s @ s))
    exact = float(gaussian_policy_entropy(v, s, n, "exact"))
    assert abs(_knn_entropy(actions) - exact) < 0.08
    # eq. 19 drops the constants and the factor 1/2 of eq. 15
    const = n / 2 + n / 2 * math.log(2 * math.pi)
    assert float(gaussian_policy_entropy(v, s, n, "eq19")) == pytest.approx(2 * (exact - const))
    assert float(gaussian_policy_entropy(v, s, n, "eq19_scalar")) == pytest.approx(2 * (exact - const) / n)


@pytest.mark.parametrize("mode", ["eq19", "eq19_scalar", "exact"])
def test_entropy_sum_equals_sum_of_per_step_terms(mode):
    rng = np.random.default_rng(1)
    states = rng.normal(size=(25, 6))
    per_step = gaussian_policy_entropy(0.01, states, 2, mode)
    total = entropy_sum(mode, 0.01, 2, 25, float(np.log((states**2).sum(axis=1)).sum()))
    assert total == pytest.approx(float(per_step.sum()), rel=1e-12)


def test_policy_theta_builds_mu_plus_noise_plus_draw():
    mu = np.arange(6.0).reshape(3, 2)
    noise = np.ones(6, dtype=np.float32)
    base = policy_theta(mu, noise, -1, 0.5, None, 0.0, 0)
    np.testing.assert_array_equal(base, mu - 0.5)
    drawn = policy_theta(mu, noise, +1, 0.5, None, 0.1, draw_seed=9)
    again = policy_theta(mu, noise, +1, 0.5, None, 0.1, draw_seed=9)
    assert np.array_equal(drawn, again)
    assert 0 < np.abs(drawn - (mu + 0.5)).max() < 0.5
    explicit = policy_theta(mu, None, 0, 0.0, np.zeros(6), 0.0, 0)
    np.testing.assert_array_equal(explicit, np.zeros((3, 2)))


def test_rollout_on_mujoco_counts_steps_and_returns_the_env_return():
    sims = make_sims(lambda: make_env("Swimmer-v5"))
    ctx = RolloutContext(0, np.zeros((8, 2)), 0.0, np.zeros(8), np.ones(8))
    (out,) = run_jobs(sims, NoiseTable(0, 1000), ctx, [RolloutJob(0, 0, -1, 0, None, 0.0, draw_seed=0, env_seed=3)])
    assert out.steps == 1000 and out.obs_stats.count == 1000
    # the same seed and actions give the same return as plain gymnasium stepping
    env = make_env("Swimmer-v5")
    obs, _ = env.reset(seed=3)
    total = 0.0
    for _ in range(1000):
        obs, reward, terminated, truncated, _ = env.step(np.zeros(2))
        total += reward
        if terminated or truncated:
            break
    assert out.env_return == total
    env.close()


def test_run_job_result_is_scalars_and_a_picklable_stats_delta():
    sims = make_sims(lambda: make_env("Hopper-v5"))
    table = NoiseTable(0, 10_000)
    ctx = RolloutContext(0, np.zeros((11, 3)), 0.05, np.zeros(11), np.ones(11), reward_shift=1.0)
    job = RolloutJob(0, 0, 100, +1, None, 0.01, draw_seed=4, env_seed=5)
    (result,) = run_jobs(sims, table, ctx, [job])
    assert result.steps < 1000  # a random Hopper falls
    assert result.shaped_return == pytest.approx(result.env_return - result.steps)
    assert result.entropy_sum != 0.0 and result.obs_stats.count == result.steps
    restored = pickle.loads(pickle.dumps(result))
    assert restored.env_return == result.env_return
    assert np.array_equal(restored.obs_stats.m2, result.obs_stats.m2)
    # a training job without seeds gets them from the seed plan, on the worker
    plain = RolloutJob(3, 0, 100, +1, None, 0.01)
    assert plain.seeds(7, 2) == rollout_seeds(7, 2, 3)
    sims.close()


def test_the_fixed_cost_task_sleeps_its_step_and_refuses_a_negative_one():
    """meps_dist/FixedCost-v0 (experiments/engineering/bench_scale.py): a step costs step_s of wall time and no CPU."""
    import time

    import gymnasium as gym

    import meps_dist.envs  # noqa: F401 - registers it

    env = gym.make("meps_dist/FixedCost-v0", step_s=0.02)
    env.reset(seed=0)
    wall, cpu = time.perf_counter(), time.process_time()
    for _ in range(5):
        _, reward, terminated, truncated, _ = env.step(env.action_space.sample())
    assert time.perf_counter() - wall >= 0.1 and time.process_time() - cpu < 0.05
    assert reward <= 0 and not terminated
    with pytest.raises(ValueError, match="step_s must be >= 0"):
        gym.make("meps_dist/FixedCost-v0", step_s=-1.0)
