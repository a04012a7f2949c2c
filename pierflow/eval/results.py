"""The benchmark's results document: its schema, the summary of a controller's episodes, checks,
shards and merges.

One document (``bench --out``, ``data/results/benchmark.json``) holds, for one list of cases, one
summary per controller and one row per controller and case.  Its fields are the ``TypedDict``
classes below, each field's type and whether it is required; ``check_results`` refuses a document
that lacks a required field, holds one of the wrong type, or whose summaries disagree with its
rows, with one line naming the field.  Fields the schema does not name are kept, unread.  The page
``book/results_schema.md`` lists the same fields (``tests/test_results_schema.py`` holds the two
together).

Shards (``bench --shard i/n``) are contiguous blocks of the cases; ``merge`` joins them again, and
puts runs of different controllers on the same cases side by side.
"""
from __future__ import annotations

import functools
import json
import types
import typing
from pathlib import Path
from typing import TypedDict

import numpy as np

from ..env.sim import OUTCOMES
from ..errors import PierflowError
from ..io import read_json
from .stats import wilson

RESULTS_VERSION = 1


class BenchError(PierflowError):
    """Bad benchmark input (arguments, results files)."""


# ----------------------------------------------------------------------------------------
# the schema
# ----------------------------------------------------------------------------------------
# A class with optional fields is written as its required part and a ``total=False`` subclass
# (``typing.NotRequired`` needs Python 3.11).
class _FilterRecord(TypedDict):
    commands: int
    changed: int
    stops: int
    dv_sum: float
    dv_max: float


class FilterRecord(_FilterRecord, total=False):
    """One episode's safety-filter counts (``policies.shield.Shield.filter_record``)."""
    capped: int


class _EpisodeRow(TypedDict):
    controller: str
    scenario: str
    outcome: str
    time_s: float
    path_m: float
    min_clearance_m: float | None
    frozen: bool


class EpisodeRow(_EpisodeRow, total=False):
    """One controller on one case (``sim.EpisodeResult.row``)."""
    filter: FilterRecord


class FilterSummary(TypedDict):
    """What a safety filter did over a controller's episodes (``filter_summary``)."""
    commands: int
    changed: int
    changed_share: float
    episodes_changed: int
    mean_change_mps: float
    max_change_mps: float
    stops: int


class _ControllerSummary(TypedDict):
    episodes: int
    success: int
    collision: int
    timeout: int
    success_rate: float
    collision_rate: float
    timeout_rate: float
    min_clearance_m: float | None
    latency_ms: dict | None


class ControllerSummary(_ControllerSummary, total=False):
    """One controller's summary (``summarize``, then how it ran and its latency)."""
    success_ci95: list
    collision_ci95: list
    timeout_ci95: list
    frozen: int
    frozen_rate: float
    slow_timeout: int
    slow_timeout_rate: float
    min_clearance_worst_m: float | None
    success_time_s: float | None
    success_path_m: float | None
    filter: FilterSummary
    mode: str
    threads: int | None
    workers: int
    batch_size: int
    group_size: int
    cluster: dict
    wall_s: float
    closed_loop_latency_ms: dict
    network_ms: dict | None
    latency_threads: int | None
    latency_source: str
    backend: str
    weights_sha256: str
    code_sha256: str | None
    controller_kwargs: dict
    shards: int
    shards_run: list


class _ScenariosBlock(TypedDict):
    source: str
    count: int


class ScenariosBlock(_ScenariosBlock, total=False):
    """Where the cases came from (``cases.evaluation_suite``, ``cases.file_suite``, ``shard``)."""
    digest: str
    digest_1e9: str
    digests: list
    family: str
    family_version: int
    start: int
    shard: list
    shard_count: int


class _Results(TypedDict):
    version: int
    machine: dict
    scenarios: ScenariosBlock
    controllers: dict[str, ControllerSummary]
    episodes: list[EpisodeRow]


class Results(_Results, total=False):
    """The whole document."""
    protocol: dict


@functools.cache
def fields(schema) -> dict:
    """``{field: (type, required)}`` of one of the classes above."""
    hints = typing.get_type_hints(schema)
    return {k: (hints[k], k in schema.__required_keys__) for k in hints}


def _is(value, hint) -> bool:
    """Whether a JSON value has the type ``hint`` (a float field takes an integer, never a bool)."""
    if typing.get_origin(hint) in (typing.Union, types.UnionType):
        return any(_is(value, h) for h in typing.get_args(hint))
    if hint is type(None):
        return value is None
    if hint in (int, float):
        return isinstance(value, (int, float) if hint is float else int) and not isinstance(value, bool)
    if typing.is_typeddict(hint):
        return isinstance(value, dict)
    return isinstance(value, typing.get_origin(hint) or hint)


def describe(hint) -> str:
    """A field's type in the words of ``book/results_schema.md`` ("number or null", "object", ...)."""
    if typing.get_origin(hint) in (typing.Union, types.UnionType):
        return " or ".join(describe(h) for h in typing.get_args(hint))
    origin = typing.get_origin(hint) or hint
    words = {float: "number", int: "integer", str: "string", bool: "true or false", list: "list",
             dict: "object", type(None): "null"}
    return "object" if typing.is_typeddict(hint) else words[origin]


def check_fields(record, schema, where: str) -> None:
    """Refuse ``record`` when it lacks a required field of ``schema`` or holds one of another type."""
    if not isinstance(record, dict):
        raise BenchError(f"results: {where} is not an object")
    for key, (hint, required) in fields(schema).items():
        if key not in record:
            if required:
                raise BenchError(f"results: {where} lacks '{key}'")
            continue
        if not _is(record[key], hint):
            raise BenchError(f"results: {where} has '{key}' = {record[key]!r}, not {describe(hint)}")
        if typing.is_typeddict(hint):
            check_fields(record[key], hint, f"{where}'s '{key}'")


# ----------------------------------------------------------------------------------------
# check and read
# ----------------------------------------------------------------------------------------
def check_results(doc) -> Results:
    """Validate a results document (``book/results_schema.md``); returns it or raises ``BenchError``.

    Beyond the fields: each controller has one row per case (fewer only for a partial merge,
    ``shards_run``), no case twice, outcome counts equal to its rows' and rates that sum to 1."""
    if not isinstance(doc, dict) or doc.get("version") != RESULTS_VERSION:
        raise BenchError(f"results: not a version-{RESULTS_VERSION} benchmark document")
    check_fields(doc, Results, "the document")
    count = doc["scenarios"].get("shard_count", doc["scenarios"]["count"])
    for i, row in enumerate(doc["episodes"]):
        check_fields(row, EpisodeRow, f"episode row {i}")
        if row["outcome"] not in OUTCOMES:
            raise BenchError(f"results: episode row {i} has outcome {row['outcome']!r}, not one of {OUTCOMES}")
    for name, c in doc["controllers"].items():
        check_fields(c, ControllerSummary, f"controller '{name}'")
        rows = [r for r in doc["episodes"] if r["controller"] == name]
        if len(rows) != c["episodes"] or (len(rows) != count and "shards_run" not in c):
            raise BenchError(f"results: controller '{name}' has {len(rows)} episode rows, "
                             f"summary says {c['episodes']}, scenarios {count}")
        ids = [r["scenario"] for r in rows]
        if len(set(ids)) != len(ids):
            raise BenchError(f"results: controller '{name}' has repeated scenarios")
        for o in OUTCOMES:
            if c[o] != sum(r["outcome"] == o for r in rows):
                raise BenchError(f"results: controller '{name}' counts {c[o]} {o} episodes, its rows hold "
                                 f"{sum(r['outcome'] == o for r in rows)}")
        if abs(c["success_rate"] + c["collision_rate"] + c["timeout_rate"] - 1.0) > 1e-4:
            raise BenchError(f"results: controller '{name}' rates do not sum to 1")
    return doc


def load_results(path) -> Results:
    """A results file, read and checked (one ``BenchError`` line when it is not one)."""
    try:
        doc = json.loads(Path(path).read_text())
    except OSError as exc:
        raise BenchError(f"results file {path}: cannot read ({exc.strerror})") from None
    except json.JSONDecodeError as exc:
        raise BenchError(f"results file {path}: not valid JSON ({exc.msg})") from None
    return check_results(doc)


# ----------------------------------------------------------------------------------------
# the summary of one controller's episodes
# ----------------------------------------------------------------------------------------
def _rate(count: int, n: int):
    return round(count / n, 6) if n else None


def summarize(rows) -> dict:
    """Counts, rates with 95 % Wilson intervals, the freezing-robot timeouts apart (``frozen``), the
    mean over episodes of each episode's minimum clearance (surface distance, metres; negative for a
    collision), mean time and path of the successful episodes, and the filter's counts."""
    n = len(rows)
    outcomes = [r["outcome"] for r in rows]
    bad = [o for o in outcomes if o not in OUTCOMES]
    if bad:
        raise BenchError(f"episode outcome(s) {sorted(set(bad))} not in {OUTCOMES}")
    out = {"episodes": n}
    for o in OUTCOMES:
        c = outcomes.count(o)
        out[o] = c
        out[f"{o}_rate"] = _rate(c, n)
        out[f"{o}_ci95"] = list(wilson(c, n))
    frozen = sum(bool(r.get("frozen")) for r in rows)
    out["frozen"] = frozen
    out["frozen_rate"] = _rate(frozen, n)
    out["slow_timeout"] = out["timeout"] - frozen          # escorted or slow, still moving
    out["slow_timeout_rate"] = _rate(out["slow_timeout"], n)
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


def filter_summary(rows) -> FilterSummary | None:
    """How often a safety filter acted over these episodes (the rows' ``filter`` counts): the share
    of executed commands it changed, the mean change of a changed command and the largest, in m/s,
    and the stops it commanded on non-finite input; ``None`` for rows without a filter."""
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
# shards and merges
# ----------------------------------------------------------------------------------------
def same_cases(docs) -> bool:
    """Whether result documents were run on the same cases: one digest, or (runs on two CPUs) one
    ``digest_1e9``, the cases to 1e-9."""
    blocks = [d["scenarios"] for d in docs]
    if len({b.get("digest") for b in blocks}) == 1:
        return True
    return all("digest_1e9" in b for b in blocks) and len({b["digest_1e9"] for b in blocks}) == 1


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


def merge(docs, partial: bool = False) -> Results:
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
    for name in dict.fromkeys(n for d in docs for n in d["controllers"]):
        runs = [d for d in docs if name in d["controllers"]]
        shards = [d for d in runs if "shard" in d["scenarios"]]
        if shards:
            out["controllers"][name], rows = _joined(name, shards, partial)
        else:
            out["controllers"][name] = runs[-1]["controllers"][name]
            rows = [r for r in runs[-1]["episodes"] if r["controller"] == name]
        out["episodes"] += rows
    return check_results(out)


def _joined(name: str, shards, partial: bool):
    """One controller's summary and rows from its shards (``merge``)."""
    n = shards[0]["scenarios"]["shard"][1]
    by_i = {d["scenarios"]["shard"][0]: d for d in shards if d["scenarios"]["shard"][1] == n}
    have = sorted(by_i)
    if have != list(range(n)) and not (partial and have):
        raise BenchError(f"merge: controller '{name}' has shards {have} of {n}")
    rows = [r for i in have for r in by_i[i]["episodes"] if r["controller"] == name]
    summary = summarize(rows)
    for key, val in by_i[have[0]]["controllers"][name].items():
        summary.setdefault(key, val)
    summary["wall_s"] = round(sum(by_i[i]["controllers"][name]["wall_s"] for i in have), 3)
    summary["shards"] = n
    if have != list(range(n)):
        summary["shards_run"] = have
    return summary, rows


def with_latency(doc, lat_doc, source: str = "latency.json") -> Results:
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


def merge_files(results, latency=(), partial: bool = False, base: Path | None = None) -> Results:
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
