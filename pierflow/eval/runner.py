"""Running one controller's episodes: one episode loop, and where the episodes run as a strategy.

A benchmark asks, for each controller, one row per case in the order of the cases.  How they are
produced is a ``Strategy``; the outcome does not depend on it (``tests/test_bench.py`` and
``tests/test_runner.py`` check):

* ``Lockstep`` steps every episode together with ``sim.run_batch``: one batched controller call per
  planning instant across every episode still running.  It needs every row of a batch to get the
  decision of a single query (``Controller.lockstep_exact``): int8 quantises each query of a batch
  on its own range (``ort_backend.Int8Session``), DDPM and DDIM draw each row's fresh noise from its
  own episode's seeded stream, and the MPC keeps one warm start per episode (``View.episode``).
* ``EpisodeByEpisode`` runs one ``sim.run_episode`` after the other in this process.
* ``ProcessPool`` runs ``sim.run_episode`` in ``workers`` processes, each holding one controller.

``pick`` chooses as the benchmark does by default (``mode="auto"``): lockstep for a built-in learned
controller that is lockstep-exact, or an outside controller whose class declares
``lockstep_exact = True`` itself; the process pool for the others (MPC and CBF solve one
optimisation per episode and step, which no batch shares).  Lockstep is an evaluation speed-up
only: a learned controller's *latency* is the single-query protocol of ``pierflow.eval.latency``.

Writing another executor (a cluster, say) means writing one ``Strategy``:

* ``run(job, scenarios, controller, done)`` returns one ``Episode`` per scenario, in scenario order,
  and calls ``done(n)`` as ``n`` episodes finish (progress).  ``controller`` is the job's controller,
  already loaded in this process; an executor that runs elsewhere sends ``job`` (a picklable
  ``Job``) and groups of scenarios (``groups``) to its workers and calls ``run_group(job, group,
  lockstep=lockstep(controller, job.name))`` there, which loads the controller once per worker
  process (``worker_controller``) and keeps it for the worker's later groups.
* ``info(scenarios)`` returns ``{"mode": ..., ...}``: how it ran, recorded in the controller's summary.

Seeds and order belong to the cases, not to the workers, so any grouping gives the same rows.
"""
from __future__ import annotations

import multiprocessing as mp
import sys
import time
import uuid
from dataclasses import dataclass, field
from typing import Callable, NamedTuple

from .. import threads as torch_threads
from ..env import protocol as protocols
from ..env.controller import Controller
from ..env.sim import run_batch, run_episode
from ..errors import PierflowError
from ..registry import REGISTRY, load_controller, lookup
from .results import BenchError
from .stats import summarize_ms


class Episode(NamedTuple):
    """One episode's row of the results document, and its per-plan closed-loop latency in ms
    (empty in lockstep: no single decision is timed there)."""
    row: dict
    latency_ms: list


@dataclass
class Job:
    """One controller's run: its row name, its keywords, the protocol that scores it, and the
    caller's own instance when there is one (``bench.run([MyController()])``).  Picklable, so a
    worker elsewhere can load the controller from it; ``key`` tells one run's job from another's."""
    name: str
    kwargs: dict = field(default_factory=dict)
    protocol: protocols.Protocol | str | None = None
    controller: Controller | None = None
    key: str = field(default_factory=lambda: uuid.uuid4().hex)

    def __post_init__(self):
        self.protocol = protocols.get(self.protocol)

    def load(self) -> Controller:
        """The caller's instance, or the controller ``name`` built from the registry with ``kwargs``."""
        return self.controller if self.controller is not None else load_controller(self.name, **self.kwargs)


# ----------------------------------------------------------------------------------------
# the episode loop every strategy runs
# ----------------------------------------------------------------------------------------
_WORKER: dict = {}      # this process's controller for the job it last ran: {"key", "controller"}


def worker_controller(job: Job, controller: Controller | None = None) -> Controller:
    """The job's controller in this process, loaded once (``controller``: one already loaded, e.g.
    inherited by a forked worker) and kept while the process runs groups of the same job.  A worker
    of a process that uses torch runs one intra-op thread: the workers share the cores."""
    if _WORKER.get("key") != job.key:
        _WORKER.clear()
        ctrl = controller if controller is not None else job.load()
        if "torch" in sys.modules:
            torch_threads.set_threads(1)
        _WORKER.update(key=job.key, controller=ctrl)
    return _WORKER["controller"]


def run_group(job: Job, scenarios, lockstep: bool = False, batch_size: int | None = None,
              controller: Controller | None = None, done: Callable[[int], None] | None = None) -> list[Episode]:
    """The episodes of ``scenarios``, in their order: in lockstep (``sim.run_batch``, batches of
    ``batch_size``, default all) or one after the other (``sim.run_episode``).  ``controller``
    defaults to this process's controller of ``job`` (``worker_controller``)."""
    ctrl = controller if controller is not None else worker_controller(job)
    out = []
    if lockstep:
        size = batch_size or max(len(scenarios), 1)
        for i in range(0, len(scenarios), size):
            res = run_batch(scenarios[i:i + size], ctrl, progress=done, protocol=job.protocol)
            out += [Episode(r.row(job.name), []) for r in res]
        return out
    for s in scenarios:
        r = run_episode(s, ctrl, protocol=job.protocol)
        out.append(Episode(r.row(job.name), r.latency_ms))
        if done:
            done(1)
    return out


def groups(scenarios, size: int) -> list[list]:
    """Consecutive groups of at most ``size`` scenarios (the units an executor hands its workers)."""
    if size < 1:
        raise BenchError(f"a group holds at least one scenario, got {size}")
    return [list(scenarios[i:i + size]) for i in range(0, len(scenarios), size)]


# ----------------------------------------------------------------------------------------
# strategies
# ----------------------------------------------------------------------------------------
class Strategy:
    """Where and how one controller's episodes run (the module docstring gives the contract)."""

    mode = ""

    def run(self, job: Job, scenarios, controller: Controller, done=None) -> list[Episode]:
        raise NotImplementedError

    def info(self, scenarios) -> dict:
        return {"mode": self.mode}


class Lockstep(Strategy):
    """Every episode in one ``sim.run_batch`` (or in batches of ``batch_size``), in this process."""

    mode = "lockstep"

    def __init__(self, batch_size: int | None = None):
        self.batch_size = batch_size

    def run(self, job, scenarios, controller, done=None):
        return run_group(job, scenarios, True, self.batch_size, controller, done)

    def info(self, scenarios) -> dict:
        return {"mode": self.mode, "batch_size": self.batch_size or len(scenarios)}


class EpisodeByEpisode(Strategy):
    """One ``sim.run_episode`` after the other, in this process."""

    mode = "sequential"

    def run(self, job, scenarios, controller, done=None):
        return run_group(job, scenarios, controller=controller, done=done)

    def info(self, scenarios) -> dict:
        return {"mode": self.mode, "workers": 1}


class ProcessPool(Strategy):
    """``sim.run_episode`` in ``workers`` processes of this machine, one case per task.  Forked
    workers inherit the controller loaded here; spawned ones load their own from the job."""

    mode = "parallel"

    def __init__(self, workers: int):
        self.workers = int(workers)

    def run(self, job, scenarios, controller, done=None):
        ctx = mp.get_context("fork" if "fork" in mp.get_all_start_methods() else "spawn")
        inherit = controller if ctx.get_start_method() == "fork" else None
        out = []
        with ctx.Pool(self.workers, initializer=_pool_init, initargs=(job, inherit)) as pool:
            for episode in pool.imap(_pool_episode, scenarios, chunksize=1):
                out.append(episode)
                if done:
                    done(1)
        return out

    def info(self, scenarios) -> dict:
        return {"mode": self.mode, "workers": self.workers}


def _pool_init(job: Job, controller: Controller | None) -> None:
    worker_controller(job, controller)
    _WORKER["job"] = job


def _pool_episode(scenario) -> Episode:
    return run_group(_WORKER["job"], [scenario])[0]


def lockstep(ctrl: Controller, name: str) -> bool:
    """Whether ``auto`` runs ``ctrl`` in lockstep: a built-in learned controller that is lockstep-exact,
    or a controller from outside the package whose class declares ``lockstep_exact = True`` itself."""
    if name in REGISTRY:
        return bool(ctrl.learned and ctrl.lockstep_exact)
    declared = any("lockstep_exact" in vars(c) for c in type(ctrl).__mro__ if c not in (Controller, object))
    return declared and bool(ctrl.lockstep_exact)


def pick(mode, controller: Controller, name: str, workers: int = 2, batch_size: int | None = None) -> Strategy:
    """The strategy of ``mode``: a ``Strategy`` itself, ``"auto"`` (``lockstep`` decides between
    lockstep and the pool), ``"lockstep"``, ``"parallel"`` (one worker: episode by episode, as that
    is what runs) or ``"sequential"``."""
    if isinstance(mode, Strategy):
        return mode
    if mode == "auto":
        mode = "lockstep" if lockstep(controller, name) else "parallel"
    if mode == "lockstep":
        return Lockstep(batch_size)
    if mode == "sequential" or (mode == "parallel" and workers <= 1):
        return EpisodeByEpisode()
    if mode == "parallel":
        return ProcessPool(workers)
    raise BenchError(f"unknown evaluation mode {mode!r}")


# ----------------------------------------------------------------------------------------
# one controller's evaluation
# ----------------------------------------------------------------------------------------
def run_job(job: Job, scenarios, strategy: Strategy, controller: Controller, progress: bool = True):
    """``(rows, info)`` of one controller: the strategy's episodes, with a progress bar, the wall
    time, and, where single decisions were timed, their closed-loop latency."""
    from ..progress import bar as progress_bar
    t0 = time.perf_counter()
    bar = progress_bar(len(scenarios), job.name, "ep", enabled=progress)
    try:
        episodes = strategy.run(job, scenarios, controller, bar.update if bar else None)
    finally:
        if bar:
            bar.close()
    if len(episodes) != len(scenarios):
        raise BenchError(f"{type(strategy).__name__} returned {len(episodes)} episodes for {len(scenarios)} cases")
    info = strategy.info(scenarios)
    info = {"mode": info.pop("mode"), "threads": torch_threads.set_threads(None), **info,
            "wall_s": round(time.perf_counter() - t0, 3)}
    plan_ms = [ms for e in episodes for ms in e.latency_ms]
    if plan_ms:
        info["closed_loop_latency_ms"] = summarize_ms(plan_ms)
    return [e.row for e in episodes], info


def evaluate(name: str, scenarios, workers: int = 2, controller_kwargs: dict | None = None,
             mode="auto", batch_size: int | None = None, progress: bool = True,
             threads: int | None = 1, protocol=None, controller: Controller | None = None) -> tuple[list, dict]:
    """Run controller ``name`` on every scenario; returns ``(rows, info)``.

    ``rows`` are the per-episode rows of the results document, in scenario order; ``info`` says how
    they ran (``run_job``).  ``mode`` picks the strategy (``pick``; a ``Strategy`` is taken as it
    is).  ``threads`` fixes the torch thread count for the run and restores it after (default 1:
    on a shared machine more threads than free cores slow batched inference down several-fold;
    ``None`` leaves it).  ``protocol`` scores the episodes (goal tolerance, robot radius); the
    scenarios carry its time limit already.  ``controller`` runs that instance under ``name``
    instead of loading ``name``.
    """
    job = Job(name, dict(controller_kwargs or {}), protocol, controller)
    return evaluate_job(job, scenarios, mode, workers, batch_size, threads, progress)[:2]


def evaluate_job(job: Job, scenarios, mode="auto", workers: int = 2, batch_size: int | None = None,
                 threads: int | None = 1, progress: bool = True):
    """``(rows, info, controller)``: ``evaluate`` for a ``Job``, with the controller it loaded once
    (the strategy's forked workers inherit it; the benchmark then times its latency)."""
    with torch_threads.using(threads):
        ctrl = job.load()
        rows, info = run_job(job, scenarios, pick(mode, ctrl, job.name, workers, batch_size), ctrl, progress)
    return rows, info, ctrl


# ----------------------------------------------------------------------------------------
# what a protocol asks of a controller, replays, availability
# ----------------------------------------------------------------------------------------
def entries(names) -> list[tuple[str, Controller | None]]:
    """``(row name, instance or None)`` for the names and ``Controller`` instances of a benchmark; an
    instance is named after its ``name`` (else its class), numbered where two would share one."""
    out, seen = [], set()
    for item in names:
        if isinstance(item, Controller):
            base = item.name if item.name != Controller.name else type(item).__name__
            name = next(f"{base}-{i}" if i else base for i in range(len(names) + 1)
                        if (f"{base}-{i}" if i else base) not in seen)
            out.append((name, item))
        elif isinstance(item, str):
            out.append((item, None))
            name = item
        else:
            raise BenchError(f"bench: a controller is a name or a pierflow.Controller, got {type(item).__name__}")
        seen.add(name)
    return out


def protocol_kwargs(name: str, kwargs: dict, protocol=None) -> dict:
    """The controller keywords a protocol implies (its spec's ``protocol_keywords``, the CBF's
    ``margin`` from the protocol's ``cbf_margin_m``); explicit keywords win."""
    kwargs = dict(kwargs)
    proto = protocols.get(protocol)
    spec = lookup(name)
    for key, attr in ((spec and spec.protocol_keywords) or {}).items():
        kwargs.setdefault(key, getattr(proto, attr))
    return kwargs


def rerun(rows, name: str, controller_kwargs: dict | None = None, protocol=None):
    """Replay episodes (rows of a results file) one by one, keeping trajectories and plans.

    Returns ``(scenarios, results)``; for a deterministic controller the outcome is the one
    recorded (the rows come from a lockstep or an episode-wise run: same arithmetic) when
    ``protocol`` is the one the results were run under (default ``paper``).
    """
    from .cases import scenario_from_id
    proto = protocols.get(protocol)
    ctrl = load_controller(name, **protocol_kwargs(name, controller_kwargs or {}, proto))
    scen = proto.apply([scenario_from_id(r["scenario"]) for r in rows])
    return scen, [run_episode(s, ctrl, keep_plans=True, protocol=proto) for s in scen]


def available(names, **kwargs) -> list[str]:
    """The controllers of ``names`` that load here (their module and weights exist)."""
    ok = []
    for name in names:
        try:
            load_controller(name, **kwargs.get(name, {}))
            ok.append(name)
        except PierflowError as exc:
            print(f"{name}: not available ({exc})")
    return ok
