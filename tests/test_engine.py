"""The learner loop and the serial executor: determinism, budgets, counting, pickling, NaN."""

import dataclasses

import numpy as np
import pytest

from meps_dist.algorithms import ALGORITHMS
from meps_dist.core.messages import RolloutContext, RolloutJob
from meps_dist.engine.executor import SerialExecutor, WorkerSpec
from meps_dist.errors import NonFiniteReturnError, WorkersLostError

from tests.fault_envs import task as fault_task
from conftest import SMALL_TABLE, TOY, make_learner, strip_wall_clock, train_rows


@pytest.mark.parametrize("algo", list(ALGORITHMS))
def test_same_seed_gives_bit_identical_runs_and_another_seed_differs(algo):
    a, b, c = (make_learner(algo, seed=s, iterations=4) for s in (3, 3, 4))
    rows_a, rows_b, rows_c = train_rows(a), train_rows(b), train_rows(c)
    assert np.array_equal(a.strategy.mean, b.strategy.mean)
    assert np.array_equal(a.obs_stats.m2, b.obs_stats.m2)
    assert strip_wall_clock(rows_a) == strip_wall_clock(rows_b)
    assert not np.array_equal(a.strategy.mean, c.strategy.mean)
    assert strip_wall_clock(rows_a) != strip_wall_clock(rows_c)


def test_mujoco_run_is_bit_identical_twice():
    overrides = ["N=2", "b=2", "M=1"]
    a, b = (make_learner("meps", "Swimmer-v5", overrides, iterations=2) for _ in range(2))
    assert strip_wall_clock(train_rows(a)) == strip_wall_clock(train_rows(b))
    assert np.array_equal(a.strategy.mean, b.strategy.mean)


def test_every_step_is_counted_and_budgets_stop_the_run():
    learner = make_learner("meps", overrides=["N=3", "b=2", "M=2", "eval_episodes=2"], iterations=3)
    rows = train_rows(learner)
    assert [r["iteration"] for r in rows] == [1, 2, 3]
    per_iteration = 3 * 2 * 2 * 50 + 2 * 50  # 3 directions x 2 signs x 2 draws + 2 eval episodes, 50 steps each
    assert [r["timesteps"] for r in rows] == [per_iteration * k for k in (1, 2, 3)]
    assert all(r["timesteps"] == r["train_timesteps"] + r["eval_timesteps"] for r in rows)
    assert rows[-1]["episodes"] == 3 * (12 + 2)

    by_steps = train_rows(make_learner("ars", overrides=["N=2", "b=1"], timesteps=1000))
    assert by_steps[-1]["timesteps"] >= 1000 > by_steps[-2]["timesteps"]


def test_eval_every_scores_every_kth_iteration():
    rows = train_rows(make_learner("ars", overrides=["N=2", "b=1", "eval_every=3"], iterations=5))
    assert [r["eval_return"] is not None for r in rows] == [True, False, False, True, False]


def test_eval_every_steps_scores_the_first_iteration_at_or_past_each_multiple_of_training_steps():
    # ARS with N = 2 on the toy task: 4 training episodes of 50 steps, 200 training steps an iteration
    rows = train_rows(make_learner("ars", overrides=["N=2", "b=1", "eval_every_steps=500"], iterations=10))
    starts = [r["train_timesteps"] - 200 for r in rows]  # the training steps behind each iteration's start
    assert [s for s, r in zip(starts, rows) if r["eval_return"] is not None] == [0, 600, 1000, 1600]


def test_budget_steps_training_leaves_the_evaluation_out_of_the_budget():
    overrides = ["N=2", "b=1", "eval_episodes=3"]
    counted = train_rows(make_learner("ars", overrides=overrides, timesteps=1000))
    training = train_rows(make_learner("ars", overrides=[*overrides, "budget_steps=training"], timesteps=1000))
    assert counted[-1]["timesteps"] == 1050 and counted[-1]["train_timesteps"] == 600  # 3 x (200 + 150)
    assert training[-1]["train_timesteps"] == 1000 and training[-1]["eval_timesteps"] == 5 * 150
    assert strip_wall_clock(training[:3]) == strip_wall_clock(counted)  # the same iterations, only the stop moves


def test_per_evaluation_seeds_differ_between_evaluations_and_fixed_ones_do_not():
    from meps_dist.engine.learner import eval_jobs

    fixed = [[j.env_seed for j in eval_jobs(7, 3)] for _ in range(2)]
    each = [[j.env_seed for j in eval_jobs(7, 3, iteration=i)] for i in (0, 1)]
    assert fixed[0] == fixed[1] and len(set(fixed[0])) == 3
    assert len(set(each[0] + each[1] + fixed[0])) == 9
    assert each[0] == [j.env_seed for j in eval_jobs(7, 3, iteration=0)]  # a pure function of its keys
    # the run's evaluation and its final evaluation play the seeds of the iteration they score
    learner = make_learner("ars", overrides=["N=2", "b=1", "eval_seeds=per_evaluation"], iterations=2)
    calls, inner = [], learner.executor.evaluate

    def recording(context, jobs):
        calls.append([j.env_seed for j in jobs if j.candidate_id == -1])
        return inner(context, jobs)

    learner.executor.evaluate = recording
    learner.train()
    learner.final_evaluation()
    assert calls == [
        [j.env_seed for j in eval_jobs(learner.run.seed, n, iteration=i)] for i, n in ((0, 1), (1, 1), (2, 10))
    ]


class RecordingExecutor:
    """Wraps an executor: records every call's context, and can fail a chosen call."""

    def __init__(self, inner, fail_call=None):
        self.inner, self.fail_call, self.calls = inner, fail_call, []
        self.workers, self.bytes_sent, self.bytes_received, self.busy_s = 1, 0, 0, 0.0

    def evaluate(self, context, jobs):
        self.calls.append((context, [j.collect_obs_stats for j in jobs]))
        if self.fail_call is not None and len(self.calls) == self.fail_call:
            raise WorkersLostError("simulated: the cluster went away")
        return self.inner.evaluate(context, jobs)

    def close(self):
        self.inner.close()


def test_normaliser_is_frozen_during_an_iteration_and_only_training_rollouts_update_it():
    learner = make_learner("meps", overrides=["N=2", "b=1", "eval_episodes=3", "final_eval_episodes=5"], iterations=3)
    learner.executor = RecordingExecutor(learner.executor)
    train_rows(learner)
    calls = learner.executor.calls  # one call per iteration: its training rollouts and the evaluation of its mean
    assert len(calls) == 3
    contexts = [ctx for ctx, _ in calls]
    assert np.array_equal(contexts[0].obs_std, np.ones(4))  # no data yet: the identity
    for k in range(2):  # each iteration's update moves the normaliser the next one uses
        assert not np.array_equal(contexts[k].obs_mean, contexts[k + 1].obs_mean)
    # 2 directions x 2 signs collect statistics; the 3 evaluation episodes do not
    assert all(flags == [True] * 4 + [False] * 3 for _, flags in calls)
    # 3 iterations x 2 directions x 2 signs x 50 steps; evaluation episodes are not counted
    assert learner.obs_stats.count == 3 * 2 * 2 * 50
    # the final mean is scored apart, under the normaliser the run ends with
    final = learner.final_evaluation()
    assert final["iteration"] == 3 and len(final["eval_returns"]) == 5  # final_eval_episodes, not eval_episodes
    assert np.array_equal(learner.executor.calls[-1][0].obs_mean, learner.normaliser()[0])


def test_a_failed_executor_call_leaves_nothing_half_applied():
    for algo in ("ars", "cmaes"):
        straight = make_learner(algo, iterations=3)
        train_rows(straight)
        learner = make_learner(algo, iterations=3)
        learner.executor = RecordingExecutor(learner.executor, fail_call=2)  # iteration 2's rollouts
        learner.step()
        mean, stats, counters = learner.strategy.mean.copy(), learner.obs_stats, dataclasses.asdict(learner.counters)
        with pytest.raises(WorkersLostError):
            learner.step()
        assert np.array_equal(learner.strategy.mean, mean)
        assert learner.obs_stats is stats and dataclasses.asdict(learner.counters) == counters
        learner.executor.fail_call = None
        rows = train_rows(learner)  # going on gives what a run without the failure gives
        assert [r["iteration"] for r in rows] == [2, 3]
        assert np.array_equal(learner.strategy.mean, straight.strategy.mean), algo


def test_v1_does_not_normalise():
    learner = make_learner("ars", overrides=["variant=V1", "N=2", "b=2"], iterations=2)
    train_rows(learner)
    mean, std = learner.normaliser()
    assert np.array_equal(mean, np.zeros(4)) and np.array_equal(std, np.ones(4))


class Unpicklable:
    def __reduce__(self):
        raise TypeError("cannot cross the network")


def test_serial_executor_pickles_every_message():
    executor = SerialExecutor(WorkerSpec(TOY, 0, SMALL_TABLE))
    mu = np.zeros((4, 2))
    context = RolloutContext(0, mu, 0.1, np.zeros(4), np.ones(4))
    job = RolloutJob(0, 0, 10, +1, None, 0.0, 1, 2)
    results = executor.evaluate(context, [job])
    assert results[0].job_id == 0 and executor.bytes_sent > 0 and executor.bytes_received > 0
    bad_context = RolloutContext(0, mu, 0.1, np.zeros(4), np.ones(4), entropy_mode=Unpicklable())
    with pytest.raises(TypeError, match="cannot cross the network"):
        executor.evaluate(bad_context, [job])
    executor.close()


def test_nan_return_stops_the_run_naming_the_job_and_leaves_mu_untouched():
    learner = make_learner("ars", fault_task("NaNReward"), ["N=8", "b=4"], iterations=3)
    with pytest.raises(
        NonFiniteReturnError, match=r"iteration 1: job \d+ \(direction offset \d+, sign [+-]1, env seed \d+"
    ):
        learner.train()
    assert np.array_equal(learner.strategy.mean, np.zeros((4, 2)))
    assert learner.counters.iteration == 0


def test_nan_return_skip_drops_the_directions_and_goes_on():
    learner = make_learner("ars", fault_task("NaNReward"), ["N=8", "b=4", "nan_policy=skip"], iterations=4)
    rows = train_rows(learner)
    assert len(rows) == 4
    assert sum(r["n_nonfinite"] for r in rows) > 0
    assert np.isfinite(learner.strategy.mean).all() and np.abs(learner.strategy.mean).sum() > 0
    assert np.isfinite(learner.obs_stats.m2).all()


@pytest.mark.parametrize("algo", ["ars", "cmaes"])
def test_the_learner_computes_on_one_blas_thread_whatever_the_process_allows(algo):
    """A long matrix product's sums round differently with BLAS's thread count, so a step runs on
    one BLAS thread (core/threads.py) in any process: its update and its evaluation see one thread,
    and the process's own setting is back after them."""
    from threadpoolctl import threadpool_info, threadpool_limits

    def blas_threads():
        return [lib["num_threads"] for lib in threadpool_info() if lib["user_api"] == "blas"]

    learner = make_learner(algo)
    seen = []
    tell = learner.strategy.tell

    def spy(*args, **kwargs):
        seen.append(blas_threads())
        return tell(*args, **kwargs)

    learner.strategy.tell = spy
    with threadpool_limits(limits=2, user_api="blas"):
        outer = blas_threads()
        assert outer and outer == [2] * len(outer), f"BLAS could not be given 2 threads here ({outer}): nothing to test"
        learner.step()
        assert blas_threads() == outer
        evaluate = learner.executor.evaluate
        learner.executor.evaluate = lambda *a, **k: (seen.append(blas_threads()), evaluate(*a, **k))[1]
        learner.evaluate(1)
        assert blas_threads() == outer
    assert seen == [[1] * len(outer)] * 2
