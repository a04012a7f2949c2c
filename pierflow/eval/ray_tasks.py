"""The benchmark's episodes as Ray tasks: a ``runner.Strategy`` on a cluster (``bench --ray``).

The cases of one controller are cut into consecutive groups (``runner.groups``); each group is a
task that calls ``runner.run_group`` on a worker, which loads the controller once per worker
process (``runner.worker_controller``) and keeps it for that worker's later groups.  A group runs
in lockstep where the benchmark would run the controller in lockstep (``runner.lockstep``: every
row of a batch gets the decision of a single query, so any grouping gives the same rows), and
episode by episode otherwise.  The groups come back in the cases' order, so the rows are the ones
``--workers`` gives (``study same-episodes``).  Retries of tasks whose worker died, Ctrl-C and
progress are ``pierflow.cluster``'s.
"""
from __future__ import annotations

import math
from contextlib import contextmanager

from . import runner


def _group(task: tuple) -> list:
    """One task ``(job, scenarios, lockstep, batch_size)``: the episodes of ``scenarios`` on this
    worker, with its controller of ``job`` (loaded once per worker)."""
    job, scenarios, lockstep, batch_size = task
    return runner.run_group(job, scenarios, lockstep, batch_size)


class RayTasks(runner.Strategy):
    """Groups of cases as tasks on ``cluster`` (a connected ``pierflow.cluster.Cluster``).

    ``group_size`` defaults to a share that keeps every CPU busy: ``IN_FLIGHT`` groups per CPU for
    episode-by-episode controllers (an MPC episode is seconds), one group per CPU in lockstep
    (a batch is cheaper the larger it is).
    """

    mode = "ray"

    def __init__(self, cluster, group_size: int | None = None, batch_size: int | None = None):
        self.cluster, self.group_size, self.batch_size = cluster, group_size, batch_size
        self._size = None

    def size(self, n: int, lockstep: bool) -> int:
        if self.group_size:
            return int(self.group_size)
        from ..cluster import IN_FLIGHT
        share = self.cluster.slots * (1 if lockstep else IN_FLIGHT)
        return max(1, math.ceil(n / share))

    def run(self, job, scenarios, controller, done=None):
        lock = runner.lockstep(controller, job.name)
        self._size = self.size(len(scenarios), lock)
        todo = runner.groups(scenarios, self._size)
        tasks = [(job, g, lock, self.batch_size) for g in todo]
        tick = (lambda task: done(len(task[1]))) if done else None
        return [e for episodes in self.cluster.imap(_group, tasks, on_result=tick) for e in episodes]

    def info(self, scenarios) -> dict:
        return {"mode": self.mode, "workers": self.cluster.slots, "group_size": self._size,
                "cluster": self.cluster.describe()}


@contextmanager
def strategy(address: str | None, batch_size: int | None = None, default="auto"):
    """``with strategy(args.ray) as mode: bench.run(..., mode=mode)``: ``RayTasks`` on the cluster at
    ``address`` (``"local"``: this machine), or ``default`` when ``address`` is ``None``."""
    if address is None:
        yield default
        return
    from ..cluster import Cluster
    with Cluster(address) as cluster:
        yield RayTasks(cluster, batch_size=batch_size)
