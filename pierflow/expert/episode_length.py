"""Why our expert episodes are longer than the paper's: one stated choice at a time.

The paper's 2000 expert rollouts hold 166,599 samples, 83.3 control steps (4.17 s) per
episode.  Several choices behind our episodes are ours, where the paper is silent: a chassis
that follows the command through a first-order lag (``TAU_V``), the goal tolerance, random
initial body velocities.  ``study`` drives the MPC expert (one command per step, no state
perturbations, the paper protocol) over the same training-family cases once per variant,
each variant changing one choice, and reports the mean number of steps of the successful
episodes.  ``python -m pierflow episode-length --episodes 100 --out FILE.json`` (chapter 03).
"""
from __future__ import annotations

import argparse
import dataclasses
import time

import numpy as np

from ..config import DT, GOAL_TOL
from ..env import protocol as protocols
from ..env.scenarios import suite
from ..env.sim import LAG, run_episode
from ..errors import PierflowError

PAPER_STEPS_PER_EPISODE = 166_599 / 2000


def variants() -> dict:
    """``{name: (what changes, lag, protocol, start-velocity scale)}``, the first one ours."""
    paper = protocols.PAPER
    return {
        "ours": ("as collected: lag tau_v = 0.1 s, goal tolerance 0.1 m, random start velocities",
                 LAG, paper, 1.0),
        "no chassis lag": ("the chassis follows the command at once (tau_v = 0)", 1.0, paper, 1.0),
        "start at rest": ("initial body velocities set to zero", LAG, paper, 0.0),
        "goal tolerance 0.2 m": ("success within 0.2 m instead of 0.1 m", LAG,
                                 dataclasses.replace(paper, name="goal-0.2", goal_tol_m=2 * GOAL_TOL), 1.0),
    }


def _run(cases, lag: float, protocol, v_scale: float) -> list:
    from .mpc import make_controller
    ctl = make_controller()
    out = []
    for s in protocol.apply(cases):
        start = s.start.copy()
        start[3:6] *= v_scale
        res = run_episode(dataclasses.replace(s, start=start), ctl, execute_steps=1, protocol=protocol, lag=lag)
        out.append(res)
    return out


def study(episodes: int = 100, start: int = 0, log=print) -> dict:
    """Mean steps per successful episode under each variant, on the same training-family cases."""
    if episodes < 1:
        raise PierflowError("--episodes must be >= 1")
    cases = suite("train", episodes, start)
    rows = {}
    for name, (what, lag, proto, v_scale) in variants().items():
        t0 = time.perf_counter()
        res = _run(cases, lag, proto, v_scale)
        ok = [r for r in res if r.outcome == "success"]
        steps = np.array([round(r.time_s / DT) for r in ok], float)
        rows[name] = {"what": what, "episodes": len(res), "successes": len(ok),
                      "steps_mean": round(float(steps.mean()), 2) if len(ok) else None,
                      "steps_std": round(float(steps.std()), 2) if len(ok) else None,
                      "wall_s": round(time.perf_counter() - t0, 1)}
        if log:
            log(f"{name:>22}: {rows[name]['steps_mean']} steps per successful episode "
                f"({len(ok)}/{len(res)} successes) - {what}")
    return {"version": 1, "family": "train", "start": start, "episodes": episodes,
            "paper_steps_per_episode": round(PAPER_STEPS_PER_EPISODE, 2), "perturbations": "none",
            "variants": rows}


def add_cli(sub) -> None:
    p = sub.add_parser("episode-length", help="which of our choices makes expert episodes longer than the paper's",
                       formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("--episodes", type=int, default=100, help="training-family cases per variant")
    p.add_argument("--start", type=int, default=0)
    p.add_argument("--out", required=True)
    p.set_defaults(func=_cli)


def _cli(args) -> int:
    from ..io import atomic_write_json
    atomic_write_json(args.out, study(args.episodes, args.start))
    print(f"wrote {args.out}")
    return 0
