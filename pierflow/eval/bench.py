"""The benchmark of Table II: controllers on the same held-out scenarios, one outcome each.

Every controller runs the same list of scenarios: ``N`` consecutive members of the
evaluation family (``scenarios.suite("eval", N, start=S)``, seeds disjoint from training) or
the cases of a scenario file.  Each episode ends in exactly one outcome (``sim``: collision,
success or timeout, checked in that order after every 0.05 s step, collisions swept).

How episodes are run (the outcome does not depend on it; ``tests/test_bench.py`` checks):

* learned controllers (``controller.learned``) step all episodes in lockstep with
  ``sim.run_batch``: one batched network call per planning instant across every episode
  still running.  This is an evaluation speed-up only; their *latency* is the single-query
  latency protocol of ``pierflow.eval.latency``, measured beside the run.  It needs every row
  of a batch to get the decision of a single query (``controller.lockstep_exact``): int8 quantises
  each query of a batch on its own range (``ort_backend.Int8Session``), and DDPM and DDIM draw each
  row's fresh noise from its own episode's seeded stream, so an episode replayed alone repeats its
  recorded outcome.
* MPC and CBF (one optimisation per episode and step) run episode by episode
  (``sim.run_episode``) in ``workers`` parallel processes, each loading its own controller.
* a controller from outside the package (a ``Controller`` instance in ``names``, a name given to
  ``pierflow.register``, a ``module:Class`` or an entry point) runs episode by episode in the
  worker processes too, unless its class declares ``lockstep_exact = True`` itself.

Per controller the summary holds counts, rates (fractions) with 95 % Wilson intervals,
the freezing-robot timeouts apart (``frozen_rate``), the mean over episodes of each
episode's minimum clearance (surface distance, metres; negative for a collision), mean time
and path of the successful episodes, the latency blocks, and the wall time of the run.
"""
from __future__ import annotations

import argparse
import functools
import hashlib
import importlib.util
import json
import multiprocessing as mp
import sys
import time
from pathlib import Path

import numpy as np

from ..config import DATA_DIR, quick_or
from ..env import protocol as protocols
from ..env.controller import Controller
from ..env.scenarios import load as load_scenarios
from ..env.scenarios import suite
from ..env.sim import OUTCOMES, run_batch, run_episode
from ..errors import PierflowError
from ..io import atomic_write_json, read_json
from ..registry import REGISTRY, code_modules, load_controller, parse_names
from ..threads import set_threads
from . import latency as lat
from .stats import machine_info, summarize_ms, wilson

RESULTS_VERSION = 1
SHIPPED = DATA_DIR / "results" / "benchmark.json"        # the reference Table II run (paper protocol)
SHIPPED_LENIENT = DATA_DIR / "results" / "benchmark-lenient-15s.json"   # the first run, 15 s limit
NON_LEARNED_MODE = "parallel"
LEARNED_MODE = "lockstep"
# 2: an int8 learned row decides each query on its own quantisation range, and DDPM / DDIM with fresh
# noise run episode by episode.  3: the same decisions in lockstep (ort_backend.Int8Session; one noise
# stream per episode).  Pipeline steps that run episodes record it, so a change of how episodes are
# scored rebuilds them.
EVALUATION_VERSION = 3
FAMILY_CHOICES = ("eval", "val", "broad", "broad-eval", "broad-val")   # what --family accepts


class BenchError(PierflowError):
    """Bad benchmark input (arguments, results files)."""


# ----------------------------------------------------------------------------------------
# scenarios
# ----------------------------------------------------------------------------------------
def ids_digest(scenarios, ndigits: int | None = None) -> str:
    """A short fingerprint of the scenario list (ids and numbers), to check results agree; with
    ``ndigits`` every number is rounded first (``digest_1e9``: the last bits of a drawn case differ
    between CPUs, so two machines' runs of one family agree only to rounding)."""
    h = hashlib.sha256()
    for s in scenarios:
        d = s.to_dict()
        h.update(json.dumps(d if ndigits is None else _rounded(d, ndigits), sort_keys=True).encode())
    return h.hexdigest()[:16]


def _rounded(x, ndigits: int):
    if isinstance(x, float):
        return round(x, ndigits)
    if isinstance(x, dict):
        return {k: _rounded(v, ndigits) for k, v in x.items()}
    return [_rounded(v, ndigits) for v in x] if isinstance(x, list) else x


def _digests(scen) -> dict:
    return {"digest": ids_digest(scen), "digest_1e9": ids_digest(scen, 9)}


def same_cases(docs) -> bool:
    """Whether result documents were run on the same cases: one digest, or (runs on two CPUs) one
    ``digest_1e9``, the cases to 1e-9."""
    blocks = [d["scenarios"] for d in docs]
    if len({b.get("digest") for b in blocks}) == 1:
        return True
    return all("digest_1e9" in b for b in blocks) and len({b["digest_1e9"] for b in blocks}) == 1


def evaluation_suite(episodes: int, seed: int = 0, family: str = "eval"):
    """``episodes`` cases of ``family`` from index ``seed``, and their ``scenarios`` block.

    ``eval`` is the family Table II reports; ``val`` is the one to choose recipes and settings on.
    A family name stands for its eval range (``broad`` is ``broad-eval``); ``broad-val`` is broad's
    range to choose on.  Training ranges are refused: no benchmark runs on what a model saw.
    """
    from ..env.scenarios import FAMILY_VERSIONS, family_of, split
    if episodes < 1 or seed < 0:
        raise BenchError("--episodes must be >= 1 and --seed >= 0")
    if family not in FAMILY_CHOICES:
        raise BenchError(f"--family must be one of {', '.join(FAMILY_CHOICES)}, got {family!r}")
    name = split(family, "eval")
    scen = suite(name, episodes, start=seed)
    return scen, {"source": f"{name} family, indices {seed}..{seed + episodes - 1}", "family": name,
                  "family_version": FAMILY_VERSIONS[family_of(name)],
                  "start": seed, "count": len(scen), **_digests(scen)}


def file_suite(path):
    """The cases of a scenario file (validated; ``ScenarioError`` names what is wrong)."""
    scen = load_scenarios(path)
    if not scen:
        raise BenchError(f"scenario file {path}: holds no scenarios")
    return scen, {"source": str(path), "count": len(scen), **_digests(scen)}


def scenario_from_id(sid: str):
    """Rebuild a family's scenario from its id (``"eval-0000123"``, ``"broad-eval-0000042"``)."""
    from ..env.scenarios import FAMILIES, sample
    family, _, index = sid.rpartition("-")
    if family not in FAMILIES or not index.isdigit():
        raise BenchError(f"scenario id {sid!r} is not a member of a scenario family")
    return sample(int(index), family)


def code_digest(name: str, controller: Controller | None = None) -> str | None:
    """SHA-256 (12 hex) of the modules implementing controller ``name``: which code made a result.
    One module's is the hash of its file; a row behind the safety filter hashes the filter's file
    and then the wrapped policy's (``registry.code_modules``)."""
    try:
        h = hashlib.sha256()
        for module in code_modules(name, controller):
            h.update(Path(importlib.util.find_spec(module).origin).read_bytes())
        return h.hexdigest()[:12]
    except (PierflowError, ImportError, AttributeError, OSError, ValueError):
        return None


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


def rerun(rows, name: str, controller_kwargs: dict | None = None, protocol=None):
    """Replay episodes (rows of a results file) one by one, keeping trajectories and plans.

    Returns ``(scenarios, results)``; for a deterministic controller the outcome is the one
    recorded (the rows come from a lockstep or an episode-wise run: same arithmetic) when
    ``protocol`` is the one the results were run under (default ``paper``).
    """
    proto = protocols.get(protocol)
    ctrl = load_controller(name, **protocol_kwargs(name, controller_kwargs or {}, proto))
    scen = proto.apply([scenario_from_id(r["scenario"]) for r in rows])
    return scen, [run_episode(s, ctrl, keep_plans=True, protocol=proto) for s in scen]


# ----------------------------------------------------------------------------------------
# running episodes
# ----------------------------------------------------------------------------------------
_WORKER = {}


def _worker_init(name, kwargs, threads, protocol, controller=None):
    if "torch" in sys.modules:      # forked from a parent that uses torch: one thread each
        set_threads(threads)
    _WORKER["controller"] = controller if controller is not None else load_controller(name, **kwargs)
    _WORKER["name"] = name
    _WORKER["protocol"] = protocol


def _worker_episode(scenario):
    ctrl = _WORKER["controller"]
    res = run_episode(scenario, ctrl, protocol=_WORKER["protocol"])
    return res.row(_WORKER["name"]), res.latency_ms


def _progress_bar(total, desc, enabled):
    from ..progress import bar
    return bar(total, desc, "ep", enabled=enabled)


def lockstep(ctrl: Controller, name: str) -> bool:
    """Whether ``auto`` runs ``ctrl`` in lockstep: a built-in learned controller that is lockstep-exact,
    or a controller from outside the package whose class declares ``lockstep_exact = True`` itself."""
    if name in REGISTRY:
        return bool(ctrl.learned and ctrl.lockstep_exact)
    declared = any("lockstep_exact" in vars(c) for c in type(ctrl).__mro__ if c not in (Controller, object))
    return declared and bool(ctrl.lockstep_exact)


def evaluate(name: str, scenarios, workers: int = 2, controller_kwargs: dict | None = None,
             mode: str = "auto", batch_size: int | None = None, progress: bool = True,
             threads: int | None = 1, protocol=None, controller: Controller | None = None) -> tuple[list, dict]:
    """Run controller ``name`` on every scenario; returns ``(rows, info)``.

    ``rows`` are the per-episode rows of the results JSON, in scenario order.  ``mode``:
    ``"auto"`` (lockstep for learned controllers, parallel processes for the others),
    ``"lockstep"``, ``"parallel"`` or ``"sequential"`` (one process, ``run_episode``).
    ``info`` says how it ran (mode, workers, wall time, and for episode-wise runs the
    closed-loop per-plan latency measured inside the run).  ``threads`` fixes the torch
    thread count for the run (default 1: on a shared machine more threads than free cores
    slow batched inference down several-fold); ``None`` leaves it.  ``protocol`` scores the
    episodes (goal tolerance, robot radius); the scenarios carry its time limit already.
    ``controller`` runs that instance under ``name`` instead of loading ``name``.
    """
    kwargs = dict(controller_kwargs or {})
    before = set_threads(None)
    set_threads(threads)
    try:
        return _evaluate(name, scenarios, workers, kwargs, mode, batch_size, progress,
                         protocols.get(protocol), controller)
    finally:
        set_threads(before)


def _evaluate(name, scenarios, workers, kwargs, mode, batch_size, progress, protocol, given=None):
    t0 = time.perf_counter()
    if mode == "auto":
        probe = given or load_controller(name, **kwargs)
        mode = LEARNED_MODE if lockstep(probe, name) else NON_LEARNED_MODE
    else:
        probe = given
    bar = _progress_bar(len(scenarios), name, progress)
    info = {"mode": mode, "threads": set_threads(None)}
    plan_ms: list = []
    if mode == "lockstep":
        ctrl = probe or load_controller(name, **kwargs)
        rows = []
        size = batch_size or len(scenarios)
        for i in range(0, len(scenarios), size):
            part = scenarios[i:i + size]
            res = run_batch(part, ctrl, progress=(bar.update if bar else None), protocol=protocol)
            rows += [r.row(name) for r in res]
        info["batch_size"] = size
    elif mode == "sequential" or (mode == "parallel" and workers <= 1):
        ctrl = probe or load_controller(name, **kwargs)
        rows = []
        for s in scenarios:
            r = run_episode(s, ctrl, protocol=protocol)
            rows.append(r.row(name))
            plan_ms += r.latency_ms
            if bar:
                bar.update(1)
        info.update(mode="sequential", workers=1)       # what ran, also when "parallel" had one worker
    elif mode == "parallel":
        del probe
        ctx = mp.get_context("fork" if "fork" in mp.get_all_start_methods() else "spawn")
        rows = []
        with ctx.Pool(workers, initializer=_worker_init, initargs=(name, kwargs, 1, protocol, given)) as pool:
            for row, ms in pool.imap(_worker_episode, scenarios, chunksize=1):
                rows.append(row)
                plan_ms += ms
                if bar:
                    bar.update(1)
        info["workers"] = workers
    else:
        raise BenchError(f"unknown evaluation mode {mode!r}")
    if bar:
        bar.close()
    info["wall_s"] = round(time.perf_counter() - t0, 3)
    if plan_ms:
        info["closed_loop_latency_ms"] = summarize_ms(plan_ms)
    return rows, info


# ----------------------------------------------------------------------------------------
# metrics
# ----------------------------------------------------------------------------------------
def summarize(rows) -> dict:
    """Counts, rates with 95 % Wilson intervals, clearance, time and path of one controller."""
    n = len(rows)
    outcomes = [r["outcome"] for r in rows]
    bad = [o for o in outcomes if o not in OUTCOMES]
    if bad:
        raise BenchError(f"episode outcome(s) {sorted(set(bad))} not in {OUTCOMES}")
    out = {"episodes": n}
    for o in OUTCOMES:
        c = outcomes.count(o)
        out[o] = c
        out[f"{o}_rate"] = round(c / n, 6) if n else None
        out[f"{o}_ci95"] = list(wilson(c, n))
    frozen = sum(bool(r.get("frozen")) for r in rows)
    out["frozen"] = frozen
    out["frozen_rate"] = round(frozen / n, 6) if n else None
    out["slow_timeout"] = out["timeout"] - frozen          # escorted or slow, still moving
    out["slow_timeout_rate"] = round(out["slow_timeout"] / n, 6) if n else None
    clear = np.array([r["min_clearance_m"] for r in rows if r["min_clearance_m"] is not None], float)
    out["min_clearance_m"] = round(float(clear.mean()), 4) if clear.size else None
    out["min_clearance_worst_m"] = round(float(clear.min()), 4) if clear.size else None
    succ = [r for r in rows if r["outcome"] == "success"]
    out["success_time_s"] = round(float(np.mean([r["time_s"] for r in succ])), 4) if succ else None
    out["success_path_m"] = round(float(np.mean([r["path_m"] for r in succ])), 4) if succ else None
    filt = filter_summary(rows)
    if filt:
        out["filter"] = filt
    return out


def filter_summary(rows) -> dict | None:
    """How often a safety filter acted over these episodes (the rows' ``filter`` counts): the share
    of executed commands it changed, the mean change of a changed command and the largest, in m/s,
    and the stops it commanded on non-finite input; ``None`` for a row without a filter."""
    recs = [r["filter"] for r in rows if r.get("filter")]
    if not recs:
        return None
    n = sum(f["commands"] for f in recs)
    changed = sum(f["changed"] for f in recs)
    return {"commands": n, "changed": changed, "changed_share": round(changed / n, 6) if n else 0.0,
            "episodes_changed": sum(f["changed"] > 0 for f in recs),
            "mean_change_mps": round(sum(f["dv_sum"] for f in recs) / changed, 6) if changed else 0.0,
            "max_change_mps": round(max(f["dv_max"] for f in recs), 6),
            "stops": sum(f["stops"] for f in recs)}


# ----------------------------------------------------------------------------------------
# the benchmark
# ----------------------------------------------------------------------------------------
def run(names, scenarios, source: dict, workers: int = 2, latency_queries: int | None = None,
        controller_kwargs: dict | None = None, mode: str = "auto", batch_size: int | None = None,
        latency_threads: int = 1, threads: int | None = 1, progress: bool = True, log=print,
        protocol=None) -> dict:
    """Benchmark controllers ``names`` on ``scenarios``; returns the results document (book/formats.md).

    ``latency_queries`` (default 200, 40 in quick mode; 0 skips) single-query decisions per
    controller are timed by the latency protocol after its episodes.  Every scenario is scored
    under ``protocol`` (default ``paper``: its time limit replaces the scenario's own), and the
    CBF gets the protocol's margin unless its keywords say otherwise.  ``names`` may hold
    ``Controller`` instances beside names (``bench.run([MyController(), "mpc"], ...)``): each gets a
    row under its ``name``.
    """
    proto = protocols.get(protocol)
    scenarios = proto.apply(scenarios)
    controller_kwargs = controller_kwargs or {}
    latency_queries = quick_or(200, 40) if latency_queries is None else latency_queries
    doc = {"version": RESULTS_VERSION, "machine": machine_info(), "scenarios": dict(source),
           "protocol": {**proto.to_dict(),
                        "outcomes": list(OUTCOMES), "rates": "fractions, 95 % Wilson intervals",
                        "min_clearance_m": "mean over episodes of the episode's minimum surface distance",
                        "latency": lat.protocol(latency_queries, lat.WARMUP_MIN, 0, latency_threads),
                        "evaluation": {"learned": "lockstep (sim.run_batch)",
                                       "other": f"sim.run_episode in {workers} processes"}},
           "controllers": {}, "episodes": []}
    for name, given in _entries(names):
        kwargs = protocol_kwargs(name, controller_kwargs.get(name, {}), proto)
        code = code_digest(name, given)   # before the run: the code that is about to be used
        rows, info = evaluate(name, scenarios, workers=workers, controller_kwargs=kwargs, mode=mode,
                              batch_size=batch_size, progress=progress, threads=threads, protocol=proto,
                              controller=given)
        summary = summarize(rows)
        summary.update(info)
        if latency_queries:
            before = set_threads(None)
            ctrl = given or load_controller(name, **kwargs)
            block = lat.controller_block(ctrl, latency_queries, threads=latency_threads)
            ck = getattr(ctrl, "checkpoint_config", None)
            if isinstance(ck, dict) and ck.get("sha256"):
                summary["weights_sha256"] = ck["sha256"][:12]
            set_threads(before)
            summary["latency_ms"] = block["latency_ms"]
            summary["network_ms"] = block["network_ms"]
            summary["latency_threads"] = block["threads"]
            if block.get("backend"):
                summary["backend"] = block["backend"]
        else:
            summary["latency_ms"] = summary["network_ms"] = None
        summary["code_sha256"] = code
        if kwargs:
            summary["controller_kwargs"] = {k: str(v) for k, v in kwargs.items()}
        doc["controllers"][name] = summary
        doc["episodes"] += rows
        if log:
            lm = summary["latency_ms"]
            lt = f", latency mean {lm['mean']:.3f} ms p95 {lm['p95']:.3f} ms" if lm else ""
            log(f"{name:>22}: success {100 * summary['success_rate']:.2f} %  collision "
                f"{100 * summary['collision_rate']:.2f} %  timeout {100 * summary['timeout_rate']:.2f} % "
                f"(frozen {summary['frozen']})  clearance {summary['min_clearance_m']} m{lt}  "
                f"[{summary['episodes']} episodes, {summary['mode']}, {summary['wall_s']:.1f} s]")
    doc["machine"]["torch_threads"] = set_threads(None)
    return doc


def _entries(names) -> list[tuple[str, Controller | None]]:
    """``(row name, instance or None)`` for names and ``Controller`` instances; names stay unique."""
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


def protocol_kwargs(name: str, kwargs: dict, protocol) -> dict:
    """The controller keywords a protocol implies: the CBF's margin (explicit keywords win)."""
    kwargs = dict(kwargs)
    if name == "cbf":
        kwargs.setdefault("margin", protocols.get(protocol).cbf_margin_m)
    return kwargs


def check_results(doc) -> dict:
    """Validate a results document (the schema of book/formats.md); returns it or raises ``BenchError``."""
    if not isinstance(doc, dict) or doc.get("version") != RESULTS_VERSION:
        raise BenchError("results: not a version-1 benchmark document")
    for key in ("machine", "scenarios", "controllers", "episodes"):
        if key not in doc:
            raise BenchError(f"results: missing field '{key}'")
    count = doc["scenarios"].get("shard_count", doc["scenarios"].get("count"))
    for name, c in doc["controllers"].items():
        for key in ("episodes", "success_rate", "collision_rate", "timeout_rate", "min_clearance_m",
                    "latency_ms"):
            if key not in c:
                raise BenchError(f"results: controller '{name}' lacks '{key}'")
        rows = [r for r in doc["episodes"] if r["controller"] == name]
        if len(rows) != c["episodes"] or (count is not None and len(rows) != count and "shards_run" not in c):
            raise BenchError(f"results: controller '{name}' has {len(rows)} episode rows, "
                             f"summary says {c['episodes']}, scenarios {count}")
        ids = [r["scenario"] for r in rows]
        if len(set(ids)) != len(ids):
            raise BenchError(f"results: controller '{name}' has repeated scenarios")
        if abs(c["success_rate"] + c["collision_rate"] + c["timeout_rate"] - 1.0) > 1e-4:
            raise BenchError(f"results: controller '{name}' rates do not sum to 1")
    return doc


def load_results(path) -> dict:
    try:
        doc = json.loads(Path(path).read_text())
    except OSError as exc:
        raise BenchError(f"results file {path}: cannot read ({exc.strerror})") from None
    except json.JSONDecodeError as exc:
        raise BenchError(f"results file {path}: not valid JSON ({exc.msg})") from None
    return check_results(doc)


def shard(scenarios, source: dict, spec: str):
    """Part ``i`` of ``n`` (``"i/n"``) of a scenario list: a contiguous block, ``source`` marked."""
    try:
        i, n = (int(v) for v in spec.split("/"))
    except ValueError:
        raise BenchError(f"--shard {spec!r}: write i/n, e.g. 0/2") from None
    if not 0 <= i < n:
        raise BenchError(f"--shard {spec!r}: need 0 <= i < n")
    lo, hi = i * len(scenarios) // n, (i + 1) * len(scenarios) // n
    return scenarios[lo:hi], dict(source, shard=[i, n], shard_count=hi - lo)


def merge(docs, partial: bool = False) -> dict:
    """One results document from several runs on the same scenarios.

    Runs of different controllers are put side by side (a controller run twice: the later run
    wins).  Runs made with ``--shard i/n`` are joined: the episode rows of all n shards of a
    controller are concatenated and its summary recomputed from them (latency from shard 0,
    ``wall_s`` the sum over shards).  With ``partial`` a controller may lack shards: its summary
    then covers the shards present only and says so (``"shards_run"``, fewer ``episodes``).
    """
    if not docs:
        raise BenchError("merge: nothing to merge")
    if not same_cases(docs):
        raise BenchError("merge: the results were run on different scenarios")
    out = json.loads(json.dumps(docs[0]))
    digests = sorted({d["scenarios"].get("digest") for d in docs})
    if len(digests) > 1:
        out["scenarios"]["digests"] = digests       # the same cases to 1e-9, drawn on different CPUs
    for key in ("shard", "shard_count"):
        out["scenarios"].pop(key, None)
    out["controllers"], out["episodes"] = {}, []
    names = list(dict.fromkeys(n for d in docs for n in d["controllers"]))
    for name in names:
        runs = [d for d in docs if name in d["controllers"]]
        shards = [d for d in runs if "shard" in d["scenarios"]]
        if not shards:
            src = runs[-1]
            out["controllers"][name] = src["controllers"][name]
            out["episodes"] += [r for r in src["episodes"] if r["controller"] == name]
            continue
        n = shards[0]["scenarios"]["shard"][1]
        by_i = {d["scenarios"]["shard"][0]: d for d in shards if d["scenarios"]["shard"][1] == n}
        have = sorted(by_i)
        if have != list(range(n)) and not (partial and have):
            raise BenchError(f"merge: controller '{name}' has shards {have} of {n}")
        rows = [r for i in have for r in by_i[i]["episodes"] if r["controller"] == name]
        first = by_i[have[0]]["controllers"][name]
        summary = summarize(rows)
        for key, val in first.items():
            summary.setdefault(key, val)
        summary["wall_s"] = round(sum(by_i[i]["controllers"][name]["wall_s"] for i in have), 3)
        summary["shards"] = n
        if have != list(range(n)):
            summary["shards_run"] = have
        out["controllers"][name] = summary
        out["episodes"] += rows
    return check_results(out)


def with_latency(doc, lat_doc, source: str = "latency.json") -> dict:
    """Replace the latency blocks of a results document by those of one ``latency`` run.

    Controllers timed side by side in one run, on a quiet machine, compare better than blocks
    measured beside runs made at different times; ``latency_source`` says where they come from.
    """
    doc = json.loads(json.dumps(doc))
    for name, c in doc["controllers"].items():
        block = lat_doc["controllers"].get(name)
        if block is None:
            continue
        c["latency_ms"], c["network_ms"] = block["latency_ms"], block.get("network_ms")
        c["latency_threads"] = block.get("threads")
        c["latency_source"] = source
    doc["protocol"]["latency"] = dict(lat_doc.get("protocol", {}), source=source)
    doc["machine"]["latency_machine"] = lat_doc.get("machine")
    return doc


def write_outputs(doc, out=None, *, log=print) -> None:
    """Write the results JSON atomically.  Its markdown table and figure are drawn from it by
    ``pierflow.viz.outputs`` (``write_benchmark``; the command line's ``--md`` and ``--figure``)."""
    if out:
        atomic_write_json(out, doc)
        log(f"wrote results of {len(doc['controllers'])} controller(s) x {doc['scenarios']['count']} episodes to {out}")


# ----------------------------------------------------------------------------------------
# command line
# ----------------------------------------------------------------------------------------
def add_cli(sub) -> None:
    p = sub.add_parser("bench", help="benchmark controllers on the same scenarios (Table II)",
                       formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("--controllers", required=True, help="comma-separated, e.g. pierflow,mpc,cbf,bc,ddpm,ddim")
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--episodes", type=int, help="evaluation-family cases")
    src.add_argument("--scenarios", help="a scenario JSON file instead of the family")
    p.add_argument("--seed", type=int, default=0, help="first index of the family (with --episodes)")
    p.add_argument("--family", choices=FAMILY_CHOICES, default="eval",
                   help="eval: the Table II cases; val: the validation family, for choosing settings; "
                        "broad (= broad-eval) / broad-val: the wider family's (pierflow.env.scenarios)")
    p.add_argument("--shard", help="run only part i of n of the scenarios (i/n); join with bench-merge")
    p.add_argument("--workers", type=int, default=2, help="processes for MPC / CBF episodes")
    p.add_argument("--batch-size", type=int, default=None, help="lockstep batch (default: all episodes)")
    p.add_argument("--latency-queries", type=int, default=None,
                   help="single-query decisions timed per controller (default 200; 0 skips)")
    p.add_argument("--threads", type=int, default=1,
                   help="torch threads for the batched evaluation (0: torch's default)")
    p.add_argument("--checkpoint", action="append", help="NAME=PATH (repeatable) or PATH for one controller")
    p.add_argument("--option", action="append", metavar="NAME.KEY=VALUE",
                   help="a keyword for one controller, e.g. pierflow.margin=0.3 or pierflow.M=4 (repeatable; "
                        "VALUE is read as JSON, else kept as text)")
    lat.add_backend_argument(p)
    p.add_argument("--out", required=True, help="results JSON")
    p.add_argument("--md", help="also write the markdown table here")
    p.add_argument("--figure", help="also write the success-vs-latency figure here (.png)")
    p.add_argument("--no-progress", action="store_true")
    protocols.add_argument(p)
    p.set_defaults(func=_cli)

    m = sub.add_parser("bench-merge", help="merge benchmark results run on the same scenarios")
    m.add_argument("results", nargs="+")
    m.add_argument("--partial", action="store_true", help="allow controllers with missing shards (flagged)")
    m.add_argument("--latency", action="append",
                   help="take the latency blocks from this `pierflow latency` JSON (repeatable, later wins; "
                        "NAME,NAME=FILE takes only those controllers)")
    m.add_argument("--out", required=True)
    m.add_argument("--md")
    m.add_argument("--figure")
    m.set_defaults(func=_cli_merge)


def _cli(args) -> int:
    names = parse_names(args.controllers)   # refuses unknown names (a PierflowError)
    if args.workers < 1:
        raise BenchError("--workers must be >= 1")
    if args.scenarios:
        scen, source = file_suite(args.scenarios)
    else:
        scen, source = evaluation_suite(args.episodes, args.seed, args.family)
    if args.shard:
        scen, source = shard(scen, source, args.shard)
    kwargs = lat.with_backend(lat.parse_checkpoints(args.checkpoint, names), names, args.backend)
    for name, opts in parse_options(args.option, names).items():
        kwargs.setdefault(name, {}).update(opts)
    doc = run(names, scen, source, workers=args.workers, latency_queries=args.latency_queries,
              controller_kwargs=kwargs, batch_size=args.batch_size, threads=args.threads or None,
              progress=not args.no_progress, protocol=args.protocol)
    write_outputs(check_results(doc), args.out)      # --md, --figure: pierflow.viz.outputs.after_command
    return 0


# ``--option NAME.KEY=VALUE`` (shared with ``latency``), refused as a BenchError
parse_options = functools.partial(lat.parse_options, error=BenchError)


def merge_files(results, latency=(), partial: bool = False, base: Path | None = None) -> dict:
    """``bench-merge``: the result files merged (``merge``), then each ``latency`` item's blocks
    (``FILE``, or ``NAME,NAME=FILE`` for only those controllers; a later item wins).  Relative paths
    are read under ``base`` (default: the working folder); the latency source is recorded as written."""
    base = Path(base or ".")
    doc = merge([load_results(base / p) for p in results], partial=partial)
    for item in latency or []:
        names, _, path = item.rpartition("=") if "=" in item else ("", "", item)
        lat_doc = read_json(base / path, "latency file", BenchError)
        if names:
            lat_doc = dict(lat_doc, controllers={n: b for n, b in lat_doc.get("controllers", {}).items()
                                                 if n in names.split(",")})
        doc = with_latency(doc, lat_doc, str(path))
    return doc


def _cli_merge(args) -> int:
    doc = merge_files(args.results, args.latency, partial=args.partial)
    write_outputs(doc, args.out)      # --md, --figure: pierflow.viz.outputs.after_command
    return 0
