"""The latency protocol: how long one decision of a controller takes, single query.

Paper, Sec. V (Table II, "Mean / P95 latency"): the time from an observation to the chosen
action chunk.  Our protocol, the same for every controller:

1. ``load_controller(name)`` (reference weights in ``data/`` unless a checkpoint is given);
   the torch thread count is fixed (``threads``, default 1) and recorded.
2. Closed-loop episodes of the *evaluation* family are driven by the controller itself,
   exactly as ``sim.run_episode`` does (plan, execute ``execute_steps`` commands, replan), so
   every timed query is a real state the controller meets, with its warm starts.
3. Each ``controller.plan(view)`` is timed with ``time.perf_counter``.  The first ``warmup``
   decisions (>= 20) are executed but not recorded (lazy initialisation, allocator, caches).
4. For learned controllers the bare network call of the same decision,
   ``controller.network_forward(view)``, is timed on the same view, interleaved with ``plan``
   (alternating which goes first), giving ``network_ms``: the overhead of the selector and the
   Python around the network is ``latency_ms - network_ms``.
5. Until ``queries`` decisions are recorded; episodes continue through the family from
   index ``seed``.

The report is a ``{"mean", "p50", "p95", "max", "n"}`` block per controller
(``stats.summarize_ms``), with the machine it ran on.  Numbers depend on the machine and its
load: compare controllers measured side by side.
"""
from __future__ import annotations

import argparse
import time

import numpy as np

from .controller import Controller, load_controller, parse_names
from .errors import PierflowError
from . import protocol as protocols
from .io import atomic_write_json
from .scenarios import sample
from .sim import BatchSim
from .stats import machine_info, summarize_ms

WARMUP_MIN = 20


def load(name: str, **kwargs) -> Controller:
    """``load_controller`` with a one-line error when a controller's module or weights are missing."""
    try:
        return load_controller(name, **kwargs)
    except ModuleNotFoundError as exc:
        raise PierflowError(f"controller {name!r} is not available ({exc})") from None
    except FileNotFoundError as exc:
        raise PierflowError(f"controller {name!r}: {exc}") from None


def set_threads(threads: int | None) -> int | None:
    """Fix the torch intra-op thread count (``None`` leaves it); returns the count in force."""
    try:
        import torch
    except ImportError:  # pragma: no cover
        return None
    if threads is not None:
        torch.set_num_threads(int(threads))
    return torch.get_num_threads()


def measure(controller: Controller, queries: int = 300, warmup: int = WARMUP_MIN, seed: int = 0,
            family: str = "eval", scenarios=None, network: bool | None = None,
            max_episodes: int = 10_000, protocol=None) -> dict:
    """Time ``queries`` single decisions of ``controller`` along its own closed-loop episodes.

    Returns ``{"latency_ms": [...], "network_ms": [...] or None, "episodes": n,
    "decisions": total}`` with the raw per-query milliseconds (warm-up excluded).
    ``scenarios`` (a list) replaces the family when given (cycled through).  Episodes run
    under ``protocol`` (default ``paper``), as in the benchmark.
    """
    if queries < 1:
        raise PierflowError("latency: --queries must be at least 1")
    warmup = max(int(warmup), WARMUP_MIN)
    network = controller.learned if network is None else network
    lat, net = [], []
    decisions = 0
    episode = 0
    flip = False
    perf = time.perf_counter
    while len(lat) < queries:
        if episode >= max_episodes:
            raise PierflowError(f"latency: only {len(lat)} of {queries} queries after {episode} episodes")
        scen = scenarios[episode % len(scenarios)] if scenarios else sample(seed + episode, family)
        scen = protocols.get(protocol).apply([scen])[0]
        episode += 1
        sim = BatchSim([scen], protocol=protocol)
        controller.reset(scen)
        E_ = controller.execute_steps
        while not sim.done[0] and len(lat) < queries:
            view = sim.view([0]).item(0)
            record = decisions >= warmup
            if network and flip:
                t0 = perf()
                controller.network_forward(view)
                t_net = perf() - t0
            t0 = perf()
            plan = controller.plan(view)
            t_plan = perf() - t0
            if network and not flip:
                t0 = perf()
                controller.network_forward(view)
                t_net = perf() - t0
            flip = not flip
            decisions += 1
            if record:
                lat.append(t_plan * 1e3)
                if network:
                    net.append(t_net * 1e3)
            for u in np.asarray(plan.chunk)[:E_]:
                sim.step(u[None])
                if sim.done[0]:
                    break
    return {"latency_ms": lat, "network_ms": net if network else None, "episodes": episode,
            "decisions": decisions}


def controller_block(controller: Controller, queries: int, warmup: int = WARMUP_MIN, seed: int = 0,
                     threads: int | None = 1, protocol=None) -> dict:
    """The per-controller block of ``latency.json`` (also used beside ``bench`` runs)."""
    n_threads = set_threads(threads)
    t0 = time.perf_counter()
    raw = measure(controller, queries=queries, warmup=warmup, seed=seed, protocol=protocol)
    block = {"latency_ms": summarize_ms(raw["latency_ms"]),
             "network_ms": summarize_ms(raw["network_ms"]) if raw["network_ms"] is not None else None,
             "threads": n_threads, "queries": len(raw["latency_ms"]), "warmup": max(warmup, WARMUP_MIN),
             "episodes": raw["episodes"], "execute_steps": controller.execute_steps,
             "wall_s": round(time.perf_counter() - t0, 3)}
    if getattr(controller, "backend", None):
        block["backend"] = controller.backend
    return block


def protocol(queries: int, warmup: int, seed: int, threads) -> dict:
    return {"queries": queries, "warmup": max(warmup, WARMUP_MIN), "family": "eval", "seed": seed,
            "threads": threads, "timer": "time.perf_counter",
            "query": "controller.plan(view): one decision, single query, along closed-loop episodes "
                     "driven by the controller itself",
            "network": "controller.network_forward(view) on the same views, interleaved"}


def run(names, queries: int = 300, warmup: int = WARMUP_MIN, seed: int = 0, threads: int | None = 1,
        controller_kwargs: dict | None = None, log=print, protocol_name=None) -> dict:
    """Measure several controllers; returns the ``latency.json`` document (DESIGN.md)."""
    controller_kwargs = controller_kwargs or {}
    proto = protocols.get(protocol_name)
    doc = {"version": 1, "machine": machine_info(),
           "protocol": {**proto.to_dict(), **protocol(queries, warmup, seed, threads)}, "controllers": {}}
    for name in names:
        ctrl = load(name, **controller_kwargs.get(name, {}))
        block = controller_block(ctrl, queries, warmup, seed, threads, protocol=proto)
        doc["controllers"][name] = block
        if log:
            lm, nm = block["latency_ms"], block["network_ms"]
            extra = f"  network p50 {nm['p50']:.3f} ms" if nm else ""
            backend = f", {block['backend']}" if block.get("backend") else ""
            log(f"{name:>22}: mean {lm['mean']:.3f}  p50 {lm['p50']:.3f}  p95 {lm['p95']:.3f}  "
                f"max {lm['max']:.3f} ms  ({block['queries']} queries, {block['threads']} threads{backend}){extra}")
    doc["machine"]["torch_threads"] = set_threads(None)
    return doc


# ----------------------------------------------------------------------------------------
# command line
# ----------------------------------------------------------------------------------------
def parse_checkpoints(items, names) -> dict:
    """``--checkpoint PATH`` (one controller) or ``--checkpoint NAME=PATH`` (repeatable)."""
    out: dict = {}
    for item in items or []:
        if "=" in item and item.split("=", 1)[0] in names:
            name, path = item.split("=", 1)
        elif len(names) == 1:
            name, path = names[0], item
        else:
            raise PierflowError(f"--checkpoint {item!r}: with several controllers write NAME=PATH")
        out.setdefault(name, {})["checkpoint"] = path
    return out


def add_cli(sub) -> None:
    p = sub.add_parser("latency", help="single-query decision latency of controllers",
                       formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("--controllers", required=True, help="comma-separated names, e.g. pierflow,mpc")
    p.add_argument("--queries", type=int, default=300, help="timed decisions per controller")
    p.add_argument("--warmup", type=int, default=WARMUP_MIN, help=f"untimed decisions first (>= {WARMUP_MIN})")
    p.add_argument("--seed", type=int, default=0, help="first evaluation-family index")
    p.add_argument("--threads", type=int, default=1, help="torch threads (0: leave torch's default)")
    p.add_argument("--checkpoint", action="append", help="PATH or NAME=PATH (repeatable)")
    p.add_argument("--out", required=True)
    protocols.add_argument(p)
    p.set_defaults(func=_cli)


def _cli(args) -> int:
    names = parse_names(args.controllers)   # refuses unknown names (a PierflowError)
    threads = args.threads or None
    doc = run(names, queries=args.queries, warmup=args.warmup, seed=args.seed, threads=threads,
              controller_kwargs=parse_checkpoints(args.checkpoint, names), protocol_name=args.protocol)
    atomic_write_json(args.out, doc)
    print(f"wrote latency of {len(names)} controller(s) to {args.out}")
    return 0
