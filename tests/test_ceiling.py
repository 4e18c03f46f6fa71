"""The bench's recording wrapper and ceiling (workers/ceiling.py), without Ray."""

import mujoco
import numpy as np

from conftest import make_learner
from meps_dist.core.envs import make_env
from workers.ceiling import RecordingSims, raw_ceiling, replay_order


def healthy(data) -> bool:
    """Hopper-v5's health with its default settings."""
    state = np.concatenate([data.qpos[2:], data.qvel])
    return bool(data.qpos[1] > 0.7 and -0.2 < data.qpos[2] < 0.2 and np.all(np.abs(state) < 100))


def test_recording_keeps_every_episode_as_its_first_state_and_actions():
    learner = make_learner("ars", "Hopper-v5", ["N=3", "b=2"], preset="paper", iterations=2)
    executor = learner.executor
    executor.sims = RecordingSims(executor.sims)
    rows = []
    learner.train(rows.append)
    episodes = executor.sims.recorded()
    assert len(episodes) == rows[-1]["episodes"]  # training rollouts and evaluation episodes
    assert sum(len(actions) for _, _, actions in episodes) == rows[-1]["timesteps"]
    # an episode replayed open loop from its first state visits the states training visited: it
    # ends (Hopper falls) exactly where the recorded one did
    env = make_env("Hopper-v5")
    model, data = env.unwrapped.model, mujoco.MjData(env.unwrapped.model)
    for qpos, qvel, actions in episodes[:5]:
        mujoco.mj_resetData(model, data)
        data.qpos[:], data.qvel[:] = qpos, qvel
        mujoco.mj_forward(model, data)
        health = []
        for action in actions:
            data.ctrl[:] = action
            mujoco.mj_step(model, data, nstep=env.unwrapped.frame_skip)
            health.append(healthy(data))
        assert all(health[:-1]) and (not health[-1] or len(actions) == 1000)
    env.close()
    executor.close()


def test_the_ceiling_replays_a_set_of_episodes_in_the_same_order_however_it_was_recorded():
    rng = np.random.default_rng(0)
    env = make_env("Swimmer-v5")
    qpos0, qvel0 = env.unwrapped.init_qpos, env.unwrapped.init_qvel
    env.close()
    episodes = [(qpos0 + 0.01 * k, qvel0.copy(), rng.uniform(-1, 1, size=(50, 2))) for k in range(6)]
    order = [e[0][0] for e in replay_order(episodes)]
    assert (
        order
        == [e[0][0] for e in replay_order(episodes[::-1])]
        == [e[0][0] for e in replay_order(episodes[2:] + episodes[:2])]
    )
    assert sorted(order) == sorted(e[0][0] for e in episodes)
    probe = raw_ceiling("Swimmer-v5", 0.2, episodes=episodes)
    assert probe["episodes"] == 6 and probe["steps"] > 0


def test_the_bench_compares_each_stretch_with_the_ceiling_probes_on_either_side_of_it():
    """meps_dist_cli.bench: K iterations in nearly equal stretches, and the ratio as the steps made
    over the steps the mean of each stretch's two probes would have made in the same time."""
    import pytest

    from meps_dist_cli.bench import bracketed_ratio, equal_split_idle, stretch_sizes

    assert stretch_sizes(10, 2) == [5, 5] and stretch_sizes(7, 3) == [3, 2, 2] and stretch_sizes(2, 5) == [1, 1]
    assert stretch_sizes(1, 1) == [1]
    # a machine that slows from 100 to 60 steps/s: a stretch of 10 s at 72 steps/s ran at 0.9 of
    # the 80 its probes average, the next at 1.0 of 60; a single probe after would say 0.68 for the first
    ratio, ceiling = bracketed_ratio([720, 300], [10.0, 5.0], [100.0, 60.0, 60.0])
    assert ratio == pytest.approx(1020 / (10 * 80 + 5 * 60)) and ceiling == pytest.approx((10 * 80 + 5 * 60) / 15)
    assert bracketed_ratio([500], [5.0], [100.0, 100.0]) == (1.0, 100.0)
    with pytest.raises(ValueError):
        bracketed_ratio([1, 2], [1.0, 1.0], [1.0, 1.0])
    # equal work at 100 and 80 steps/s: the slower takes 1.25 times as long, the faster idles 0.2 of it
    assert equal_split_idle([100.0, 80.0]) == pytest.approx(0.1) and equal_split_idle([50.0, 50.0, 50.0]) == 0.0
