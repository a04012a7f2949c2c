"""How many commands the selector's Eq. (10) checks: PIER-Flow's ``checked`` set after loading while
the robot still executes ``execute_steps`` (2) of each chunk, episode by episode on val cases
(``bench --option pierflow.checked=N`` gives the same choice, batched)."""
from __future__ import annotations

import argparse

from ...config import quick_or


def commands_checked(E: int, episodes: int, seed: int, checkpoint=None, protocol="paper") -> dict:
    """The summary (``bench.summarize``) of PIER-Flow checking ``E`` commands on val cases
    ``seed .. seed + episodes - 1``; ``execute_steps`` stays the loaded controller's."""
    from ...env import protocol as protocols
    from ...env.sim import run_episode
    from ...registry import load_controller
    from .. import bench
    proto = protocols.get(protocol)
    scen, _ = bench.evaluation_suite(episodes, seed, family="val")
    scen = proto.apply(scen)
    kw = {"checkpoint": checkpoint} if checkpoint else {}
    ctrl = load_controller("pierflow", **bench.protocol_kwargs("pierflow", kw, proto))
    ctrl.checked = int(E)
    rows = [run_episode(s, ctrl, protocol=proto).row("pierflow") for s in scen]
    return dict(bench.summarize(rows), E=ctrl.checked, execute_steps=ctrl.execute_steps)


def main(argv) -> int:
    """Success, collisions and timeouts of PIER-Flow with Eq. (10) checking E commands, for each E."""
    p = argparse.ArgumentParser(prog="python -m pierflow study selector-commands", description=main.__doc__)
    p.add_argument("--E", default="2,5,10,20", help="commands checked, comma separated")
    p.add_argument("--episodes", type=int, default=None, help="val cases (default 2000; quick 3)")
    p.add_argument("--seed", type=int, default=500, help="first val index")
    p.add_argument("--checkpoint", help="PIER-Flow weights (default: the shipped ones)")
    args = p.parse_args(argv)
    for e in (int(v) for v in args.E.split(",")):
        s = commands_checked(e, args.episodes or quick_or(2000, 3), args.seed, args.checkpoint)
        print(f"E {s['E']} (executes {s['execute_steps']}): success {s['success']} collision {s['collision']} "
              f"timeout {s['timeout']} mean success time {s['success_time_s']}")
    return 0
