"""Whether a batched int8 call gives each query its single-call answer: PIER-Flow's candidates and
BC's chunks, batch against one call per query, over the observations of the sample dataset."""
from __future__ import annotations

import argparse

import numpy as np

from ...config import quick_or

VARIANTS = (("pierflow", {}), ("pierflow", {"M": 8}), ("pierflow", {"M": 4, "k": 5}), ("bc", {}))


def compare(name: str, kwargs: dict, obs) -> dict:
    """Batch against single calls on the int8 backend: equal rows and the largest difference."""
    from ...registry import load_controller
    ctrl = load_controller(name, backend="onnx-int8", **kwargs)
    if name == "pierflow":
        one = lambda x: ctrl.candidates(x)                                  # noqa: E731
    else:
        feed = ctrl._ort.get_inputs()[0].name
        one = lambda x: ctrl._ort.run(None, {feed: x})[0]                   # noqa: E731
    batch = one(obs)
    single = np.concatenate([one(obs[i:i + 1]) for i in range(len(obs))])
    return {"controller": name, **kwargs, "queries": len(obs), "equal": bool(np.array_equal(batch, single)),
            "max_diff": float(np.abs(batch - single).max())}


def main(argv=()) -> int:
    """Batched int8 calls against one call per query, for PIER-Flow (M = 2, 8, and M = 4 with k = 5) and BC."""
    from .spread import observations
    p = argparse.ArgumentParser(prog="python -m pierflow study int8-batch", description=main.__doc__)
    p.add_argument("--observations", type=int, default=quick_or(3000, 50), help="sample-dataset observations")
    args = p.parse_args(list(argv))
    obs = observations(limit=args.observations)
    for name, kw in VARIANTS:
        r = compare(name, kw, obs)
        print(f"{name} {kw or ''}: {r['queries']} queries, batch equals single calls: {r['equal']} "
              f"(largest difference {r['max_diff']:g})")
    return 0
