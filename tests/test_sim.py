import numpy as np

from pierflow.config import DT, R_ROB
from pierflow.env.controller import Controller, GoToGoal, Plan
from pierflow.env.scenarios import Scenario, suite
from pierflow.env.sim import LAG, BatchSim, chassis_step, run_batch, run_episode, saturate, swept_min_distance


def _scenario(obstacles=(), start=(0, 0, 0, 0, 0, 0), goal=(3, 0, 0), max_time=5.0, sid="t"):
    return Scenario(id=sid, start=np.array(start, float), goal=np.array(goal, float),
                    obstacles=np.array(obstacles, float).reshape(-1, 5), max_time_s=max_time)


class Constant(Controller):
    name = "constant"

    def __init__(self, u):
        self.u = np.asarray(u, float)

    def plan(self, view):
        return Plan(np.tile(self.u, (20, 1)))


def test_saturation_and_nan_brake():
    np.testing.assert_allclose(saturate(np.array([3.0, -2.0, 9.0])), [1.0, -1.0, 1.0])
    np.testing.assert_allclose(saturate(np.array([np.nan, 0.5, np.inf])), [0.0, 0.5, 0.0])


def test_first_order_lag():
    s = np.zeros(6)
    s1 = chassis_step(s, np.array([1.0, 0, 0]))
    np.testing.assert_allclose(s1[3], LAG)
    assert 0.3 < LAG < 0.5
    for _ in range(40):
        s = chassis_step(s, np.array([1.0, 0, 0]))
    np.testing.assert_allclose(s[3], 1.0, atol=1e-6)


def test_swept_distance_catches_a_pass_through():
    # the robot jumps from one side of a small obstacle to the other within one step
    d = swept_min_distance(np.array([-0.5, 0.0]), np.array([0.5, 0.0]), np.zeros(2), np.zeros(2))
    assert d < 1e-12
    # end points alone would say "far apart"
    assert np.linalg.norm([0.5, 0.0]) > R_ROB + 0.05


def test_collision_detected_inside_a_step_that_end_checks_miss():
    # a very fast thin obstacle crosses the robot's position during one step
    obst = [[0.0, -0.6, 0.0, 24.0, 0.05]]   # moves 1.2 m in one 0.05 s step, through the robot
    sc = _scenario(obst, goal=(3, 3, 0))
    sim = BatchSim([sc])
    sim.step(np.zeros((1, 3)))
    end_gap = np.linalg.norm(sim.state[0, :2] - sim.obstacles[0, 0, :2]) - R_ROB - 0.05
    assert end_gap > 0.2                      # an end-of-step check sees no contact
    assert sim.outcome[0] == "collision"


def test_outcomes_success_collision_timeout():
    ok = run_episode(_scenario(), GoToGoal())
    assert ok.outcome == "success" and 2.9 < ok.path_m < 3.2 and ok.time_s < 5.0
    hit = run_episode(_scenario([[1.5, 0, 0, 0, 0.3]]), GoToGoal())
    assert hit.outcome == "collision" and hit.min_clearance_m < 0
    late = run_episode(_scenario(max_time=1.0), Constant([0.0, 0.0, 0.0]))
    assert late.outcome == "timeout" and abs(late.time_s - 1.0) < 1e-9 and late.frozen


def test_exactly_one_outcome_and_done_freezes_episode():
    sims = BatchSim([_scenario(), _scenario([[1.5, 0, 0, 0, 0.3]], sid="b")])
    for _ in range(200):
        sims.step(np.tile([1.0, 0.0, 0.0], (2, 1)))
    assert set(sims.outcome) <= {"success", "collision", "timeout"} and sims.done.all()
    before = sims.state.copy()
    sims.step(np.tile([1.0, 0.0, 0.0], (2, 1)))
    np.testing.assert_array_equal(before, sims.state)


def test_batched_equals_sequential():
    cases = suite("eval", 12)
    seq = [run_episode(s, GoToGoal()) for s in cases]
    bat = run_batch(cases, GoToGoal())
    for a, b in zip(seq, bat):
        assert a.outcome == b.outcome
        assert abs(a.time_s - b.time_s) < 1e-9 and abs(a.path_m - b.path_m) < 1e-9


def test_latency_and_trajectory_recorded():
    r = run_episode(_scenario(), GoToGoal())
    assert len(r.latency_ms) == len(r.commands) and all(x >= 0 for x in r.latency_ms)
    assert r.trajectory.shape[1] == 7 and abs(r.trajectory[-1, 0] - r.time_s) < 1e-9
    assert np.allclose(np.diff(r.trajectory[:, 0]), DT)


def test_the_one_episode_runner_calls_its_hooks_in_order():
    from pierflow.env.sim import EpisodeHooks
    calls = []
    hooks = EpisodeHooks(before_plan=lambda sim: calls.append(("before", int(sim.steps[0]))),
                         after_plan=lambda sim, view, plan, ms: calls.append(("after", int(sim.steps[0]))),
                         stop=lambda: sum(c[0] == "after" for c in calls) >= 3)
    res = run_episode(_scenario(), GoToGoal(execute_steps=2), hooks=hooks)
    # no perturbation hook before the first plan; each plan is followed by E = 2 steps
    assert calls == [("after", 0), ("before", 2), ("after", 2), ("before", 4), ("after", 4)]
    assert res.outcome == "" and len(res.latency_ms) == 3          # stopped early: no outcome
    seen = []

    def decide(view):
        seen.append(float(view.t))
        return GoToGoal().plan(view)

    full = run_episode(_scenario(), GoToGoal(), hooks=EpisodeHooks(decide=decide))
    assert full.outcome == "success" and len(seen) == len(full.latency_ms)
