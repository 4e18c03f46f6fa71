"""The seed plan: every random number is a pure function of its keys.

Keys are (run seed, stream, iteration, job id, ...). Nothing depends on which worker ran a job,
how many workers there are, or in which order jobs finished, so a run is bit-identical at any
worker count and after a resume, and a checkpoint needs no pickled generator state.
"""

from __future__ import annotations

import numpy as np

# Streams keep the generators of different purposes independent for the same (iteration, job).
STREAM_ASK = 0  # the strategy's own sampling: noise offsets, CMA-ES candidates
STREAM_ROLLOUT = 1  # per training job: environment reset seed and parameter-draw seed
STREAM_EVAL = 2  # per evaluation episode: environment reset seed (the same every iteration)
STREAM_EVAL_EACH = 3  # per (iteration, evaluation episode): eval_seeds = "per_evaluation"
STREAM_INIT = 4  # the first mean of a policy that does not start at zero (an MLP's hidden weights)


def seed_sequence(run_seed: int, *keys: int) -> np.random.SeedSequence:
    """A SeedSequence for (run_seed, *keys); keys must be non-negative ints."""
    return np.random.SeedSequence(entropy=int(run_seed), spawn_key=tuple(int(k) for k in keys))


def generator(run_seed: int, *keys: int) -> np.random.Generator:
    """A PCG64 Generator that depends only on (run_seed, *keys)."""
    return np.random.Generator(np.random.PCG64(seed_sequence(run_seed, *keys)))


def rollout_seeds(run_seed: int, iteration: int, job_id: int) -> tuple[int, int]:
    """(env_seed, draw_seed) of training job `job_id` in `iteration`."""
    env_seed, draw_seed = seed_sequence(run_seed, STREAM_ROLLOUT, iteration, job_id).generate_state(2)
    return int(env_seed), int(draw_seed)


def eval_seed(run_seed: int, episode: int) -> int:
    """Environment seed of evaluation episode `episode`: fixed for the whole run, so successive
    evaluations of mu differ only because mu (and the normaliser) changed."""
    return int(seed_sequence(run_seed, STREAM_EVAL, episode).generate_state(1)[0])


def evaluation_seed(run_seed: int, iteration: int, episode: int) -> int:
    """Environment seed of episode `episode` of the evaluation of the mean that iteration
    `iteration` starts from (the final mean's: the iteration after the last), under
    eval_seeds = "per_evaluation": each evaluation plays episodes of its own, so the mean of many
    evaluations estimates the policy's return, not its return on a few fixed starts."""
    return int(seed_sequence(run_seed, STREAM_EVAL_EACH, iteration, episode).generate_state(1)[0])


def init_seed(run_seed: int) -> int:
    """The seed of the first mean's draws (core/policy.PolicyShape.initial)."""
    return int(seed_sequence(run_seed, STREAM_INIT).generate_state(1)[0])
