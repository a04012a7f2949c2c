"""The CBF-QP baseline: barrier condition on the returned command, solver agreement, relaxation, freezing."""
import math

import numpy as np
import pytest

import pierflow
from pierflow.config import R_ROB, V_MAX, H
from pierflow.env import sim
from pierflow.env.controller import View
from pierflow.env.scenarios import Scenario
from pierflow.policies.cbf import CBFController, barrier_rows, nominal_command


@pytest.fixture(scope="module")
def cbf():
    return CBFController()


def _random_view(rng, n_obst):
    th = rng.uniform(-math.pi, math.pi)
    state = np.r_[rng.uniform(-1, 1, 2), th, rng.uniform(-0.5, 0.5, 2), 0.0]
    goal = np.r_[rng.uniform(2, 4, 2), 0.0]
    obst = []
    while len(obst) < n_obst:
        r = rng.uniform(0.2, 0.3)
        ang = rng.uniform(-math.pi, math.pi)
        dist = R_ROB + r + rng.uniform(0.15, 1.5)      # outside the safe set boundary
        p = state[:2] + dist * np.array([math.cos(ang), math.sin(ang)])
        obst.append([p[0], p[1], *rng.uniform(-0.6, 0.6, 2), r])
    return View.from_world(0.0, state, goal, np.array(obst))


def test_returned_command_satisfies_every_barrier_row(cbf):
    """For each feasible QP, n_i^T u >= rhs_i (i.e. 2 d^T (u - v_o) >= -alpha h) and the box hold."""
    rng = np.random.default_rng(0)
    checked = modified = 0
    for _ in range(150):
        view = _random_view(rng, rng.integers(1, 5))
        u, info = cbf.command(view)
        assert np.all(np.isfinite(u)) and np.all(np.abs(u[:2]) <= V_MAX + 1e-9) and u[2] == 0.0
        if info["relaxed"]:
            continue
        n, rhs, h = barrier_rows(view.state, view.obstacles, view.mask, cbf.margin, cbf.alpha)
        assert np.all(n @ u[:2] >= rhs - 1e-6)
        # the same condition in its original (unnormalised) form, world frame
        c, s = math.cos(view.state[2]), math.sin(view.state[2])
        u_w = np.array([c * u[0] - s * u[1], s * u[0] + c * u[1]])
        for o in view.obstacles:
            d = view.state[:2] - o[:2]
            hh = d @ d - (R_ROB + o[4] + cbf.margin) ** 2
            assert 2 * d @ (u_w - o[2:4]) >= -cbf.alpha * hh - 1e-5
        checked += 1
        modified += np.linalg.norm(u[:2] - info["u_nom"]) > 1e-6
    assert checked > 100 and modified > 20      # the filter was active in many of them


def test_qpoases_and_osqp_agree():
    rng = np.random.default_rng(1)
    a, b = CBFController(solver="qpoases"), CBFController(solver="osqp", exact2d=False)
    for _ in range(40):
        view = _random_view(rng, 3)
        ua, ia = a.command(view)
        ub, ib = b.command(view)
        if not (ia["relaxed"] or ib["relaxed"]):
            assert np.allclose(ua, ub, atol=2e-4)


def test_single_constraint_is_the_half_plane_projection(cbf):
    """One active row and an inactive box: the QP solution is the Euclidean projection."""
    state = np.array([0.0, 0.0, 0.3, 0, 0, 0])
    view = View.from_world(0.0, state, np.array([3.0, 3.0, 0.0]), np.array([[0.9, 0.6, 0.1, -0.2, 0.25]]))
    u, info = cbf.command(view)
    n, rhs, _ = barrier_rows(state, view.obstacles, None, cbf.margin, cbf.alpha)
    u0 = info["u_nom"]
    viol = rhs[0] - n[0] @ u0
    assert viol > 0                                      # the nominal command is unsafe here
    proj = u0 + viol * n[0]
    assert np.all(np.abs(proj) <= V_MAX)
    assert np.allclose(u[:2], proj, atol=1e-7)


def test_no_obstacle_gives_the_saturated_nominal(cbf):
    view = View.from_world(0.0, np.array([0, 0, 0.0, 0, 0, 0]), np.array([3.0, 1.0, 0.0]), np.zeros((0, 5)))
    plan = cbf.plan(view)
    assert plan.chunk.shape == (H, 3)
    assert np.allclose(plan.chunk[0], [1.0, 1 / 3, 0.0])       # k_p g scaled into the box
    assert np.allclose(nominal_command([0.1, 0.05]), [0.15, 0.075])


def test_infeasible_qp_relaxes_and_brakes_without_raising(cbf):
    """Two obstacles closing in head-on from both sides faster than V_MAX: no safe command exists."""
    state = np.array([0.0, 0.0, 0.0, 0, 0, 0])
    obst = np.array([[0.6, 0.0, -1.6, 0.0, 0.25], [-0.6, 0.0, 1.6, 0.0, 0.25]])
    view = View.from_world(0.0, state, np.array([3.0, 0.0, 0.0]), obst)
    plan = cbf.plan(view)
    assert plan.info["relaxed"] and plan.info["slack"] > 0
    assert np.all(np.isfinite(plan.chunk)) and np.all(np.abs(plan.chunk) <= V_MAX)
    assert abs(plan.chunk[0, 0]) < 1e-6                 # the symmetric squeeze: stand still along x


def test_blocked_corridor_freezes_and_an_offset_one_does_not():
    cbf = pierflow.load_controller("cbf")
    start, goal = np.array([0, 0, math.pi / 4, 0, 0, 0.0]), np.array([3.0, 3.0, math.pi / 4])
    blocked = Scenario("blocked", start, goal, np.array([[1.5, 1.5, 0, 0, 0.3]]), max_time_s=8.0)
    res = sim.run_episode(blocked, cbf)
    assert res.outcome == "timeout" and res.frozen
    assert res.min_clearance_m > 0.0
    offset = Scenario("offset", start, goal, np.array([[1.4, 1.6, 0, 0, 0.3]]), max_time_s=15.0)
    assert sim.run_episode(offset, cbf).outcome == "success"


def test_cbf_never_collides_on_a_few_eval_cases():
    from pierflow.env import scenarios
    res = sim.run_batch(scenarios.suite("eval", 6), pierflow.load_controller("cbf"))
    assert all(r.outcome != "collision" for r in res)


def test_exact_2d_active_set_equals_osqp_and_fresh_qpoases():
    """The enumeration shortcut gives the solvers' answer (and their feasibility verdict)."""
    from pierflow.policies.cbf import qp_2d_exact
    rng = np.random.default_rng(5)
    osqp = CBFController(solver="osqp", exact2d=False)
    agree = infeasible = 0
    for it in range(300):
        m = rng.integers(0, 7)
        ang = rng.uniform(-math.pi, math.pi, m)
        n = np.c_[np.cos(ang), np.sin(ang)]
        rhs = rng.uniform(-1.2, 0.9, m)
        u_nom = rng.uniform(-1.3, 1.3, 2)
        u_fast = qp_2d_exact(u_nom, n, rhs)
        u_os, info = osqp.filter(u_nom, n, rhs)
        if info["relaxed"]:
            assert u_fast is None
            infeasible += 1
            continue
        assert u_fast is not None
        assert np.allclose(u_fast, u_os, atol=1e-5)
        if it % 5 == 0:     # a fresh qpOASES instance (a reused one may hotstart into a stale point)
            u_qp, info_qp = CBFController(solver="qpoases", exact2d=False).filter(u_nom, n, rhs)
            assert not info_qp["relaxed"] and np.allclose(u_fast, u_qp, atol=1e-7)
        agree += 1
    assert agree > 180 and infeasible > 5
