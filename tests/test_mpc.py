"""The MPC expert (Eq. 1): plan contract, constraint satisfaction, fallbacks, IPOPT cross-check."""
import numpy as np
import pytest

from pierflow.config import D_SAFE, DT, R_ROB, V_MAX, H
from pierflow.env import scenarios
from pierflow.env.controller import View
from pierflow.env.kinematics import rollout
from pierflow.env.sim import BatchSim
from pierflow.expert.mpc import MPCController, make_controller
from pierflow.registry import load_controller


@pytest.fixture(scope="module")
def ctl():
    return make_controller()


def _closed_loop_views(ctl, index=3, steps=40, family="eval"):
    """Views and plans along a short closed-loop run of the expert."""
    sc = scenarios.sample(index, family)
    sim = BatchSim([sc])
    ctl.reset(sc)
    out = []
    for _ in range(steps):
        if sim.done[0]:
            break
        view = sim.view([0]).item(0)
        plan = ctl.plan(view)
        out.append((view, plan))
        sim.step(plan.chunk[:1])
    return out


def test_registry_and_plan_contract(ctl):
    c = load_controller("mpc")
    assert isinstance(c, MPCController) and c.name == "mpc" and c.execute_steps == 1
    sc = scenarios.sample(0, "eval")
    view = View.from_world(0.0, sc.start, sc.goal, sc.obstacles)
    plan = ctl.plan(view)
    assert plan.chunk.shape == (H, 3)
    assert np.all(plan.chunk[:, 2] == 0.0), "the expert commands zero yaw rate"
    assert np.all(np.abs(plan.chunk[:, :2]) <= V_MAX + 1e-9)
    info = plan.info
    for key in ("status", "solve_ms", "fallback", "slack_max", "pred"):
        assert key in info
    assert info["fallback"] is None and info["pred"].shape == (H + 1, 3)
    assert info["solve_ms"] > 0


def test_plans_satisfy_constraints_and_kinematics(ctl):
    """Returned plans keep every predicted safety disc (slack ~ 0) and follow Eq. (7)."""
    checked = 0
    for view, plan in _closed_loop_views(ctl, index=3, steps=40):
        assert plan.info["fallback"] is None
        poses = rollout(plan.chunk, DT, pose0=view.state[:3])          # (H, 3) steps 1..H
        np.testing.assert_allclose(poses[:, :2], plan.info["pred"][1:, :2], atol=1e-6)
        if plan.info["slack_max"] > 1e-4:
            continue
        obst = plan.info["obstacles"]
        t = DT * np.arange(1, H + 1)[:, None]
        ox = obst[None, :, 0] + t * obst[None, :, 2]
        oy = obst[None, :, 1] + t * obst[None, :, 3]
        d = np.hypot(poses[:, 0:1] - ox, poses[:, 1:2] - oy)
        need = R_ROB + obst[None, :, 4] + D_SAFE
        assert np.all(d >= need - 2e-3), f"constraint violated by {np.max(need - d):.4f} m"
        checked += 1
    assert checked >= 20


def test_slack_zero_when_feasible(ctl):
    """A lone slow obstacle in the way: feasible, so the exact penalty leaves slack at zero."""
    state = np.array([0.0, 0.0, 0.0, 0.0, 0.0, 0.0])
    obstacles = np.array([[1.0, 0.05, 0.0, 0.0, 0.25]])
    ctl.reset()
    plan = ctl.plan(View.from_world(0.0, state, [3.0, 0.0, 0.0], obstacles))
    assert plan.info["fallback"] is None
    assert plan.info["slack_max"] < 1e-5
    # the plan actually swerves: the straight line would hit the obstacle
    assert np.max(np.abs(plan.info["pred"][:, 1])) > 0.3


@pytest.mark.parametrize("inside", [0.3, 0.0])
def test_infeasible_start_no_exception(inside):
    """Robot already inside a safety disc (0.3 m from the centre) or at the obstacle centre."""
    c = make_controller()
    obstacles = np.array([[inside, 0.0, 0.0, 0.0, 0.25], [2.0, 2.0, 0.0, 0.0, 0.2]])
    view = View.from_world(0.0, [0.0, 0.0, 0.0, 0.0, 0.0, 0.0], [3.0, 3.0, 0.0], obstacles)
    plan = c.plan(view)
    assert plan.chunk.shape == (H, 3) and np.all(np.isfinite(plan.chunk))
    if plan.info["fallback"] is None:
        assert plan.info["slack_max"] > 1e-3      # the violation is absorbed by the slack
    else:
        assert plan.info["fallback"] in ("shifted", "brake")


def test_fallback_shifted_then_brake(monkeypatch):
    c = make_controller()
    sc = scenarios.sample(1, "eval")
    view = View.from_world(0.0, sc.start, sc.goal, sc.obstacles)
    good = c.plan(view)
    assert good.info["fallback"] is None
    real = c.nlp.solve

    def failing(*a, **k):
        res = real(*a, **k)
        res["success"] = False
        res["status"] = "forced failure"
        return res

    monkeypatch.setattr(c.nlp, "solve", failing)
    p1 = c.plan(view)
    assert p1.info["fallback"] == "shifted"
    np.testing.assert_allclose(p1.chunk[:-1], good.chunk[1:])
    for _ in range(c.max_shift):
        p = c.plan(view)
    assert p.info["fallback"] == "brake" and np.all(p.chunk == 0.0)
    c.reset()
    assert c.plan(view).info["fallback"] == "brake"     # no previous plan after a reset


def test_any_number_of_obstacles(ctl):
    goal = np.array([3.0, 3.0, np.pi / 4])
    start = np.array([0.0, 0.0, np.pi / 4, 0.0, 0.0, 0.0])
    ctl.reset()
    p0 = ctl.plan(View.from_world(0.0, start, goal, np.zeros((0, 5))))
    assert p0.info["fallback"] is None and p0.chunk[0, 0] > 0.9      # straight at the goal
    rng = np.random.default_rng(0)
    many = np.column_stack([rng.uniform(0.5, 3, (7, 2)), rng.uniform(-0.3, 0.3, (7, 2)), np.full(7, 0.2)])
    ctl.reset()
    p7 = ctl.plan(View.from_world(0.0, start, goal, many))
    assert p7.info["fallback"] is None and p7.info["obstacles"].shape == (3, 5)


def test_fatrop_matches_ipopt_first_command():
    """Cross-check: on states along an expert run both solvers give the same first command."""
    fat = make_controller(solver="fatrop", warm_start=False, explore=False)
    ipo = make_controller(solver="ipopt", warm_start=False, explore=False)
    views = [v for v, _ in _closed_loop_views(make_controller(), index=5, steps=60)][::6]
    diffs = []
    for v in views:
        a, b = fat.plan(v), ipo.plan(v)
        assert a.info["fallback"] is None and b.info["fallback"] is None
        diffs.append(np.max(np.abs(a.chunk[0] - b.chunk[0])))
    diffs = np.array(diffs)
    # same NLP, same cold guess: the same local optimum, up to the solver tolerances (tol 1e-4).
    # Stated tolerance: 0.01 m/s on at least 80 % of the states (a larger gap means the two
    # solvers settled on different local optima, e.g. opposite sides of an obstacle).
    assert np.median(diffs) < 5e-3 and np.mean(diffs < 0.01) >= 0.8, diffs


def test_plan_batch_keeps_one_warm_start_per_episode():
    """run_batch (lockstep) gives every episode the row of the episode run alone: each warm start is
    kept under its episode (``View.episode``), whichever episodes finish first."""
    from pierflow.env.sim import run_batch, run_episode
    cases = scenarios.suite("eval", 3, start=7)
    ctl = make_controller()
    one = [run_episode(c, ctl).row("mpc") for c in cases]
    batch = [r.row("mpc") for r in run_batch(cases, make_controller())]
    assert batch == one
    assert len({r["time_s"] for r in one}) > 1           # the episodes end apart: rows leave the batch
