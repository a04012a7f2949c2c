"""The emulated deployment loop: buffer semantics, dead time, busy planner, faults, latency models, CLI."""
import argparse
import json
import math

import numpy as np
import pytest

from pierflow.cli import main
from pierflow.config import DT, V_MAX, W_MAX, H
from pierflow.deploy import buffer, faults, latency_models, loop, scenarios, table
from pierflow.deploy.errors import DeployError
from pierflow.deploy.latency_models import Constant
from pierflow.env import sim
from pierflow.env.controller import Controller, GoToGoal, Plan


# ---------------------------------------------------------------------------- buffer
def test_buffer_drops_stale_and_brakes_when_empty():
    buf = buffer.CommandBuffer()
    assert buf.pop(0.0) == (None, None, None)                 # nothing yet: brake
    chunk = np.arange(5 * 3, dtype=float).reshape(5, 3)
    buf.replace(0.10, chunk, plan_id=7, t_frame=0.075)
    assert buf.pop(0.05)[0] is None                           # stamped later: not for this tick
    u, pid, h = buf.pop(0.20)                                 # 0.10 and 0.15 have passed
    assert pid == 7 and h == 2 and np.array_equal(u, chunk[2])
    assert buf.stale == 2
    u, _, h = buf.pop(0.25)
    assert h == 3
    # the newest plan replaces whatever was left
    buf.replace(0.30, -chunk, plan_id=8, t_frame=0.275)
    u, pid, h = buf.pop(0.30)
    assert pid == 8 and h == 0 and np.array_equal(u, -chunk[0])
    for t in (0.35, 0.40, 0.45, 0.50):
        assert buf.pop(t)[1] == 8
    assert buf.pop(0.55) == (None, None, None)                # chunk used up: brake, never reuse


def test_zero_latency_truth_perception_matches_the_simulator():
    """phase 0, no latency, true obstacles: exactly sim.run_episode with E = 2."""
    sc = scenarios.scenario("multi-dynamic")
    r = loop.deploy(sc, GoToGoal(execute_steps=2), latency=Constant(0.0), phase=0.0, perceive="truth")
    e = sim.run_episode(sc, GoToGoal(execute_steps=2))
    assert r.outcome == e.outcome and r.time_s == pytest.approx(e.time_s)
    assert np.abs(r.trajectory - e.trajectory).max() < 1e-12
    assert np.abs(r.commands - e.commands).max() < 1e-12
    assert r.counts["brake_ticks"] == 0 and r.counts["stale_dropped"] == 0
    # the run is the simulator's episode record, extended: same outcome strings, same row
    assert isinstance(r, sim.EpisodeResult) and r.outcome in sim.OUTCOMES
    assert r.row() == e.row(r.controller)
    assert np.abs(r.commands - np.array([tr["command"] for tr in r.trace])).max() <= 5e-6   # trace: 5 decimals
    assert r.to_json()["timing"]["frame_phase_s"] == 0.0


def test_latency_becomes_dead_time():
    sc = scenarios.scenario("single-static")
    fast = loop.deploy(sc, GoToGoal(), latency=Constant(5.0))
    slow = loop.deploy(sc, GoToGoal(), latency=Constant(70.0))
    # 5 ms < the 25 ms frame phase: every plan starts at h = 0; 70 ms: h = 0 is stale on arrival
    first = lambda r: {tr["plan"]: tr["h"] for tr in reversed(r.trace) if tr["plan"] is not None}  # noqa: E731
    assert set(first(fast).values()) == {0}
    assert set(first(slow).values()) == {1}
    assert fast.counts["stale_dropped"] == 0 and slow.counts["stale_dropped"] > 10
    ages = [tr["plan_age_s"] for tr in slow.trace if tr["plan_age_s"] is not None]
    assert min(ages) == pytest.approx(0.075) and max(ages) == pytest.approx(0.125)


def test_busy_planner_waits_for_the_next_frame():
    r = loop.deploy("single-dynamic", GoToGoal(), latency=Constant(250.0))
    p = r.plans
    assert len(p) > 3
    for a, b in zip(p, p[1:]):
        assert b["t_frame"] >= a["t_ready"] - 1e-9           # never two plans in flight
        assert b["t_frame"] - a["t_ready"] < loop.FRAME_PERIOD + 1e-9   # the first frame after it
    assert r.counts["busy_frames"] >= 2 * (len(p) - 1)


def test_latency_beyond_the_horizon_brakes_the_robot():
    """A plan older than its 1 s chunk when it arrives carries no usable command: brake."""
    r = loop.deploy("single-static", GoToGoal(), latency=Constant(1000 * H * DT + 60))
    cmds = np.array([tr["command"] for tr in r.trace])
    assert np.all(cmds == 0.0)
    assert r.counts["brake_ticks"] == len(r.trace)
    assert r.outcome == "timeout" and r.path_m < 1e-9


# ---------------------------------------------------------------------------- faults
class Erratic(Controller):
    """Emits huge, NaN and infinite commands, and raises now and then."""

    name = "erratic"

    def __init__(self):
        self.rng = np.random.default_rng(0)
        self.calls = 0

    def plan(self, view):
        self.calls += 1
        if self.calls % 7 == 0:
            raise RuntimeError("solver exploded")
        chunk = self.rng.normal(0.0, 5.0, (H, 3))
        chunk[self.rng.random((H, 3)) < 0.1] = np.nan
        chunk[self.rng.random((H, 3)) < 0.05] = np.inf
        return Plan(chunk=chunk, t=float(view.t))


@pytest.mark.parametrize("spec", ["lidar-drop=0.3,latency-spike=0.2:400,noise=0.05",
                                  "lidar-drop=1.0", "latency-spike=1:90", "noise=0.3"])
def test_faults_keep_every_command_finite_and_in_limits(spec):
    r = loop.deploy("multi-dynamic", Erratic(), latency=Constant(20.0), faults=spec, seed=3)
    cmds = np.array([tr["command"] for tr in r.trace])
    assert np.isfinite(cmds).all()
    assert (np.abs(cmds[:, :2]) <= V_MAX + 1e-12).all() and (np.abs(cmds[:, 2]) <= W_MAX + 1e-12).all()
    assert r.outcome in sim.OUTCOMES
    inj = r.faults["injected"]
    assert r.faults["spec"] == spec
    assert len(inj["dropped_frames"]) == r.counts["dropped_frames"]
    if "lidar-drop=1.0" in spec:
        assert r.counts["plans"] == 0 and r.counts["brake_ticks"] == len(r.trace)
    if "latency-spike=1:" in spec:
        assert len(inj["latency_spikes"]) == r.counts["plans"] > 0
        assert min(p["latency_ms"] for p in r.plans) == pytest.approx(110.0)
    if spec.startswith("noise"):
        assert inj["noise_sigma_m"] == 0.3 and r.perception["noise_sigma_m"] == 0.3
    assert r.counts["plan_errors"] == len(inj["plan_errors"])
    doc = r.to_json()
    json.dumps(doc)                                               # serialisable, NaN-free
    assert doc["faults"]["injected"] == inj


def test_fault_spec_parsing():
    f = faults.parse_faults("lidar-drop=0.2, latency-spike=0.1:300 ,noise=0.05")
    assert (f.lidar_drop, f.spike_p, f.spike_ms, f.noise) == (0.2, 0.1, 300.0, 0.05)
    assert faults.parse_faults("").describe()["lidar_drop"] == 0.0
    for bad, words in [("lidar-drop=1.5", "[0, 1]"), ("lidar-drop=x", "number"), ("latency-spike=0.1", "P:MS"),
                       ("latency-spike=0.1:-5", ">= 0"), ("noise=nan", "finite"), ("wind=3", "unknown fault"),
                       ("noise", "KEY=VALUE"), ("noise=0.1,noise=0.2", "twice")]:
        with pytest.raises(DeployError, match=None) as exc:
            faults.parse_faults(bad)
        assert words in str(exc.value), (bad, str(exc.value))


# ---------------------------------------------------------------------------- latency models
def test_edge_models_match_table_iii():
    for name, rows in latency_models.EDGE_TABLE.items():
        for sname, (mean, mx) in rows.items():
            m = latency_models.edge_model(name, sname)
            assert m.mean() == pytest.approx(mean, rel=1e-9)
            assert m.quantile(0.99) == pytest.approx(mx, rel=1e-6)
            assert m.shift < mean
    rng = np.random.default_rng(0)
    ddim = latency_models.edge_model("ddim", "multi-dynamic")
    x = np.array([ddim.sample(rng, 0.0) for _ in range(20000)])
    assert x.mean() == pytest.approx(694.94, rel=0.02) and x.min() > 600
    mpc = latency_models.edge_model("mpc", "multi-dynamic")
    y = np.array([mpc.sample(rng, 0.0) for _ in range(20000)])
    assert np.percentile(y, 99.9) > 2 * np.percentile(y, 50)       # MPC's long tail
    assert latency_models.edge_model("bc").describe()["source"].startswith("extrapolated")
    with pytest.raises(DeployError, match="--latency live"):
        latency_models.edge_model("goal")


def test_same_seed_same_run_and_scenarios_are_deterministic():
    a = loop.deploy("multi-dynamic", GoToGoal(), latency="edge", controller_name="pierflow", seed=5,
                      faults="lidar-drop=0.2")
    b = loop.deploy("multi-dynamic", GoToGoal(), latency="edge", controller_name="pierflow", seed=5,
                      faults="lidar-drop=0.2")
    assert a.trace == b.trace and a.latency_ms == b.latency_ms
    for name in scenarios.SCENARIOS:
        sc = scenarios.scenario(name)
        d = np.linalg.norm(sc.goal[:2] - sc.start[:2])
        assert 4.0 < d < 5.0 and len(sc.obstacles) >= 1
        dyn = np.abs(sc.obstacles[:, 2:4]).max() > 0
        assert dyn == ("dynamic" in name)
        # every scenario blocks the straight line: going straight at the goal collides
        assert sim.run_episode(sc, GoToGoal()).outcome == "collision"
    with pytest.raises(DeployError, match="single-static"):
        scenarios.scenario("double-dynamic")


def test_the_package_exposes_the_chapter_api():
    """``from pierflow import deploy`` (chapter 10) reaches the same objects as the modules."""
    import pierflow.deploy as chapter
    assert chapter.deploy is loop.deploy and chapter.Constant is Constant and chapter.DeployError is DeployError
    assert chapter.run_table is table.run_table and chapter.SCENARIOS is scenarios.SCENARIOS
    assert chapter.EDGE_TABLE is latency_models.EDGE_TABLE and chapter.CommandBuffer is buffer.CommandBuffer
    assert set(chapter.__all__) <= set(dir(chapter))


# ---------------------------------------------------------------------------- CLI
def test_cli_writes_the_design_json(tmp_path, capsys):
    out = tmp_path / "d.json"
    rc = main(["deploy", "--scenario", "single-dynamic", "--controller", "goal", "--latency", "live",
               "--faults", "latency-spike=0.5:150", "--out", str(out)])
    assert rc == 0
    doc = json.loads(out.read_text())
    for key in ("scenario", "controller", "outcome", "time_s", "path_m", "latency_ms", "trace", "faults",
                "latency_model"):
        assert key in doc
    assert doc["scenario"] == "single-dynamic" and doc["controller"] == "goal"
    assert set(doc["latency_ms"]) >= {"mean", "p50", "p95", "max"}
    tick = doc["trace"][3]
    assert set(tick) >= {"t", "pose", "command", "plan_age_s"} and len(tick["pose"]) == 3
    assert doc["trace"][1]["t"] - doc["trace"][0]["t"] == pytest.approx(DT)
    assert doc["latency_model"]["kind"] == "live"
    assert doc["faults"]["latency_spike_ms"] == 150.0
    assert "wrote" in capsys.readouterr().out


def test_cli_refuses_bad_input_without_traceback(tmp_path, capsys):
    out = tmp_path / "d.json"
    assert main(["deploy", "--scenario", "single-static", "--controller", "goal", "--faults", "lidar-drop=2",
                 "--out", str(out)]) == 2
    assert "lidar-drop" in capsys.readouterr().err
    assert main(["deploy", "--scenario", "single-static", "--controller", "goal", "--latency", "edge",
                 "--out", str(out)]) == 2                      # no edge profile for the toy controller
    assert "no edge latency profile" in capsys.readouterr().err
    assert main(["deploy", "--controller", "goal", "--out", str(out)]) == 2
    assert not out.exists()


def test_the_table_takes_each_learned_controller_its_weights(tmp_path, capsys):
    """``deploy --all --checkpoint NAME=PATH`` loads those weights (the full pipeline records such a
    command); a missing file or a name outside --controllers is refused before any run."""
    out = tmp_path / "t.json"
    gone = tmp_path / "no-such-weights"
    assert main(["deploy", "--all", "--controllers", "goal,pierflow", "--checkpoint", f"pierflow={gone}",
                 "--out", str(out)]) == 2
    assert "no-such-weights" in capsys.readouterr().err
    assert main(["deploy", "--all", "--controllers", "goal,pierflow", "--checkpoint", f"ddim={gone}",
                 "--out", str(out)]) == 2
    assert "'ddim' is not one of the controllers (goal, pierflow)" in capsys.readouterr().err
    assert not out.exists()


def test_table_markdown_and_unavailable_controllers(tmp_path):
    res = table.run_table(["goal", "no-such-controller"], scenarios=["single-static"], latency="live",
                           log=lambda *_: None)
    assert [r["controller"] for r in res["rows"]] == ["goal"]
    assert "no-such-controller" in res["unavailable"]
    md = table.table_markdown(res["rows"], res["unavailable"])
    assert md.count("\n") == 4 and "| single-static | goal | collision |" in md
    written = table.write_table(res, tmp_path / "t.json", "live", 0, log=lambda *_: None)
    assert {p.name for p in written} == {"t.json", "t.md"}          # the deployment part draws nothing
    assert json.loads((tmp_path / "t.json").read_text())["runs"][0]["controller"] == "goal"
    from pierflow.viz import outputs
    written = outputs.write_deploy_table(res, tmp_path / "v" / "t.json", "live", 0, log=lambda *_: None)
    assert {p.name for p in written} == {"t.json", "t.md", "latency_cdf.png", "trajectories.png"}
    # the command line draws the same figures from the table JSON alone
    runs = outputs.runs_from_table(json.loads((tmp_path / "t.json").read_text()))
    run = runs[("single-static", "goal")]
    assert run.outcome == res["runs"][("single-static", "goal")].outcome and run.trajectory.shape[1] == 4
    outputs.after_command(argparse.Namespace(command="deploy", all=True, out=str(tmp_path / "t.json")),
                          log=lambda *_: None)
    assert (tmp_path / "latency_cdf.png").stat().st_size > 0 and (tmp_path / "trajectories.png").exists()
    assert math.isfinite(res["runs"][("single-static", "goal")].time_s)
