"""Executors run rollout jobs wherever the environments live. The learner talks only to this
interface; the serial executor runs everything in process, the Ray executor on actors."""

from __future__ import annotations

import os
import pickle
import time
from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import Sequence

from meps_dist.core.envs import make_env
from meps_dist.core.machine import cpu_info
from meps_dist.core.messages import RolloutContext, RolloutJob, RolloutResult
from meps_dist.core.noise import NoiseTable
from meps_dist.core.rollout import JobFailure, run_jobs
from meps_dist.core.sims import Sims, fast_path_for, make_sims
from meps_dist.errors import MepsError, RolloutError


@dataclass(frozen=True)
class WorkerSpec:
    """All a worker needs to build its environment and its copy of the noise table."""

    env_id: str
    noise_seed: int
    noise_table_size: int
    max_episode_steps: int | None = None
    backend: str = "auto"  # RunConfig.rollout_backend
    env_kwargs: dict | None = None  # RunConfig.env_kwargs

    def make_env(self):
        return make_env(self.env_id, self.max_episode_steps, self.env_kwargs)

    def make_sims(self) -> Sims:
        return make_sims(self.make_env, self.backend)

    def backend_note(self) -> str:
        """One line on how rollouts step the task: the fast MuJoCo path, or gymnasium and why."""
        env = self.make_env()
        try:
            kind, why = fast_path_for(env)
        finally:
            env.close()
        return (
            f"meps-dist: rollouts on the fast MuJoCo path ({kind})"
            if kind
            else f"meps-dist: rollouts step through gymnasium: {why}"
        )


class Executor(ABC):
    """Evaluates a list of jobs under one context and returns their results in job-id order.

    Counters the learner reads per iteration: `bytes_sent` / `bytes_received` (pickled messages
    and the context), `busy_s` (seconds workers spent computing), `workers`.
    """

    workers: int = 1
    bytes_sent: int = 0
    bytes_received: int = 0
    busy_s: float = 0.0

    @abstractmethod
    def evaluate(self, context: RolloutContext, jobs: Sequence[RolloutJob]) -> list[RolloutResult]: ...

    def worker_info(self) -> list[dict]:
        """name, pid and CPU (core/machine.cpu_info) of every worker."""
        return []

    def close(self) -> None:
        """Release environments and workers."""

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


class SerialExecutor(Executor):
    """Runs every job in this process, one after another.

    NOTE: it pickles the context, every job and every result on the way, as a network would, so a
    message that a Ray worker could not receive fails here first (EvoTorch's test executor idea).
    """

    def __init__(self, spec: WorkerSpec, table: NoiseTable | None = None):
        self.spec = spec
        self.table = table if table is not None else NoiseTable(spec.noise_seed, spec.noise_table_size)
        self.sims = spec.make_sims()
        self.bytes_sent = 0
        self.bytes_received = 0

    def evaluate(self, context, jobs):
        sent = pickle.dumps((context, list(jobs)), protocol=pickle.HIGHEST_PROTOCOL)
        self.bytes_sent += len(sent)
        context, jobs = pickle.loads(sent)
        start = time.perf_counter()
        results = run_jobs(self.sims, self.table, context, jobs)
        if isinstance(results, JobFailure):
            raise RolloutError(results.message(context.iteration))
        self.busy_s += time.perf_counter() - start
        received = pickle.dumps(results, protocol=pickle.HIGHEST_PROTOCOL)
        self.bytes_received += len(received)
        return sorted(pickle.loads(received), key=lambda r: r.job_id)

    def worker_info(self) -> list[dict]:
        return [{"name": "the serial executor", "pid": os.getpid(), "cpu": cpu_info()}]

    def close(self):
        self.sims.close()


EXECUTOR_ENTRY_POINTS = "meps_dist.executors"


def make_executor(run, spec: WorkerSpec, table: NoiseTable, say=print) -> Executor:
    """The executor `run.executor` names: the serial one here, any other (Ray's) from the package
    that registers it under the `meps_dist.executors` entry point, so that the library never
    imports Ray (workers/ registers "ray" in pyproject.toml)."""
    if run.executor == "serial":
        return SerialExecutor(spec, table)
    from importlib.metadata import entry_points

    found = [ep for ep in entry_points(group=EXECUTOR_ENTRY_POINTS) if ep.name == run.executor]
    if not found:
        raise MepsError(
            f"no executor {run.executor!r} is installed (entry point group {EXECUTOR_ENTRY_POINTS!r}); "
            f"reinstall meps-dist (`pip install -e .` in the repository), or use --executor serial"
        )
    return found[0].load()(spec, run, say)
