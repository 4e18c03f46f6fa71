"""The fast MuJoCo rollout path against gymnasium: the same observations, rewards, terminations
and truncations step by step, the same job results, the same training run to the bit."""

from __future__ import annotations

import queue

import numpy as np
import pytest
from conftest import make_learner, strip_wall_clock, train_rows

from meps_dist.core import handover
from meps_dist.core.envs import make_env
from meps_dist.core.messages import RolloutContext, RolloutJob
from meps_dist.core.noise import NoiseTable
from meps_dist.core.handover import Giving
from meps_dist.core.rollout import run_jobs
from meps_dist.core.sims import GymSims, MujocoSims, fast_path_for, make_sims

# Every task the presets name, and HumanoidStandup. Tasks without a fast path fall back to gymnasium.
FAST_TASKS = [
    "HalfCheetah-v5",
    "Hopper-v5",
    "Swimmer-v5",
    "Walker2d-v5",
    "Ant-v5",
    "Humanoid-v5",
    "HumanoidStandup-v5",
    "InvertedPendulum-v5",
    "InvertedDoublePendulum-v5",
    "Reacher-v5",
    "Pusher-v5",
]
# every MuJoCo v5 task has the fast path; a task outside its table steps through gymnasium
FALLBACK_TASKS = ["Pendulum-v1"]
# one MjData per slot, never mujoco.batch
PER_DATA_TASKS = {"Ant-v5", "Humanoid-v5", "HumanoidStandup-v5", "InvertedDoublePendulum-v5", "Reacher-v5", "Pusher-v5"}


# Non-default task keyword arguments the fast path honours (--set env.KEY=VALUE)
KWARGS_CASES = [
    ("Ant-v5", {"include_cfrc_ext_in_observation": False, "contact_cost_weight": 1e-3, "healthy_z_range": [0.3, 1.0]}),
    (
        "Hopper-v5",
        {"healthy_reward": 2.0, "healthy_angle_range": [-0.3, 0.3], "ctrl_cost_weight": 0.01, "frame_skip": 5},
    ),
    ("HalfCheetah-v5", {"forward_reward_weight": 2.0, "reset_noise_scale": 0.2}),
    ("Walker2d-v5", {"healthy_z_range": [0.9, 2.0], "terminate_when_unhealthy": True, "healthy_reward": 0.5}),
    ("Swimmer-v5", {"ctrl_cost_weight": 0.01}),
    (
        "Humanoid-v5",
        {
            "include_cinert_in_observation": False,
            "include_qfrc_actuator_in_observation": False,
            "contact_cost_weight": 1e-5,
            "contact_cost_range": [-1.0, 0.5],
            "healthy_z_range": [0.9, 2.1],
            "forward_reward_weight": 1.0,
            "reset_noise_scale": 0.05,
        },
    ),
    (
        "Humanoid-v5",
        {
            "include_cvel_in_observation": False,
            "include_cfrc_ext_in_observation": False,
            "terminate_when_unhealthy": False,
            "healthy_reward": 1.0,
            "ctrl_cost_weight": 0.2,
        },
    ),
    (
        "HumanoidStandup-v5",
        {
            "include_cfrc_ext_in_observation": False,
            "impact_cost_weight": 1e-4,
            "impact_cost_range": [0.0, 0.5],
            "uph_cost_weight": 3.0,
            "frame_skip": 3,
        },
    ),
    ("InvertedPendulum-v5", {"reset_noise_scale": 0.1}),
    ("InvertedDoublePendulum-v5", {"healthy_reward": 5.0, "reset_noise_scale": 0.2}),
    ("Reacher-v5", {"reward_dist_weight": 2.0, "reward_control_weight": 0.5, "frame_skip": 3}),
    (
        "Pusher-v5",
        {"reward_near_weight": 1.0, "reward_dist_weight": 0.5, "reward_control_weight": 0.3, "frame_skip": 4},
    ),
]


@pytest.mark.parametrize(
    "task,use_batch,kwargs",
    [(task, None, None) for task in FAST_TASKS]
    + [("HalfCheetah-v5", False, None), ("Hopper-v5", False, None)]
    + [(task, None, kwargs) for task, kwargs in KWARGS_CASES],
)
def test_fast_path_steps_exactly_as_gymnasium(task, use_batch, kwargs):
    """Three slots against three gymnasium environments under random actions, some steps on a
    subset of slots, each ended episode restarted with a fresh seed: every observation, reward
    and termination flag equal, bit for bit. use_batch=False is the per-MjData loop that a
    mujoco without mujoco.batch gets; `kwargs` are task keyword arguments the fast path honours."""
    env = make_env(task, env_kwargs=kwargs)
    kind, why = fast_path_for(env)
    assert kind is not None, why
    n = 3
    sims = MujocoSims(env, kind, capacity=n, use_batch=use_batch)
    assert sims.use_batch == (use_batch is None and task not in PER_DATA_TASKS)
    if kwargs and "include_cfrc_ext_in_observation" in kwargs and task == "Ant-v5":
        assert sims.obs_dim == 27  # Ant-v5 without its 78 contact forces
    envs = [make_env(task, env_kwargs=kwargs) for _ in range(n)]
    rng = np.random.default_rng(0)
    sims.reset(np.arange(n), [11, 12, 13])
    ref = [e.reset(seed=s)[0] for e, s in zip(envs, [11, 12, 13])]
    next_seed, resets, steps = 100, 0, 300 if task in PER_DATA_TASKS else 600
    for t in range(steps):
        for i in range(n):
            assert np.array_equal(ref[i], sims.obs[i]), (task, t, i)
        actions = np.clip(rng.normal(0.0, 0.7, (n, sims.act_dim)), sims.act_low, sims.act_high)
        rows = slice(0, n) if t % 3 else np.array([0, 2])
        sims.step(rows, actions)
        for i in range(n) if isinstance(rows, slice) else rows:
            obs, reward, terminated, truncated, _ = envs[i].step(actions[i].copy())
            assert reward == sims.reward[i] and terminated == sims.terminated[i], (task, t, i)
            assert np.array_equal(obs, sims.obs[i]), (task, t, i)
            ref[i] = obs
            if terminated:
                ref[i] = envs[i].reset(seed=next_seed)[0]
                sims.reset(np.array([i]), [next_seed])
                next_seed, resets = next_seed + 1, resets + 1
    if (
        task
        in ("Hopper-v5", "Walker2d-v5", "Ant-v5", "Humanoid-v5", "InvertedPendulum-v5", "InvertedDoublePendulum-v5")
        and sims.can_terminate
    ):
        assert resets > 0  # the comparison went through terminations and resets
    for e in envs:
        e.close()


@pytest.mark.parametrize("task", FALLBACK_TASKS)
def test_tasks_without_a_fast_path_step_through_gymnasium(task):
    sims = make_sims(lambda: make_env(task))
    assert isinstance(sims, GymSims) and sims.backend == "gymnasium"
    _, why = fast_path_for(make_env(task))
    assert "gymnasium" in why
    od, ad = sims.obs_dim, sims.act_dim
    ctx = RolloutContext(0, np.zeros((od, ad)), 0.0, np.zeros(od), np.ones(od))
    (result,) = run_jobs(sims, NoiseTable(0, 1000), ctx, [RolloutJob(0, 0, -1, 0, None, 0.0, 0, 5)])
    env = make_env(task)
    env.reset(seed=5)
    total, steps, done = 0.0, 0, False
    while not done:
        _, reward, terminated, truncated, _ = env.step(np.zeros(ad))
        total, steps, done = total + float(reward), steps + 1, terminated or truncated
    assert (result.env_return, result.steps) == (total, steps)


def _key(result):
    stats = result.obs_stats
    return (
        result.job_id,
        result.env_return,
        result.shaped_return,
        result.entropy_sum,
        result.steps,
        None if stats is None else (stats.count, stats.mean.tobytes(), stats.m2.tobytes()),
    )


@pytest.mark.parametrize("task", FAST_TASKS)
def test_job_results_are_the_same_on_every_backend_and_slot_count(task):
    """Training and evaluation jobs (noise, parameter draws, a normaliser, a time limit that
    truncates some episodes): identical results from the fast path with 64 or 3 slots (so slots
    are refilled mid-call) and from gymnasium."""
    table = NoiseTable(0, 100_000)
    limit = {
        "Hopper-v5": 40,
        "Walker2d-v5": 12,
        "Ant-v5": 15,
        "Humanoid-v5": 18,
        "HumanoidStandup-v5": 15,
        "InvertedPendulum-v5": 30,
        "InvertedDoublePendulum-v5": 8,
    }.get(task, 150)
    fast = make_sims(lambda: make_env(task, limit))
    gym_sims = make_sims(lambda: make_env(task, limit), "gymnasium")
    few = MujocoSims(make_env(task, limit), fast.kind, capacity=3)
    od, ad = fast.obs_dim, fast.act_dim
    rng = np.random.default_rng(1)
    ctx = RolloutContext(
        4,
        rng.normal(0, 0.1, (od, ad)),
        0.03,
        rng.normal(0, 0.1, od),
        np.exp(rng.normal(0, 0.3, od)),
        reward_shift=1.0,
        run_seed=9,
    )
    jobs = [
        RolloutJob(i, i, 10 * i, 1 if i % 2 else -1, None, 0.01 if i % 3 else 0.0, collect_obs_stats=i % 4 != 0)
        for i in range(8)
    ]
    jobs.append(RolloutJob(8, -1, -1, 0, None, 0.0, draw_seed=0, env_seed=77, collect_obs_stats=False))
    a, b, c = (run_jobs(s, table, ctx, jobs) for s in (fast, gym_sims, few))
    assert [_key(r) for r in a] == [_key(r) for r in b] == [_key(r) for r in c]
    assert any(r.steps == limit for r in a)  # some episodes were truncated
    alone = run_jobs(fast, table, ctx, jobs[3:4])
    assert [_key(r) for r in alone] == [_key(a[3])]  # a job's numbers do not depend on its company


class _AskAt(Giving):
    """A request for work that a lockstep loop sees at its `tick`-th step (it reads `request`
    twice then: to see it, and to take it), as a Ray worker's `give` thread would make it."""

    def __init__(self, tick: int):
        super().__init__()
        self.tick, self.reads, self.answer = tick, 0, queue.Queue()

    @property
    def request(self):
        self.reads += 1
        return self.answer if self.reads in (self.tick, self.tick + 1) else None

    @request.setter
    def request(self, value):
        pass

    def given(self):
        return None if self.answer.empty() else self.answer.get_nowait()


@pytest.mark.parametrize("task", FAST_TASKS)
def test_episodes_given_away_mid_call_go_on_elsewhere_bit_for_bit(task, monkeypatch):
    """run_jobs asked for work (dealing = "steal") at its 1st, 6th or 25th step gives half of its
    jobs not yet started and half of its episodes in progress, MuJoCo state and all, to another
    Sims of the task, which goes on with them and, asked in turn, gives half again: every job's
    results as when all run in one call, with none twice and none lost."""
    monkeypatch.setattr(handover, "MIN_GIVE_S", 0.0)  # (these episodes are too short to be worth giving)
    table = NoiseTable(0, 100_000)
    make = lambda: make_sims(lambda: make_env(task, 60))  # noqa: E731
    here, there, third = make(), make(), MujocoSims(make_env(task, 60), make().kind, capacity=4)
    od, ad = here.obs_dim, here.act_dim
    rng = np.random.default_rng(2)
    ctx = RolloutContext(1, rng.normal(0, 0.3, (od, ad)), 0.05, np.zeros(od), np.ones(od), reward_shift=1.0, run_seed=3)
    jobs = [
        RolloutJob(i, i, 10 * i, 1 if i % 2 else -1, None, 0.01 if i % 3 else 0.0, collect_obs_stats=i < 9)
        for i in range(12)
    ]
    at_once = sorted(_key(r) for r in run_jobs(here, table, ctx, jobs))
    gave = 0
    for tick, slots in ((1, 64), (6, 64), (25, 5)):
        few = MujocoSims(make_env(task, 60), here.kind, capacity=slots)  # 5 slots: jobs not yet started to give
        ask, ask_again = _AskAt(tick), _AskAt(3)
        kept = run_jobs(few, table, ctx, jobs, give=ask)
        package = ask.given()
        if package is None:  # every episode ended before the ask
            assert sorted(_key(r) for r in kept) == at_once
            continue
        took = run_jobs(there, table, ctx, [], give=ask_again, given=package)
        again = ask_again.given()
        took_again = run_jobs(third, table, ctx, [], given=again) if again is not None else []
        assert sorted(_key(r) for r in kept + took + took_again) == at_once, tick
        gave += len(package["running"]["jobs"]) + len(package["fresh"])
        assert len(kept) < len(jobs)
    assert gave > 0


def test_an_episode_given_past_1000_steps_goes_on_bit_for_bit(monkeypatch):
    """The observations of an episode given at step 1,050 (the receiver's buffer, 1,000 steps
    long at first, grows to take them) and the episode's end at the time limit."""
    monkeypatch.setattr(handover, "MIN_GIVE_S", 0.0)
    table = NoiseTable(0, 100_000)
    rng = np.random.default_rng(4)
    ctx = RolloutContext(
        2, rng.normal(0, 0.1, (8, 2)), 0.03, rng.normal(0, 0.1, 8), np.exp(rng.normal(0, 0.3, 8)), run_seed=5
    )
    jobs = [RolloutJob(i, i, 10 * i, 1 if i % 2 else -1, None, 0.01 if i % 2 else 0.0) for i in range(4)]
    make = lambda: make_sims(lambda: make_env("Swimmer-v5", 1100))  # noqa: E731
    at_once = run_jobs(make(), table, ctx, jobs)
    ask = _AskAt(1051)
    kept = run_jobs(make(), table, ctx, jobs, give=ask)
    package = ask.given()
    assert list(package["running"]["steps"]) == [1050, 1050] and len(package["running"]["obs_rows"][0]) == 1050
    took = run_jobs(make(), table, ctx, [], given=package)
    assert sorted(_key(r) for r in kept + took) == sorted(_key(r) for r in at_once)
    assert [r.steps for r in took] == [1100, 1100]


def test_gymnasium_simulations_give_nothing():
    """A gymnasium environment's state is not a value: GymSims export nothing, and run_jobs
    asked to give on them never takes the request (the worker's chunk end answers it)."""
    sims = make_sims(lambda: make_env("Hopper-v5", 30), "gymnasium")
    assert sims.export_slots(np.arange(1)) is None and not sims.can_export
    assert make_sims(lambda: make_env("Hopper-v5", 30)).can_export
    table = NoiseTable(0, 10_000)
    ctx = RolloutContext(0, np.zeros((sims.obs_dim, sims.act_dim)), 0.03, np.zeros(sims.obs_dim), np.ones(sims.obs_dim))
    ask = _AskAt(2)
    out = run_jobs(sims, table, ctx, [RolloutJob(i, i, i, 1, None, 0.0) for i in range(3)], give=ask)
    assert len(out) == 3 and ask.reads == 0 and ask.given() is None


def test_a_call_reads_nothing_a_former_call_left_in_the_kept_buffers():
    """run_jobs keeps its parameter and observation buffers on the sims from call to call
    (rollout._kept): filled with NaN between calls, and grown past 1,000 steps (the observation
    buffer's first length), the results are those of fresh simulations."""
    table = NoiseTable(0, 100_000)
    rng = np.random.default_rng(4)
    ctx = RolloutContext(
        2, rng.normal(0, 0.1, (8, 2)), 0.03, rng.normal(0, 0.1, 8), np.exp(rng.normal(0, 0.3, 8)), run_seed=5
    )
    jobs = [RolloutJob(i, i, 10 * i, 1 if i % 2 else -1, None, 0.01 if i % 2 else 0.0) for i in range(3)]
    used = make_sims(lambda: make_env("Swimmer-v5", 1100))
    run_jobs(used, table, ctx, jobs[:2])
    for buf in used._kept_buffers.values():
        buf.fill(np.nan)
    again = run_jobs(used, table, ctx, jobs)
    fresh = run_jobs(make_sims(lambda: make_env("Swimmer-v5", 1100)), table, ctx, jobs)
    assert [r.steps for r in fresh] == [1100] * 3
    assert [_key(r) for r in again] == [_key(r) for r in fresh]
    assert used._kept_buffers["obs"].shape[1] == 2000  # grown once, and kept


def test_full_length_episodes_end_at_the_task_time_limit():
    table = NoiseTable(0, 10_000)
    ctx = RolloutContext(0, np.zeros((8, 2)), 0.03, np.zeros(8), np.ones(8))
    jobs = [RolloutJob(i, i, i, 1, None, 0.0) for i in range(2)]
    fast = run_jobs(make_sims(lambda: make_env("Swimmer-v5")), table, ctx, jobs)
    slow = run_jobs(make_sims(lambda: make_env("Swimmer-v5"), "gymnasium"), table, ctx, jobs)
    assert [r.steps for r in fast] == [1000, 1000]
    assert [_key(r) for r in fast] == [_key(r) for r in slow]


@pytest.mark.parametrize(
    "algo,task",
    [("meps", "HalfCheetah-v5"), ("ars", "Hopper-v5"), ("cmaes", "Swimmer-v5"), ("ves", "Ant-v5")],
)
def test_a_training_run_gives_bit_identical_mu_on_the_fast_path_and_on_gymnasium(algo, task):
    out = {}
    extra = ["max_episode_steps=60", "n_directions=8"] if task == "Ant-v5" else ["max_episode_steps=120"]
    for backend in ("auto", "gymnasium"):
        learner = make_learner(
            algo, task, preset="paper", overrides=[f"rollout_backend={backend}", *extra], iterations=2
        )
        rows = train_rows(learner)
        out[backend] = (learner.strategy.mean.copy(), learner.obs_stats, strip_wall_clock(rows))
    (mu_fast, stats_fast, rows_fast), (mu_gym, stats_gym, rows_gym) = out["auto"], out["gymnasium"]
    assert np.array_equal(mu_fast, mu_gym)
    assert np.array_equal(stats_fast.m2, stats_gym.m2)
    assert rows_fast == rows_gym


def test_unknown_backend_is_refused():
    with pytest.raises(ValueError, match="rollout backend"):
        make_sims(lambda: make_env("Swimmer-v5"), "fastest")


def test_task_kwargs_the_fast_path_does_not_reproduce_step_through_gymnasium():
    env = make_env("Hopper-v5", env_kwargs={"xml_file": "hopper.xml"})
    kind, why = fast_path_for(env)
    assert kind is None and "env.xml_file" in why and "gymnasium" in why
    assert isinstance(make_sims(lambda: make_env("Hopper-v5", env_kwargs={"xml_file": "hopper.xml"})), GymSims)


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"healthy_rewrd": 2.0}, "takes no keyword argument 'healthy_rewrd'. Did you mean healthy_reward"),
        ({"healthy_reward": "lots"}, "env.healthy_reward = 'lots' does not fit 'Hopper-v5': its default is 1.0"),
        ({"healthy_z_range": [0.7]}, "env.healthy_z_range = [0.7] does not fit"),
        ({"render_mode": "human"}, "env.render_mode cannot be set"),
    ],
)
def test_a_wrong_task_kwarg_is_refused_naming_the_accepted_keys(kwargs, message):
    from meps_dist.core.envs import task_info
    from meps_dist.errors import TaskError

    with pytest.raises(TaskError) as info:
        task_info("Hopper-v5", env_kwargs=kwargs)
    assert message in str(info.value)
    if "render_mode" not in kwargs:
        assert "It accepts: xml_file, frame_skip" in str(info.value) and "healthy_state_range" in str(info.value)


def test_hopper_and_walker_health_checks_match_gymnasiums_formulas_at_the_bounds():
    """The vectorised health checks (tasks.upright_and_bounded, tasks.upright) against
    HopperEnv's and Walker2dEnv's is_healthy, row by row, on states at, inside and outside every
    bound, NaN included."""
    from meps_dist.core.sims.tasks import upright, upright_and_bounded

    rng = np.random.default_rng(0)
    s = {
        "healthy_z_range": (0.7, float("inf")),
        "healthy_angle_range": (-0.2, 0.2),
        "healthy_state_range": (-0.15, 100.0),
    }
    picks = np.array([-0.2, -0.15, -0.1, 0.0, 0.2, 0.7, 0.8, 100.0, 101.0, np.nan, np.inf])
    qpos, qvel = rng.choice(picks, (4000, 6)), rng.choice(picks, (4000, 6))
    qpos[::3, 2:], qvel[::3] = 0.0, 0.0  # many rows healthy but for z or angle
    hopper = upright_and_bounded(s, qpos, qvel)(slice(0, len(qpos)))
    walker = upright(s, qpos, qvel)(np.arange(len(qpos)))
    min_z, max_z = s["healthy_z_range"]
    min_a, max_a = s["healthy_angle_range"]
    min_s, max_s = s["healthy_state_range"]
    for i in range(len(qpos)):
        z, angle = qpos[i, 1:3]
        state = np.concatenate((qpos[i], qvel[i]))[2:]
        upright_i = bool(min_z < z < max_z) and bool(min_a < angle < max_a)
        assert walker[i] == upright_i, i
        assert hopper[i] == (upright_i and bool(np.all(np.logical_and(min_s < state, state < max_s)))), i
    assert 0 < hopper.sum() < walker.sum() < len(qpos)


def test_the_health_check_reads_a_batch_state_as_one_array_with_the_same_result():
    """Where qvel follows qpos in one buffer (mujoco.batch's state rows), Hopper's check reads
    the two as one view instead of concatenating them; the same rows are healthy either way,
    for slices and for slot lists."""
    from meps_dist.core.sims.tasks import _joined, upright_and_bounded

    rng = np.random.default_rng(1)
    s = {
        "healthy_z_range": (0.7, float("inf")),
        "healthy_angle_range": (-0.2, 0.2),
        "healthy_state_range": (-100.0, 100.0),
    }
    state = np.zeros((500, 14))  # time, qpos (6), qvel (6), one more field
    qpos, qvel = state[:, 1:7], state[:, 7:13]
    qpos[:] = rng.choice([-0.3, 0.0, 0.1, 0.8, 1.2, 150.0, np.nan], (500, 6))
    qvel[:] = rng.choice([-101.0, -1.0, 0.0, 5.0, np.nan], (500, 6))
    assert _joined(qpos, qvel) is not None and _joined(qpos.copy(), qvel.copy()) is None
    assert _joined(qvel, qpos) is None  # not in that order in memory
    joined, separate = upright_and_bounded(s, qpos, qvel), upright_and_bounded(s, qpos.copy(), qvel.copy())
    for rows in (slice(0, 500), slice(0, 37), np.array([0, 3, 4, 99, 499])):
        np.testing.assert_array_equal(joined(rows), separate(rows))
    assert 0 < joined(slice(0, 500)).sum() < 500
    env = make_env("Hopper-v5")
    for capacity in (1, 9):  # what MujocoSims checks with, where mujoco.batch holds the state
        sims = MujocoSims(env, fast_path_for(env)[0], capacity=capacity)
        assert _joined(sims.qpos, sims.qvel) is not None or not sims.use_batch


def test_clipped_velocities_are_np_clips_bit_for_bit_at_nan_inf_and_signed_zero():
    """Hopper's observation clips qvel to [-10, 10] with two ufuncs: the bytes np.clip gives,
    NaN, infinities, -0.0 and the bounds included, for slices and slot lists."""
    env = make_env("Hopper-v5")
    sims = MujocoSims(env, fast_path_for(env)[0], capacity=4)
    special = np.array([np.nan, -np.nan, np.inf, -np.inf, -0.0, 0.0, 10.0, -10.0, 10.5, -1e308, 5e-324, 3.0])
    for rows in (slice(0, 4), np.array([1, 3])):
        sims.qvel[:] = special[(np.arange(4 * sims.nv) % special.size)].reshape(4, sims.nv)
        sims._observe(rows)
        k = sims.nq - 1
        got, want = sims.obs[rows, k : k + sims.nv], np.clip(sims.qvel[rows], -10, 10)
        assert got.tobytes() == want.tobytes()


def test_the_batch_step_without_id_checks_steps_as_the_public_one():
    """mujoco_sims._unchecked_step (Batch.step less its per-call id validation) is what this
    mujoco gets, and it leaves every slot's state as Batch.step does, on all slots, a prefix and
    a slot list; a failure it is told of is reported through the batch's own check."""
    from meps_dist.core.sims.mujoco_sims import _unchecked_step

    env = make_env("Hopper-v5")
    kind, _ = fast_path_for(env)
    fast, public = MujocoSims(env, kind, capacity=5), MujocoSims(env, kind, capacity=5)
    if not fast.use_batch:
        pytest.skip("this mujoco has no mujoco.batch")
    assert _unchecked_step(fast.batch) is not None
    public._batch_step = public._checked_step
    rng = np.random.default_rng(2)
    for sims in (fast, public):
        sims.reset(np.arange(5), [11, 12, 13, 14, 15])
    for rows in [slice(0, 5), slice(0, 3), np.array([0, 2, 4]), np.array([1])] * 5:
        actions = rng.uniform(-1, 1, (5, 3))
        for sims in (fast, public):
            sims.step(rows, actions)
    np.testing.assert_array_equal(fast.qpos, public.qpos)
    np.testing.assert_array_equal(fast.qvel, public.qvel)
    np.testing.assert_array_equal(fast.obs, public.obs)

    class Failing:  # a batch whose compiled step reports one failed simulation
        class _b:
            @staticmethod
            def step(ids, nstep, stage):
                return 1

        @staticmethod
        def _check(ids, failed):
            raise RuntimeError(f"{failed} failed of {ids}")

    with pytest.raises(RuntimeError, match="1 failed"):
        _unchecked_step(Failing())(np.array([0], dtype=np.int32), 4)
