"""The job feed of one executor: the jobs of an iteration that no worker holds yet, taken by the
workers themselves whenever slots of theirs are free (`dealing = "feed"`, see ray_executor.py).

A worker steps its episodes in lockstep; when some end and its own jobs are all started, it takes
more from here, so its lockstep stays full and the workers run out of work together, however
unequal the episodes are (Hopper's end when the robot falls). A take is capped at the taker's
fair share (the jobs put over the workers that share the feed, less what it took, or the jobs
left over the workers if that is more), so one worker whose slots all free at once (equal
episodes, as on HalfCheetah) does not empty the feed alone. A chunk that takes from the feed
runs until the feed is empty: on a call of many long episodes it can be silent for longer than
worker_timeout_s, and then the executor's `alive` ping is what tells it is working.
The feed remembers who took what, so that the jobs of a worker that dies run again.
"""

from __future__ import annotations

import math
from collections import deque

import ray


class JobFeed:
    def __init__(self):
        self.call = -1
        self.queue: deque = deque()
        self.sharers = 1
        self.share = 0
        self.taken: dict[int, list] = {}

    def put(self, call: int, jobs: list, sharers: int) -> None:
        """The jobs of executor call `call`, shared by `sharers` workers; a former call's are dropped."""
        self.call, self.queue, self.taken = call, deque(jobs), {}
        self.sharers = max(1, sharers)
        self.share = math.ceil(len(jobs) / self.sharers)

    def take(self, call: int, token: int, k: int) -> list:
        """Up to `k` jobs of `call` for the chunk `token`, at most its fair share of those left;
        none once the call is over or the feed is empty."""
        if call != self.call or not self.queue:
            return []
        mine = self.taken.get(token, ())
        n = min(k, len(self.queue), max(math.ceil(len(self.queue) / self.sharers), self.share - len(mine)))
        out = [self.queue.popleft() for _ in range(n)]
        self.taken.setdefault(token, []).extend(out)
        return out

    def takers(self, call: int) -> list[int]:
        """The tokens of the chunks of `call` that took jobs so far."""
        return list(self.taken) if call == self.call else []

    def reclaim(self, call: int, token: int) -> list:
        """The jobs the chunk `token` took (its worker died): they run again elsewhere."""
        return self.taken.pop(token, []) if call == self.call else []


# NOTE: no CPU: it only hands out jobs; one thread, so that takes are served one at a time
RemoteJobFeed = ray.remote(num_cpus=0, max_restarts=0, max_task_retries=0)(JobFeed)
