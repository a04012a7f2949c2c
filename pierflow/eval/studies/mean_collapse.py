"""Why one Euler step gives one candidate, and what does give zero collisions (chapter 06).

At ``tau = 0`` the velocity field that flow matching learns is ``v*(z_0, 0, S) = E[z_1 | S] - z_0``
(the minimiser of Eq. 5 at ``tau = 0``, where ``z_tau = z_0``), so one Euler step maps every latent of
the bank to ``E[A | S]``.  ``spread`` measures it: the largest distance between any two of the M
candidates of one decision, for ``k = 1`` and for ``k`` Euler steps of the same network.
``variants`` runs the selector settings, BC, and the safety filter on the same val cases.
"""
from __future__ import annotations

import argparse

import numpy as np

from ...config import quick_or

# (label, controller, keywords): the rows of the table in chapter 06
VARIANTS = (("M = 2, k = 1 (the paper's)", "pierflow", {"M": 2}),
            ("M = 8, k = 1", "pierflow", {"M": 8}),
            ("M = 8, k = 10 (ODE samples)", "pierflow", {"M": 8, "k": 10}),
            ("BC-MLP", "bc", {}),
            ("PIER-Flow + safety filter", "pierflow-shielded", {}),
            ("BC-MLP + safety filter", "bc-shielded", {}))


def broad_rows(rows=VARIANTS) -> tuple:
    """The same variants with the policies trained on the broad family (``pierflow-broad``, ``bc-broad``)."""
    from ...registry import SHIELDED, unshielded

    def rename(name):
        return f"{unshielded(name)}-broad" + ("-shielded" if name in SHIELDED else "")
    return tuple((label, rename(name), kw) for label, name, kw in rows)


def spread(obs, M: int = 8, steps=(1, 10), checkpoint=None) -> dict:
    """``{k: (n,) array}``: per observation, the largest L2 distance (over the 60 chunk entries,
    in m/s and rad/s) between two of the M candidates integrated with ``k`` Euler steps."""
    from ...registry import load_controller
    kw = {"checkpoint": checkpoint} if checkpoint else {}
    out = {}
    for k in steps:
        cand = load_controller("pierflow", M=M, k=k, backend="torch", **kw).candidates(np.asarray(obs, np.float32))
        flat = cand.reshape(len(cand), M, -1)
        gaps = np.linalg.norm(flat[:, :, None] - flat[:, None, :], axis=-1)
        out[k] = gaps.reshape(len(cand), -1).max(1)
    return out


def variants(episodes: int, seed: int, family: str = "val", rows=VARIANTS, protocol="paper", log=print,
             mode="auto") -> list:
    """Each row of ``rows`` on the same cases (lockstep where exact); its counts and filter activity."""
    from ...env import protocol as protocols
    from .. import bench
    proto = protocols.get(protocol)
    scen, _ = bench.evaluation_suite(episodes, seed, family)
    scen = proto.apply(scen)
    out = []
    for label, name, kw in rows:
        eps, info = bench.evaluate(name, scen, controller_kwargs=kw, progress=False, protocol=proto, mode=mode)
        s = bench.summarize(eps)
        out.append({"label": label, "controller": name, **kw, **{o: s[o] for o in ("success", "collision", "timeout")},
                    "changed_share": (s.get("filter") or {}).get("changed_share")})
        if log:
            log(f"{label:>30}: {s['success']} success, {s['collision']} collision, {s['timeout']} timeout")
    return out


def markdown(rows) -> str:
    lines = ["| variant | success | collision | timeout | commands filtered |", "|---|---|---|---|---|"]
    for r in rows:
        f = "" if r["changed_share"] is None else f"{100 * r['changed_share']:.1f} %"
        lines.append(f"| {r['label']} | {r['success']} | {r['collision']} | {r['timeout']} | {f} |")
    return "\n".join(lines) + "\n"


def main(argv=()) -> int:
    """The chapter-06 table on val cases: selector settings, BC and the safety filter side by side."""
    p = argparse.ArgumentParser(prog="python -m pierflow study mean-collapse", description=main.__doc__)
    p.add_argument("--episodes", type=int, default=quick_or(1000, 6))
    p.add_argument("--seed", type=int, default=9000, help="first val-family index")
    p.add_argument("--family", default="val", help="the val family of the cases: val (default) or broad-val")
    p.add_argument("--broad", action="store_true", help="the policies trained on the broad family")
    p.add_argument("--out", help="also write the markdown table here")
    from ...cluster import add_argument as add_ray
    add_ray(p, "every variant's episodes")
    args = p.parse_args(list(argv))
    if args.family not in ("val", "broad-val"):
        p.error(f"--family {args.family!r}: the study reads val cases only; use val or broad-val")
    from ..ray_tasks import strategy
    with strategy(args.ray) as mode:
        rows = variants(args.episodes, args.seed, args.family, broad_rows() if args.broad else VARIANTS, mode=mode)
    text = markdown(rows)
    print(text)
    if args.out:
        from ...io import atomic_write_text
        atomic_write_text(args.out, text)
    return 0
