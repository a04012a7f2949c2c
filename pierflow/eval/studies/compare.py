"""Comparisons of benchmark files (``bench --out``) episode by episode: the same episodes, outcome
counts with their Wilson interval, outcome transitions between two models, and timeouts against
another model's episodes."""
from __future__ import annotations

import argparse
import json
from collections import Counter
from pathlib import Path

import numpy as np

from ...errors import PierflowError
from ..stats import wilson

OUTCOMES = ("success", "collision", "timeout")


def _episodes(path, controller: str | None = None) -> list[dict]:
    try:
        rows = json.loads(Path(path).read_text())["episodes"]
    except (OSError, ValueError, KeyError) as exc:
        raise PierflowError(f"{path}: not a benchmark results file ({exc})") from None
    return [e for e in rows if controller is None or e["controller"] == controller]


def _by_case(paths, controller=None) -> dict:
    return {e["scenario"]: e for p in paths for e in _episodes(p, controller)}


def _parser(name: str, doc: str) -> argparse.ArgumentParser:
    return argparse.ArgumentParser(prog=f"python -m pierflow study {name}", description=doc)


def same_episodes(argv) -> int:
    """Per controller in both files: how many common episodes have the same outcome and time."""
    p = _parser("same-episodes", same_episodes.__doc__)
    p.add_argument("a")
    p.add_argument("b")
    args = p.parse_args(argv)
    a, b = (json.loads(Path(f).read_text()) for f in (args.a, args.b))
    for c in sorted(set(a["controllers"]) & set(b["controllers"])):
        x, y = ({e["scenario"]: (e["outcome"], e["time_s"]) for e in d["episodes"] if e["controller"] == c}
                for d in (a, b))
        common = x.keys() & y.keys()
        print(f"{c}: {sum(x[k] == y[k] for k in common)} of {len(common)} the same")
    return 0


def count(paths, controller=None) -> dict:
    """Outcome counts summed over files, with the success rate's 95 % Wilson interval."""
    per = []
    for path in paths:
        ep = _episodes(path, controller)
        per.append({o: sum(e["outcome"] == o for e in ep) for o in OUTCOMES})
    tot = {o: sum(c[o] for c in per) for o in OUTCOMES}
    n = sum(tot.values())
    lo, hi = wilson(tot["success"], n) if n else (float("nan"), float("nan"))
    return {"per_file": per, "total": tot, "n": n, "success_ci95": (lo, hi)}


def counts(argv) -> int:
    """Success / collision / timeout per file and summed, with the Wilson interval (NAME=A.json,B.json ...)."""
    p = _parser("outcome-counts", counts.__doc__)
    p.add_argument("groups", nargs="+", metavar="NAME=A.json[,B.json...]")
    p.add_argument("--controller", help="only this controller's episodes (default: all in the files)")
    args = p.parse_args(argv)
    for arg in args.groups:
        name, eq, paths = arg.partition("=")
        if not eq:
            raise PierflowError(f"{arg!r}: write NAME=A.json[,B.json...]")
        r = count(paths.split(","), args.controller)
        per = " | ".join("/".join(str(c[o]) for o in OUTCOMES) for c in r["per_file"])
        t, n, (lo, hi) = r["total"], r["n"], r["success_ci95"]
        print(f"{name}: {per} | {n}: {100 * t['success'] / n:.2f} % [{100 * lo:.2f}, {100 * hi:.2f}] "
              f"/ {t['collision']} / {t['timeout']}")
    return 0


def transition_table(a_paths, b_paths, controller=None) -> Counter:
    """``{(outcome under A, outcome under B): cases}`` over the cases both sets of files ran."""
    a, b = _by_case(a_paths, controller), _by_case(b_paths, controller)
    if a.keys() != b.keys():
        raise PierflowError(f"the two sets of files hold different cases ({len(a)} against {len(b)})")
    return Counter((a[k]["outcome"], b[k]["outcome"]) for k in a)


def transitions(argv) -> int:
    """The outcome of every case under model A (rows) and model B (columns)."""
    p = _parser("transitions", transitions.__doc__)
    p.add_argument("--a", required=True, help="model A's bench files, comma separated")
    p.add_argument("--b", required=True, help="model B's bench files on the same cases, comma separated")
    p.add_argument("--controller")
    args = p.parse_args(argv)
    c = transition_table(args.a.split(","), args.b.split(","), args.controller)
    print("A \\ B", *OUTCOMES)
    for x in OUTCOMES:
        print(x, *(c[(x, y)] for y in OUTCOMES))
    return 0


def overlap_summary(a_path, b_path, controller=None) -> dict:
    """A's timeouts against B's episodes on the same cases, and the time A loses where both succeed."""
    a, b = _by_case([a_path], controller), _by_case([b_path], controller)
    common = a.keys() & b.keys()
    to = [k for k in common if a[k]["outcome"] == "timeout"]
    ok_b = sorted(b[k]["time_s"] for k in to if b[k]["outcome"] == "success")
    both = [k for k in common if a[k]["outcome"] == b[k]["outcome"] == "success"]
    dt = np.array([a[k]["time_s"] - b[k]["time_s"] for k in both]) if both else np.zeros(0)
    return {"a_timeouts": len(to), "also_b_timeouts": sum(b[k]["outcome"] == "timeout" for k in to),
            "b_successes": len(ok_b), "b_time_range_s": (ok_b[0], ok_b[-1]) if ok_b else None,
            "both_succeed": len(both), "mean_extra_s": round(float(dt.mean()), 3) if len(dt) else None,
            "share_slower": round(float((dt > 0).mean()), 3) if len(dt) else None}


def overlap(argv) -> int:
    """A's timeouts against B's episodes on the same cases (A slower where both succeed?)."""
    p = _parser("episode-overlap", overlap.__doc__)
    p.add_argument("a")
    p.add_argument("b")
    p.add_argument("--controller")
    args = p.parse_args(argv)
    r = overlap_summary(args.a, args.b, args.controller)
    rng = r["b_time_range_s"] or ("-", "-")
    print(f"A's timeouts {r['a_timeouts']}: B times out in {r['also_b_timeouts']}, succeeds in "
          f"{r['b_successes']} (in {rng[0]} to {rng[1]} s); both succeed in {r['both_succeed']}: A slower by "
          f"{r['mean_extra_s']} s on average, slower in a share {r['share_slower']} of them")
    return 0
