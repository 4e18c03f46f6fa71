"""Update rules on hand-worked examples, and every algorithm improving a cheap objective."""

import dataclasses
import math
import os

import numpy as np
import pytest

from meps_dist.algorithms import ALGORITHMS
from meps_dist.algorithms.ars import ARS, ARSConfig
from meps_dist.algorithms.cmaes import CMAES, CMAESConfig
from meps_dist.algorithms.common import centered_ranks, top_directions
from meps_dist.algorithms.meps import MEPS, MEPSConfig
from meps_dist.algorithms.ves import VES, VESConfig
from meps_dist.algorithms.base import average_draws
from meps_dist.core.messages import Candidate, CandidateResult, RolloutResult
from meps_dist.core.noise import NoiseTable
from meps_dist.errors import ConfigError

from conftest import make_learner, train_rows


def known_table():
    """A noise table whose directions at offsets 0, 2, 4 are [1, 0], [0, 1], [2, -1]."""
    table = NoiseTable(0, 6)
    table.table = np.array([1, 0, 0, 1, 2, -1], dtype=np.float32)
    return table


CANDIDATES = [Candidate(noise_offset=o, sign=s) for o in (0, 2, 4) for s in (+1, -1)]


def results(shaped, entropy):
    """One rollout a candidate (M = 1), as the learner tells them: in job order."""
    return [RolloutResult(i, r, r, e, 1000, None) for i, (r, e) in enumerate(zip(shaped, entropy))]


# (+, -) per direction: shaped returns and entropy sums
SHAPED = [10.0, 4.0, 1.0, 6.0, 2.0, 2.0]
ENTROPY = [-20.0, -10.0, 0.0, -10.0, 0.0, 0.0]


def test_meps_update_by_hand():
    # G_e = shaped + 0.1 * entropy: dir 1 (8, 3), dir 2 (1, 5), dir 3 (2, 2).
    # b = 2 keeps dirs 1 and 2 (max 8 and 5); their returns [8, 3, 1, 5] have std sqrt(6.6875).
    config = MEPSConfig(lr=0.1, n_directions=3, top_b=2, sigma=0.5, alpha=0.1, entropy_baseline="none")
    meps = MEPS(config, (2, 1), run_seed=0, table=known_table())
    meps.tell(0, CANDIDATES, results(SHAPED, ENTROPY))
    delta_r = math.sqrt(((8 - 4.25) ** 2 + (3 - 4.25) ** 2 + (1 - 4.25) ** 2 + (5 - 4.25) ** 2) / 4)
    expected = 0.1 / (2 * delta_r) * ((8 - 3) * np.array([1, 0]) + (1 - 5) * np.array([0, 1]))
    np.testing.assert_allclose(meps.mean.ravel(), expected, rtol=1e-12)

    paper = MEPS(dataclasses.replace(config, step_scale="paper"), (2, 1), 0, known_table())
    paper.tell(0, CANDIDATES, results(SHAPED, ENTROPY))
    np.testing.assert_allclose(paper.mean.ravel(), expected / 0.5, rtol=1e-12)


def test_length_neutral_entropy_subtracts_the_iterations_mean_per_step_term():
    # Three directions, rollouts of 10, 20, 30, 40, 50 and 60 steps (M = 1). The entropy sums are
    # -2 per step except direction 2's + side, which visits states of higher entropy (-1.5 per step).
    steps = [10, 20, 30, 40, 50, 60]
    entropy = [-2.0 * t for t in steps]
    entropy[2] = -1.5 * steps[2]
    shaped = [1.0 * t for t in steps]  # a healthy reward of 1 per step
    res = [CandidateResult(i, r, r, e, t) for i, (r, e, t) in enumerate(zip(shaped, entropy, steps))]
    h_bar = sum(entropy) / sum(steps)
    config = MEPSConfig(lr=0.1, n_directions=3, top_b=3, sigma=0.5, alpha=0.1, entropy_baseline="iteration_mean")
    meps = MEPS(config, (2, 1), run_seed=0, table=known_table())
    fitness = meps.fitness(res)
    expected = np.array(shaped) + 0.1 * (np.array(entropy) - h_bar * np.array(steps))
    np.testing.assert_allclose(fitness, expected, rtol=1e-12)
    # zero-mean over the batch: the bonuses of all rollouts sum to 0
    assert float(np.sum(fitness - np.array(shaped))) == pytest.approx(0.0, abs=1e-12)
    # with alpha = 1 the literal term costs 2 a step, more than the healthy reward of 1 earns
    literal = MEPS(dataclasses.replace(config, alpha=1.0, entropy_baseline="none"), (2, 1), 0, known_table())
    neutral = MEPS(dataclasses.replace(config, alpha=1.0), (2, 1), 0, known_table())
    assert np.argmax(literal.fitness(res)) == 0  # the shortest rollout wins: falling pays
    assert np.argmax(neutral.fitness(res)) == 5  # the longest wins: staying alive pays again
    metrics = neutral.tell(
        0,
        CANDIDATES,
        [RolloutResult(r.candidate_id, r.env_return, r.shaped_return, r.entropy_sum, r.steps, None) for r in res],
    )
    assert metrics["entropy_per_step"] == pytest.approx(h_bar)
    assert metrics["entropy_bonus_per_step"] == pytest.approx(1.0 * h_bar)


def test_length_neutral_entropy_averages_m_draws_per_rollout():
    # M = 2: a candidate's entropy_sum is the mean of its draws and steps their total, so its
    # length per rollout is steps / 2; h_bar is the per-step term over all rollouts.
    res = [CandidateResult(0, 0.0, 0.0, -30.0, 20), CandidateResult(1, 0.0, 0.0, -10.0, 10)]
    config = MEPSConfig(n_directions=1, top_b=1, n_draws=2, alpha=1.0, entropy_baseline="iteration_mean")
    meps = MEPS(config, (2, 1), 0, known_table())
    h_bar = (2 * -30.0 + 2 * -10.0) / (20 + 10)
    np.testing.assert_allclose(meps.fitness(res), [-30.0 - h_bar * 10, -10.0 - h_bar * 5], rtol=1e-12)


def test_a_candidates_draws_are_averaged_in_job_order_and_a_non_finite_one_invalidates_it():
    """eq. 10: each candidate's M = 2 rollouts (consecutive jobs) averaged, their steps summed."""
    rollouts = [
        RolloutResult(0, 1.0, 0.5, -2.0, 10, None),
        RolloutResult(1, 3.0, 2.5, -4.0, 30, None),
        RolloutResult(2, 5.0, 5.0, 0.0, 7, None),
        RolloutResult(3, float("nan"), 1.0, 0.0, 3, None),
    ]
    first, second = average_draws(rollouts, 2)
    assert first == CandidateResult(0, 2.0, 1.5, -3.0, 40, True)
    assert not second.valid and second.steps == 10 and math.isnan(second.env_return) and second.shaped_return == 3.0
    assert [r.candidate_id for r in average_draws(rollouts, 1)] == [0, 1, 2, 3]
    with pytest.raises(ValueError, match="not 3 draws for each candidate"):
        average_draws(rollouts, 3)


def test_length_neutral_entropy_does_not_change_the_update_at_equal_lengths():
    # HalfCheetah and Swimmer never end early: every rollout has the same length, so the baseline
    # shifts every G_e by the same constant, which neither the ranking nor the differences see.
    res = results(SHAPED, ENTROPY)
    plain = MEPS(
        MEPSConfig(lr=0.1, n_directions=3, top_b=2, sigma=0.5, alpha=0.1, entropy_baseline="none"),
        (2, 1),
        0,
        known_table(),
    )
    neutral = MEPS(dataclasses.replace(plain.config, entropy_baseline="iteration_mean"), (2, 1), 0, known_table())
    plain.tell(0, CANDIDATES, res)
    neutral.tell(0, CANDIDATES, res)
    np.testing.assert_allclose(neutral.mean, plain.mean, rtol=1e-9)


def test_fixed_step_scale_divides_by_a_constant_instead_of_delta_r():
    config = MEPSConfig(
        lr=0.1,
        n_directions=3,
        top_b=2,
        sigma=0.5,
        alpha=0.1,
        step_scale="fixed",
        fixed_delta_R=100.0,
        entropy_baseline="none",
    )
    meps = MEPS(config, (2, 1), run_seed=0, table=known_table())
    meps.tell(0, CANDIDATES, results(SHAPED, ENTROPY))
    expected = 0.1 / (2 * 100.0) * ((8 - 3) * np.array([1, 0]) + (1 - 5) * np.array([0, 1]))
    np.testing.assert_allclose(meps.mean.ravel(), expected, rtol=1e-12)
    with pytest.raises(ConfigError, match="fixed_delta_R"):
        MEPSConfig(step_scale="fixed", fixed_delta_R=0)
    with pytest.raises(ConfigError, match="entropy_baseline"):
        MEPSConfig(entropy_baseline="running")


def test_ars_update_by_hand():
    # ARS ranks the shaped return only: dir 1 (10, 4), dir 2 (1, 6), dir 3 (2, 2); b = 2 keeps 1 and 2.
    ars = ARS(ARSConfig(variant="V2-t", lr=0.1, n_directions=3, top_b=2, sigma=0.5), (2, 1), 0, known_table())
    metrics = ars.tell(0, CANDIDATES, results(SHAPED, ENTROPY))
    kept = np.array([10.0, 1.0, 4.0, 6.0])
    delta_r = math.sqrt(((kept - kept.mean()) ** 2).mean())
    expected = 0.1 / (2 * delta_r) * ((10 - 4) * np.array([1, 0]) + (1 - 6) * np.array([0, 1]))
    np.testing.assert_allclose(ars.mean.ravel(), expected, rtol=1e-12)
    assert metrics["delta_R"] == pytest.approx(delta_r) and metrics["kept_directions"] == 2


def test_ves_update_by_hand():
    ves = VES(VESConfig(lr=0.1, n_directions=3, sigma=0.5, fitness_shaping="none"), (2, 1), 0, known_table())
    ves.tell(0, CANDIDATES, results(SHAPED, ENTROPY))
    grad = ((10 - 4) * np.array([1, 0]) + (1 - 6) * np.array([0, 1]) + 0 * np.array([2, -1])) / (2 * 0.5 * 3)
    np.testing.assert_allclose(ves.mean.ravel(), 0.1 * grad, rtol=1e-12)


def test_equal_returns_give_a_zero_step_not_nan():
    ars = ARS(ARSConfig(lr=0.1, n_directions=3, top_b=2, sigma=0.5), (2, 1), 0, known_table())
    ars.tell(0, CANDIDATES, results([5.0] * 6, [0.0] * 6))
    assert np.array_equal(ars.mean, np.zeros((2, 1)))


def test_skipped_pairs_are_left_out_of_the_update():
    ars = ARS(ARSConfig(lr=0.1, n_directions=3, top_b=2, sigma=0.5), (2, 1), 0, known_table())
    res = results(SHAPED, ENTROPY)
    res[0] = RolloutResult(0, float("nan"), float("nan"), 0.0, 3, None)
    metrics = ars.tell(0, CANDIDATES, res)
    assert np.isfinite(ars.mean).all()
    # direction 1 is dropped: the update uses directions 2 and 3 only
    kept = np.array([1.0, 2.0, 6.0, 2.0])
    expected = 0.1 / (2 * kept.std()) * ((1 - 6) * np.array([0, 1]) + 0 * np.array([2, -1]))
    np.testing.assert_allclose(ars.mean.ravel(), expected, rtol=1e-12)
    assert metrics["kept_directions"] == 2


def test_centered_ranks_and_top_directions():
    np.testing.assert_allclose(centered_ranks(np.array([3.0, -1.0, 10.0])), [0.0, -0.5, 0.5])
    assert list(top_directions(np.array([1.0, 5.0, 5.0]), np.array([0.0, 0.0, 2.0]), 2)) == [1, 2]


def test_cmaes_adapter_is_seeded_quiet_and_writes_no_files(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    np.random.seed(0)
    before = np.random.get_state()[1].copy()
    runs = []
    for _ in range(2):
        cma_es = CMAES(CMAESConfig(population=6, sigma0=0.3), (3, 2), run_seed=11, table=None)
        for iteration in range(3):
            candidates = cma_es.ask(iteration)
            fitness = [-float(np.sum((c.params - 1.0) ** 2)) for c in candidates]
            cma_es.tell(iteration, candidates, [RolloutResult(i, f, f, 0.0, 1, None) for i, f in enumerate(fitness)])
        runs.append(cma_es.mean.copy())
    assert np.array_equal(runs[0], runs[1])
    assert np.array_equal(np.random.get_state()[1], before), "pycma touched numpy's global RNG"
    assert os.listdir(tmp_path) == []
    assert capsys.readouterr().out == ""


@pytest.mark.parametrize("algo", list(ALGORITHMS))
def test_every_algorithm_improves_a_cheap_objective(algo):
    rows = train_rows(make_learner(algo, iterations=25))
    first, last = rows[0]["eval_return"], rows[-1]["eval_return"]
    assert last > first + 0.5 * abs(first), (algo, first, last)
