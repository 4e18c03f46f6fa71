import os

os.environ.setdefault("MUJOCO_GL", "egl")  # offscreen rendering for the video tests
# Local Ray clusters of the tests stay on 127.0.0.1; Ray reads this at import (before any test module).
os.environ.setdefault("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0")

import dataclasses

import pytest

from meps_dist.core.envs import task_info
from meps_dist.core.noise import NoiseTable
from meps_dist.engine.configure import resolve
from meps_dist.engine.executor import SerialExecutor, WorkerSpec
from meps_dist.engine.learner import WALL_CLOCK_FIELDS, Learner

TOY = "meps_dist/LinearTarget-v0"
SMALL_TABLE = 200_000


def make_learner(algo, env_id=TOY, overrides=(), preset=None, **run_fields):
    """A Learner on the serial executor with a small noise table."""
    overrides = [f"noise_table_size={SMALL_TABLE}", *overrides]
    run, algo_config = resolve(algo, env_id, preset, overrides, **run_fields)
    task = task_info(run.env_id, run.max_episode_steps, run.env_kwargs)
    table = NoiseTable(run.noise_seed, run.noise_table_size)
    spec = WorkerSpec(run.env_id, run.noise_seed, run.noise_table_size, run.max_episode_steps, run.rollout_backend, run.env_kwargs)
    executor = SerialExecutor(spec, table)
    return Learner(run, algo_config, task, executor, table)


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
