"""The scorer (score_on = "scorer"): a call's evaluation episodes on a Ray actor of their own.

The scorer runs on the driver's node and takes no CPU from the cluster's count, while the workers
run the training episodes, when the evaluation episodes are at most a worker's share of the call:
ARS's 17 Hopper episodes (N = 8 and one evaluation) go 9 to one worker and 8 to the other, so
that one worker idles an episode's time every iteration. It pays where the driver's node has a
core that no worker uses, and costs where every core has a worker, so "workers" is the default
(measurements: experiments/results/bench/issue16/scorer/). The scorer is a process apart so that
a task that crashes its process takes the scorer with it, not the learner: its episodes then run
again on the workers, and a new scorer starts at the next call (after MAX_FAILED_STARTS losses in
a row the workers keep them). The numbers are the workers' (core/rollout.py, the same function).
"""

from __future__ import annotations

import contextlib
import math
from typing import Callable, Sequence

import ray
from ray import exceptions as ray_errors

from meps_dist.core.messages import NO_OFFSET, RolloutContext, RolloutJob, RolloutResult
from meps_dist.core.rollout import JobFailure
from meps_dist.errors import RolloutError
from workers.actor import RemoteRolloutWorker
from workers.pool import ALIVE_TIMEOUT_S, MAX_FAILED_STARTS, WORKER_LOST

SCORE_ON = ("scorer", "workers")


def is_mean_policy(job: RolloutJob) -> bool:
    """A job that runs the mean policy itself (an evaluation episode): no noise, no parameters of its own."""
    return job.noise_offset == NO_OFFSET and job.params is None and job.param_std == 0.0


class Scorer:
    def __init__(self, spec, log: Callable[[str], None], worker_timeout_s: float, score_on: str):
        self.spec, self.log, self.worker_timeout_s, self.score_on = spec, log, worker_timeout_s, score_on
        self.handle = None  # the actor, started at the first call that has work for it
        self._info = None
        self.losses = 0  # scorers lost in a row
        self.jobs_scored = 0  # evaluation jobs the scorer ran so far

    def jobs_of(self, jobs: Sequence[RolloutJob], workers: int) -> list[RolloutJob]:
        """The jobs of a call for the scorer: its evaluation episodes (mu itself, no noise), when
        the call has others for the workers and they are at most a worker's share of it
        (ceil(jobs / (workers + 1)))."""
        if self.score_on != "scorer" or self.losses >= MAX_FAILED_STARTS:
            return []
        scoring = [job for job in jobs if is_mean_policy(job)]
        if not scoring or len(scoring) == len(jobs) or len(scoring) > math.ceil(len(jobs) / (max(workers, 1) + 1)):
            return []
        return scoring

    def actor(self):
        """The scorer, started on the driver's node if there is none (its first call waits for it)."""
        if self.handle is None:
            from ray.util.scheduling_strategies import NodeAffinitySchedulingStrategy

            here = ray.get_runtime_context().get_node_id()
            # NOTE: hard affinity: with soft=True Ray put it on another node in 2 of 3 runs of
            # tests/test_multihost.py, where it died with that node
            self.handle = RemoteRolloutWorker.options(
                num_cpus=0, scheduling_strategy=NodeAffinitySchedulingStrategy(here, soft=False)
            ).remote(self.spec, -1, scorer=True)
            self._info = self.handle.info.remote()  # (its name, for messages)
        return self.handle

    def results(
        self, scored, context: RolloutContext, jobs: list, on_workers: Callable[[list], list]
    ) -> tuple[list[RolloutResult], int]:
        """(the scorer's results for `jobs`, their pickled bytes); if it is lost, the jobs run on
        the workers instead (`on_workers(jobs)`), and a new scorer starts at the next call."""
        handle = self.handle
        while True:
            try:
                out, _, size = ray.get(scored, timeout=self.worker_timeout_s)
                break
            except ray_errors.GetTimeoutError:
                try:  # slow (a loaded machine, a long episode) or gone?
                    if ray.get(handle.alive.remote(), timeout=ALIVE_TIMEOUT_S):
                        self.log(
                            f"meps-dist: the scorer has not answered for {self.worker_timeout_s:.0f} s, but is "
                            f"alive; waiting on"
                        )
                        continue
                except (ray_errors.RayError, ray_errors.GetTimeoutError):
                    pass
                reason = f"no answer for {self.worker_timeout_s:.0f} s"
            except WORKER_LOST as exc:
                reason = type(exc).__name__
            except ray_errors.RayError as exc:  # not a lost process: a message that could not be (de)serialised, say
                raise RolloutError(
                    f"a Ray call to the scorer failed: {type(exc).__name__}: {str(exc)[-3000:]}"
                ) from None
            self._lost(reason, len(jobs))
            return on_workers(jobs), 0
        self.losses = 0
        if isinstance(out, JobFailure):
            raise RolloutError(out.message(context.iteration))
        self.jobs_scored += len(jobs)
        return out, size

    def _lost(self, reason: str, episodes: int) -> None:
        self.losses += 1
        name = "the scorer"
        with contextlib.suppress(Exception):
            name = ray.get(self._info, timeout=0)["name"]
        self.close()
        later = (
            "a new scorer starts at the next call"
            if self.losses < MAX_FAILED_STARTS
            else f"after {MAX_FAILED_STARTS} scorers lost in a row, the workers run them from now on"
        )
        self.log(
            f"meps-dist: {name} lost ({reason}); its {episodes} evaluation episode(s) run again on the workers, "
            f"and {later}"
        )

    def close(self) -> None:
        if self.handle is not None:
            with contextlib.suppress(Exception):
                ray.kill(self.handle, no_restart=True)
            self.handle = None
