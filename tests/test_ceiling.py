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
    assert order == [e[0][0] for e in replay_order(episodes[::-1])] == [e[0][0] for e in replay_order(episodes[2:] + episodes[:2])]
    assert sorted(order) == sorted(e[0][0] for e in episodes)
    probe = raw_ceiling("Swimmer-v5", 0.2, episodes=episodes)
    assert probe["episodes"] == 6 and probe["steps"] > 0
