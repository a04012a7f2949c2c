"""Episodes of a benchmark file replayed one by one (``bench.rerun``): where the timeouts end, and
what the collisions look like (bearing and speed of the obstacle hit, depth, candidate gap)."""
from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from ...config import quick_or


def _rows(path, controller: str, outcome: str) -> list[dict]:
    rows = [e for e in json.loads(Path(path).read_text())["episodes"]
            if e["controller"] == controller and e["outcome"] == outcome]
    return rows[:quick_or(len(rows), 2)]


def _parser(name, doc):
    p = argparse.ArgumentParser(prog=f"python -m pierflow study {name}", description=doc)
    p.add_argument("results", help="a bench results JSON")
    p.add_argument("--controller", default="pierflow")
    p.add_argument("--checkpoint", help="the weights the file was run with (default: the shipped ones)")
    p.add_argument("--protocol", default=None, help="the protocol the file was run under (default paper)")
    return p


def _rerun(rows, args):
    from .. import bench
    kw = {"checkpoint": args.checkpoint} if args.checkpoint else {}
    return bench.rerun(rows, args.controller, kw, protocol=args.protocol)


def timeouts(argv) -> int:
    """The timeouts replayed: distance to the goal at the limit (median; shares within 0.3 and 1 m)."""
    args = _parser("timeouts-replay", timeouts.__doc__).parse_args(argv)
    rows = _rows(args.results, args.controller, "timeout")
    scen, res = _rerun(rows, args)
    fin = np.array([np.linalg.norm(np.asarray(r.trajectory)[-1, 1:3] - np.asarray(s.goal)[:2])
                    for s, r in zip(scen, res)])
    same = sum(r.outcome == row["outcome"] for r, row in zip(res, rows))
    print(f"{len(fin)} timeouts replayed ({same} repeat): distance to the goal at the limit median "
          f"{np.median(fin):.3f} m, within 0.3 m {np.mean(fin < 0.3):.3f}, within 1 m {np.mean(fin < 1.0):.3f}")
    return 0


def _seen(scenario, row, hit: int) -> bool:
    """Was obstacle ``hit`` among the K threats of S_t (``observe``) at trajectory ``row``
    ``[t, x, y, theta, vx, vy, omega]``?  Matched by its body-frame position."""
    from ...env.observation import observe
    o = scenario.obstacles_at(row[0])
    _, threats = observe(row[1:7], scenario.goal, o)
    c, s = np.cos(row[3]), np.sin(row[3])
    dx, dy = o[hit, 0] - row[1], o[hit, 1] - row[2]
    body = np.array([c * dx + s * dy, -s * dx + c * dy])
    return bool(np.any(np.abs(threats[:, :2] - body).max(-1) < 1e-6))


def collisions(argv) -> int:
    """The collisions replayed: does each repeat, the obstacle's bearing (deg, 0 = ahead) and speed,
    the clearance, the largest candidate gap over the last five decisions, and whether the obstacle
    hit was among the K threats of S_t one step before the contact."""
    args = _parser("collisions-replay", collisions.__doc__).parse_args(argv)
    rows = _rows(args.results, args.controller, "collision")
    scen, res = _rerun(rows, args)
    print("case outcome repeats obstacles bearing_deg speed_mps clearance_m candidate_gap in_S_t")
    for r, s, e in zip(rows, scen, res):
        tr, o = e.trajectory, s.obstacles_at(e.trajectory[-1, 0])
        hit = int(np.argmin(np.hypot(o[:, 0] - tr[-1, 1], o[:, 1] - tr[-1, 2]) - o[:, 4]))
        rel = o[hit, :2] - tr[-1, 1:3]
        gaps = [np.abs(p.info["candidates"][0] - p.info["candidates"][1]).max()
                for p in e.plans[-5:] if "candidates" in (p.info or {})]
        print(s.id, e.outcome, e.outcome == r["outcome"] and round(e.time_s, 4) == r["time_s"], len(s.obstacles),
              round(float(np.degrees(np.arctan2(rel[1], rel[0]) - tr[-1, 3]) % 360)),
              round(float(np.hypot(*s.obstacles[hit, 2:4])), 2), round(e.min_clearance_m, 4),
              round(float(max(gaps)), 2) if gaps else "-", _seen(s, tr[max(len(tr) - 2, 0)], hit))
    return 0
