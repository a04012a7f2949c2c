"""Checks of chapter 06's graded exercises (Eq. 10's cost, the candidates chosen, what E commands miss)."""
from __future__ import annotations

import numpy as np

from . import array, call, expect, on_val_cases, projection

OTHER = (0.108143, 0.375633, -1.029713)   # projection of the shares on val cases 0-4


def feasibility(fn) -> None:
    """``feasibility(chunks, threats, ego_v)``: Eq. 10 for M candidates, against the selector's."""
    from ..policies import selector
    rng = np.random.default_rng(11)
    chunks = rng.uniform(-1.3, 1.3, (4, 20, 3))
    threats = np.c_[rng.uniform(-0.6, 0.6, (3, 2)), rng.uniform(-0.5, 0.5, (3, 2)), [0.2, 0.3, 0.0]]
    ego_v = np.array([0.4, -0.2])
    got = array(call(fn, "feasibility", chunks, threats, ego_v, about="Eq. 10's cost of four candidates"),
                "feasibility(chunks, threats, ego_v)", shape=(4,))
    want = selector.feasibility_cost(chunks, threats, ego_v, detail=True)
    ok = np.allclose(got, want["cost"], rtol=1e-6, atol=1e-9)
    parts = ", ".join(f"{k} {np.round(want[k], 3).tolist()}" for k in ("c_vel", "c_yaw", "c_obs"))
    expect(ok, f"your costs {np.round(got, 3).tolist()} differ from Eq. 10's {np.round(want['cost'], 3).tolist()} "
               f"(its terms: {parts}): only the first E = 2 commands count; the limits are squared excesses over "
               "1 m/s and 1 rad/s times 100; the robot's poses come from Eq. 7 from the body-frame origin; each "
               "obstacle moves at v_rel + ego_v; a radius-0 row is a dummy")


def other_choice_share(fn) -> None:
    """``other_choice_share(case)``: how often PIER-Flow executes a candidate other than z0^(1)."""
    got = on_val_cases(fn, "other_choice_share", 5, about="how often the selector overrules the noise mean")
    expect(all(0.0 <= g <= 1.0 for g in got), f"your shares {np.round(got, 3).tolist()} should lie in [0, 1]")
    expect(np.allclose(projection(got), OTHER, atol=0.02),
           f"your shares on validation cases 0-4 are {np.round(got, 3).tolist()}, not the hidden ones: run "
           "`load_controller(\"pierflow\")` (M = 2) with `sim.run_episode(case, ctrl, keep_plans=True)` and count "
           "the plans whose `info[\"chosen\"]` is not 0")


def blind_chunk(fn) -> None:
    """``blind_chunk()``: a chunk Eq. 10 passes (E = 2) whose whole rollout meets an obstacle."""
    from ..policies import selector
    out = call(fn, "blind_chunk", about="a chunk that the first E commands pass and the whole chunk fails")
    expect(isinstance(out, tuple) and len(out) == 2, "`blind_chunk()` should return a pair (chunk, threats)")
    chunk = array(out[0], "chunk", shape=(20, 3))
    threats = array(out[1], "threats")
    expect(threats.ndim == 2 and threats.shape[1] == 5 and np.any(threats[:, 4] > 0),
           "`threats` should be a (K, 5) body-frame array [x, y, vx_rel, vy_rel, radius] with a real obstacle")
    expect(np.all(np.abs(chunk) <= 1.0), "keep the chunk within the chassis limits (|v| <= 1 m/s, |omega| <= 1 rad/s)")
    ego = np.zeros(2)
    short = float(selector.feasibility_cost(chunk[None], threats, ego)[0])
    full = float(selector.feasibility_cost(chunk[None], threats, ego, E=20)[0])
    expect(short == 0.0, f"Eq. 10 with E = 2 charges your chunk {short:.3f}: its first two commands must stay clear")
    expect(full > 0.0, "the whole 20-command rollout of your chunk stays clear too: put the obstacle where the "
                       "chunk goes later than 0.1 s")
