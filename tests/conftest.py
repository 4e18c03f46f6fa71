import os

os.environ.setdefault("MUJOCO_GL", "egl")  # offscreen rendering for the video tests
# Local Ray clusters of the tests stay on 127.0.0.1; Ray reads this at import (before any test module).
os.environ.setdefault("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0")


import pytest

from meps_dist.core.envs import task_info
from meps_dist.config.resolve import resolve
from meps_dist.engine.learner import WALL_CLOCK_FIELDS
from meps_dist.engine.run import build_learner

TOY = "meps_dist/LinearTarget-v0"
SMALL_TABLE = 200_000


def make_learner(algo, env_id=TOY, overrides=(), preset=None, **run_fields):
    """A Learner on the serial executor with a small noise table, built as every run is (engine/run.py)."""
    overrides = [f"noise_table_size={SMALL_TABLE}", *overrides]
    run, algo_config = resolve(algo, env_id, preset, overrides, **run_fields)
    return build_learner(run, algo_config, task_info(run.env_id, run.max_episode_steps, run.env_kwargs))


def train_rows(learner):
    rows = []
    learner.train(rows.append)
    learner.executor.close()
    return rows


def strip_wall_clock(rows):
    return [{k: v for k, v in row.items() if k not in WALL_CLOCK_FIELDS} for row in rows]


@pytest.fixture
def learner_factory():
    return make_learner
