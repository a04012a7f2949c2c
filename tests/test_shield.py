"""The safety filter: minimally invasive, safe, the same in lockstep as episode by episode, and
never passing a non-finite command to the chassis."""
import json

import numpy as np
import pytest

from pierflow import registry
from pierflow.config import H
from pierflow.env import protocol as protocols
from pierflow.env.controller import Controller, Plan, View
from pierflow.env.scenarios import ScenarioError, from_dict, suite
from pierflow.env.sim import BatchSim, run_batch, run_episode, saturate
from pierflow.eval import bench
from pierflow.policies import shield as S
from pierflow.policies.cbf import barrier_rows


class Straight(Controller):
    """Full speed along body x, whatever is in the way (a controller that needs a filter)."""

    name = "straight"
    learned = True
    execute_steps = 2

    def plan(self, view):
        return Plan(chunk=np.tile([1.0, 0.0, 0.0], (H, 1)), t=float(view.t))

    def plan_batch(self, view):
        return np.tile([1.0, 0.0, 0.0], (len(view), H, 1))


def _head_on_dict():
    return {"id": "head-on", "start": {"x": 0, "y": 0, "theta": 0, "vx": 0, "vy": 0, "omega": 0},
                               "goal": {"x": 3, "y": 0.0, "theta": 0},
                               "obstacles": [{"x": 1.5, "y": 0.02, "vx": -0.3, "vy": 0, "radius": 0.25}],
                               "max_time_s": 6.0}


def _head_on():
    """An obstacle dead ahead, closing in."""
    return from_dict({"version": 1, "scenarios": [_head_on_dict()]})[0]


def test_filter_makes_a_collision_course_safe():
    plain = run_episode(_head_on(), Straight())
    safe = run_episode(_head_on(), S.wrap(Straight()))
    assert plain.outcome == "collision"
    assert safe.outcome != "collision" and safe.min_clearance_m > 0
    assert safe.filter["changed"] > 0 and safe.filter["stops"] == 0
    assert 0 < safe.filter["dv_max"] <= 2 * np.sqrt(2)


def test_a_safe_command_passes_unchanged_and_a_filtered_one_meets_every_row():
    sh = S.wrap(Straight(), margin=0.05, alpha=2.0)
    state = np.array([0.0, 0.0, 0.3, 0, 0, 0])
    far = np.array([[[5.0, 5.0, 0.0, 0.0, 0.3]]])
    u = np.array([[0.7, -0.2, 0.4]])
    assert np.array_equal(sh.filter_commands(state[None], far, np.ones((1, 1), bool), u), u)
    near = np.array([[0.6, 0.15, 0.0, 0.0, 0.25]])
    out = sh.filter_command(state, near, np.ones(1, bool), np.array([1.0, 0.0, 0.4]))
    n, rhs, _ = barrier_rows(state, near, None, 0.05, 2.0)
    assert not np.allclose(out[:2], [1.0, 0.0])
    assert np.all(n @ out[:2] >= rhs - 1e-7) and out[2] == 0.4      # omega untouched


def test_screened_batch_equals_the_qp_row_by_row():
    """The vectorised screen, the scalar screen and the plain QP give the same commands."""
    rng = np.random.default_rng(3)
    sh = S.wrap(Straight(), margin=0.05, alpha=2.0)
    N, n = 400, 4
    state = np.c_[rng.uniform(-1, 1, (N, 2)), rng.uniform(-np.pi, np.pi, N), np.zeros((N, 3))]
    obst = np.c_[rng.uniform(-1.5, 1.5, (N * n, 2)), rng.uniform(-0.5, 0.5, (N * n, 2)),
                 rng.uniform(0.15, 0.4, N * n)].reshape(N, n, 5)
    mask = rng.random((N, n)) < 0.8
    u = rng.uniform(-1.3, 1.3, (N, 3))
    batch = sh.filter_commands(state, obst, mask, u)
    single = np.concatenate([sh.filter_commands(state[i:i + 1], obst[i:i + 1], mask[i:i + 1], u[i:i + 1])
                             for i in range(N)])
    exact = np.stack([sh.filter_command(state[i], obst[i], mask[i], u[i]) for i in range(N)])
    assert np.array_equal(batch, single) and np.array_equal(batch, exact)
    changed = np.any(batch != saturate(u), axis=1)
    assert 0 < changed.sum() < N        # the draw has both kinds of rows


def test_non_finite_input_never_reaches_the_chassis():
    sh = registry.load_controller("pierflow-shielded")
    view = View.from_world(0.0, [0.0, 0.0, np.nan, 0, 0, 0], [3.0, 3.0, 0.785], [[1, 1, 0, 0, 0.3]])
    plan = sh.plan(view)
    assert np.all(plan.chunk == 0) and sh.stops == 1
    out = sh.filter_commands(np.zeros((1, 6)), np.zeros((1, 0, 5)), np.zeros((1, 0), bool),
                             np.array([[np.nan, 0.5, 0.0]]))
    assert np.array_equal(out, np.zeros((1, 3))) and sh.stops == 2
    sim = BatchSim([_head_on()])
    straight = S.wrap(Straight())
    sim.send(straight, np.array([[np.inf, 0.0, 0.0]]))
    assert np.all(np.isfinite(sim.state)) and straight.filter_record(0)["stops"] == 1


def test_lockstep_equals_episode_by_episode():
    scen = protocols.get(None).apply(suite("val", 12, start=9000))
    ctrl = registry.load_controller("pierflow-shielded")
    batch = [r.row("x") for r in run_batch(scen, ctrl)]
    single = [run_episode(s, ctrl).row("x") for s in scen]
    assert batch == single
    assert all(r["filter"]["commands"] > 0 for r in batch)


@pytest.mark.parametrize("name", ["pierflow", "bc", "ddim", "ddpm", "pierflow-fp32"])
def test_every_learned_controller_can_be_shielded(name):
    ctrl = registry.load_controller(name, shield={"margin": 0.1, "alpha": 4.0})
    assert isinstance(ctrl, S.Shield) and ctrl.name == f"{name}-shielded"
    assert ctrl.settings["margin"] == 0.1 and ctrl.learned
    assert ctrl.backend == registry.load_controller(name).backend
    if name != "pierflow-fp32":
        assert registry.load_controller(f"{name}-shielded").filters


def test_bench_reports_what_the_filter_did(tmp_path):
    scen, source = bench.evaluation_suite(6, 0)
    doc = bench.run(["pierflow-shielded"], scen, source, latency_queries=25, progress=False, log=None)
    f = doc["controllers"]["pierflow-shielded"]["filter"]
    rows = doc["episodes"]
    assert f["commands"] == sum(r["filter"]["commands"] for r in rows)
    assert 0 <= f["changed_share"] <= 1 and f["stops"] == 0
    assert doc["controllers"]["pierflow-shielded"]["latency_ms"]["p50"] > 0


def test_a_scenario_file_is_refused_as_before(tmp_path):
    bad = tmp_path / "bad.json"
    bad.write_text('{"version": 1, "scenarios": [{"id": "a", "start": {"x": 0}, "goal": {"x": 1, "y": 1}}]}')
    with pytest.raises(ScenarioError):
        bench.file_suite(bad)
    good = tmp_path / "good.json"
    good.write_text(json.dumps({"version": 1, "scenarios": [_head_on_dict()]}))
    scen, _ = bench.file_suite(good)
    rows, _ = bench.evaluate("pierflow-shielded", protocols.get(None).apply(scen), progress=False)
    assert rows[0]["outcome"] in ("success", "timeout", "collision") and rows[0]["filter"]["commands"] > 0


def test_a_stale_perception_never_speeds_the_robot_up():
    """With ``cap`` (the deployment when LiDAR frames are missing) the filtered command is no
    faster than the chunk's, even where the barrier would push the robot sideways."""
    sh = S.wrap(Straight(), margin=0.05, alpha=2.0)
    sim = BatchSim([_head_on()])
    near = (np.array([[[0.5, 0.05, -0.5, 0.0, 0.25]]]), np.ones((1, 1), bool))
    u = np.array([[0.3, 0.0, 0.0]])
    assert np.linalg.norm(sh.filter_commands(sim.state, near[0], near[1], u)[0, :2]) > 0.3
    capped = sh.filter_commands(sim.state, near[0], near[1], u, episode=[0], cap=True)
    assert np.linalg.norm(capped[0, :2]) <= 0.3 + 1e-12
    assert sh.filter_record(0)["capped"] == 1 and sh.filter_record(0)["changed"] == 1


def test_the_filter_counts_its_own_interventions_per_episode():
    """The shield keeps each episode's counts (the runners say which rows are which episodes); a call
    without episodes (the latency protocol's) counts nothing, and ``reset`` forgets them."""
    sh = S.wrap(Straight(), margin=0.05, alpha=2.0)
    state = np.zeros((2, 6))
    obst = np.array([[[0.5, 0.0, -0.5, 0.0, 0.25]], [[5.0, 5.0, 0.0, 0.0, 0.25]]])
    mask = np.ones((2, 1), bool)
    u = np.array([[0.8, 0.0, 0.0], [0.8, 0.0, 0.0]])
    sh.filter_commands(state, obst, mask, u)
    assert sh.filter_record(0) is None
    for _ in range(3):
        out = sh.filter_commands(state, obst, mask, u, episode=[4, 2])
    near, far = sh.filter_record(4), sh.filter_record(2)
    assert near["commands"] == far["commands"] == 3 and near["changed"] == 3 and far["changed"] == 0
    assert near["dv_sum"] == pytest.approx(3 * np.linalg.norm(out[0, :2] - u[0, :2]), abs=1e-6)
    assert far["dv_max"] == 0.0 and sh.filter_record(0) is None and "capped" not in near
    sh.reset()
    assert sh.filter_record(4) is None


@pytest.mark.parametrize("faults", [None, "lidar-drop=0.5,latency-spike=0.2:150"])
def test_deployment_runs_the_filter_on_the_robot_side(faults):
    from pierflow.deploy.loop import deploy
    r = deploy("multi-dynamic", registry.load_controller("pierflow-shielded"), latency="edge", faults=faults)
    assert r.outcome in ("success", "timeout", "collision") and r.filter["commands"] > 0
    assert np.all(np.isfinite(r.commands)) and r.table_row()["filter"] == r.filter


def test_the_settings_rule_picks_the_least_invasive_admissible_setting():
    from pierflow.eval.studies.shield_settings import choose
    plain = {"success": 10}

    def row(m, a, s, c, share, mean=0.1):
        return {"margin": m, "alpha": a, "success": s, "collision": c,
                "filter": {"changed_share": share, "mean_change_mps": mean}}
    rows = [row(0, 8, 11, 1, 0.01), row(0.05, 4, 10, 0, 0.05), row(0.1, 2, 12, 0, 0.0505), row(0, 2, 9, 0, 0.02)]
    assert choose(plain, rows) == {"margin": 0.1, "alpha": 2, "kappa": 0.0, "admissible": True}   # tie: more success
    assert choose({"success": 20}, rows) == {"margin": 0.1, "alpha": 2, "kappa": 0.0, "admissible": False}


def test_the_interval_rule_admits_successes_inside_the_unfiltered_interval():
    from pierflow.eval.stats import wilson
    from pierflow.eval.studies.shield_settings import choose
    plain = {"success": 1880, "episodes": 2000}
    lo = wilson(1880, 2000)[0] * 2000                  # about 1868: 1870 is inside, 1860 is not

    def row(a, k, s, c, share):
        return {"margin": 0.0, "alpha": a, "kappa": k, "success": s, "collision": c, "episodes": 2000,
                "filter": {"changed_share": share, "mean_change_mps": 0.1}}
    inside, outside = row(4, 2, int(lo) + 2, 0, 0.3), row(1, 0, int(lo) - 8, 0, 0.6)
    assert choose(plain, [inside, outside, row(4, 0, 1890, 3, 0.01)], "interval") == {
        "margin": 0.0, "alpha": 4, "kappa": 2, "admissible": True}
    assert choose(plain, [outside, row(4, 0, 1890, 3, 0.01)], "interval")["admissible"] is False


def test_a_closing_obstacle_gets_a_smaller_barrier_rate():
    from pierflow.policies.cbf import barrier_rows
    state = np.array([0.0, 0.0, 0.0])
    toward = np.array([[1.0, 0.0, -0.5, 0.0, 0.2]])          # 1 m ahead, closing at 0.5 m/s
    away = np.array([[1.0, 0.0, 0.5, 0.0, 0.2]])
    n, rhs0, h = barrier_rows(state, toward, margin=0.0, alpha=4.0)
    _, rhs2, _ = barrier_rows(state, toward, margin=0.0, alpha=4.0, kappa=2.0)
    # alpha / (1 + 2 * 0.5) = alpha / 2: the rate term halves, the row asks the robot to give way sooner
    assert np.isclose(rhs2 - 0.5, (rhs0 - 0.5) / 2) and rhs2 > rhs0
    assert np.allclose(barrier_rows(state, away, margin=0.0, alpha=4.0, kappa=2.0)[1],
                       barrier_rows(state, away, margin=0.0, alpha=4.0)[1])
    with pytest.raises(ValueError, match="kappa"):
        registry.load_controller("cbf", shield={"margin": 0.0, "alpha": 4.0, "kappa": -1.0})


def test_the_state_dependent_rate_gives_the_same_commands_batched_and_alone():
    filt = registry.load_controller("cbf", shield={"margin": 0.0, "alpha": 4.0, "kappa": 2.0})
    rng = np.random.default_rng(3)
    state = np.c_[rng.uniform(-1, 1, (64, 2)), rng.uniform(-3, 3, 64), np.zeros((64, 3))]
    obstacles = np.c_[rng.uniform(-1.5, 1.5, (64, 3, 2)), rng.uniform(-0.6, 0.6, (64, 3, 2)),
                      np.full((64, 3, 1), 0.25)]
    mask = np.ones((64, 3), bool)
    u = rng.uniform(-0.8, 0.8, (64, 3))
    batch = filt.filter_commands(state, obstacles, mask, u)
    alone = np.array([filt.filter_commands(state[i:i + 1], obstacles[i:i + 1], mask[i:i + 1], u[i:i + 1])[0]
                      for i in range(64)])
    assert np.allclose(batch, alone) and not np.allclose(batch, u)


def test_the_settings_study_and_the_chapter_table_run(tmp_path, capsys):
    from pierflow.eval import studies
    out = tmp_path / "s.json"
    assert studies.run_study("shield-settings", ["--episodes", "4", "--margins", "0,0.1", "--alphas", "4",
                                                 "--out", str(out), "--md", str(tmp_path / "s.md")]) == 0
    doc = json.loads(out.read_text())
    assert [(r["margin"], r["alpha"]) for r in doc["settings"]] == [(0.0, 4.0), (0.1, 4.0)]
    out2 = tmp_path / "k.json"
    assert studies.run_study("shield-settings", ["--episodes", "4", "--margins", "0", "--alphas", "4",
                                                 "--kappas", "0,2", "--rule", "interval", "--out", str(out2)]) == 0
    doc = json.loads(out2.read_text())
    assert [r.get("kappa", 0.0) for r in doc["settings"]] == [0.0, 2.0] and doc["rule"] == "interval"
    assert doc["choice"]["margin"] in (0.0, 0.1) and "| no filter |" in (tmp_path / "s.md").read_text()
    assert studies.run_study("mean-collapse", ["--episodes", "2"]) == 0
    assert "PIER-Flow + safety filter" in capsys.readouterr().out


def test_the_mean_collapse_study_names_the_broad_policies_and_refuses_eval_cases(capsys):
    from pierflow.eval import studies
    from pierflow.eval.studies.mean_collapse import VARIANTS, broad_rows
    names = [name for _, name, _ in broad_rows()]
    assert names == ["pierflow-broad", "pierflow-broad", "pierflow-broad", "bc-broad",
                     "pierflow-broad-shielded", "bc-broad-shielded"]
    assert [kw for *_, kw in broad_rows()] == [kw for *_, kw in VARIANTS]
    with pytest.raises(SystemExit):
        studies.run_study("mean-collapse", ["--family", "broad-eval"])
    assert "--family 'broad-eval': the study reads val cases only" in capsys.readouterr().err


def test_the_int8_batch_study_finds_batches_equal_to_single_calls(capsys):
    from pierflow.eval import studies
    from pierflow.eval.studies.int8_batch import compare
    from pierflow.eval.studies.spread import observations
    assert studies.run_study("int8-batch", ["--observations", "20"]) == 0
    assert capsys.readouterr().out.count("batch equals single calls: True") == 4
    assert compare("bc", {}, observations(limit=10))["equal"]


def test_each_shielded_controller_gets_its_own_settings(monkeypatch):
    """The registry's filter settings (the broad policies') reach ``load_controller`` and the step hashes;
    equal settings keep the steps' configuration as it was."""
    import dataclasses

    from pierflow.policies import shield
    from pierflow.reproduce.stages import _shield_config
    broad, broad_flow = ({"margin": 0.02, "alpha": 1.0}, {"margin": 0.0, "alpha": 1.0})
    assert _shield_config(["pierflow-shielded", "bc-shielded"]) == {"shield": shield.DEFAULTS}
    assert _shield_config(["bc-broad-shielded"]) == {"shield": broad}
    assert _shield_config(["pierflow-broad-shielded"]) == {"shield": broad_flow} != {"shield": broad}
    assert registry.load_controller("pierflow-broad-shielded", backend="torch").margin == 0.0
    other = {"margin": 0.1, "alpha": 4.0}
    row = registry.SPECS["bc-broad-shielded"]
    monkeypatch.setitem(registry.SPECS, row.name, dataclasses.replace(row, settings=other))
    ctrl = registry.load_controller("bc-broad-shielded")
    assert (ctrl.margin, ctrl.alpha) == (0.1, 4.0)
    assert (registry.load_controller("bc-shielded").margin, registry.load_controller("bc", shield=True).alpha) == (0.05, 8.0)
    assert _shield_config(["bc-broad-shielded"]) == {"shield": other}
    assert _shield_config(["pierflow-shielded", "bc-broad-shielded"])["shield"]["bc-broad-shielded"] == other
