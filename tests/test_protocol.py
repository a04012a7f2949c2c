"""The evaluation protocol: named, recorded everywhere, calibrated on the rows that do not learn."""
import json

import numpy as np
import pytest

from pierflow.cli import main
from pierflow.config import D_SAFE, DATA_DIR
from pierflow.env import protocol as protocols
from pierflow.env import scenarios
from pierflow.env.scenarios import Scenario
from pierflow.env.sim import BatchSim, run_episode
from pierflow.eval import calibrate
from pierflow.registry import load_controller


def test_named_protocols_and_their_fields():
    paper, lenient = protocols.get("paper"), protocols.get("lenient-15s")
    assert protocols.get() is paper and protocols.get(paper) is paper
    assert lenient.max_time_s == 15.0 and lenient.cbf_margin_m == pytest.approx(0.5 * D_SAFE)
    assert paper.cbf_margin_m == D_SAFE
    d = paper.to_dict()
    for key in ("name", "version", "max_time_s", "goal_tol_m", "robot_radius_m", "collision", "cbf_margin_m",
                "family_version"):
        assert key in d
    with pytest.raises(protocols.ProtocolError, match="unknown protocol 'nope'; choose from paper"):
        protocols.get("nope")


def test_the_paper_limit_is_the_shipped_calibration():
    path = DATA_DIR / "results" / calibrate.CALIBRATION_FILE
    if not path.exists():
        pytest.skip("calibration not shipped")
    doc = json.loads(path.read_text())
    assert doc["chosen_max_time_s"] == protocols.PAPER.max_time_s
    assert doc["scenarios"]["family"] == "val"                 # never the evaluation cases
    assert set(doc["paper"]) == {"mpc", "cbf"}                 # never a learned row
    # the chosen row is the grid's minimum distance
    assert doc["chosen"]["distance_pp"] == min(r["distance_pp"] for r in doc["grid"])


def test_family_members_carry_the_protocols_limit():
    assert scenarios.sample(0, "eval").max_time_s == protocols.PAPER.max_time_s
    assert all(s.max_time_s == 15.0 for s in scenarios.suite("val", 3, protocol="lenient-15s"))


def _case(obstacles, start=(0, 0, 0, 0, 0, 0), goal=(3, 0, 0)):
    return Scenario("case-x", np.array(start, float), np.array(goal, float), np.array(obstacles, float).reshape(-1, 5))


def test_unscorable_cases_are_refused_with_their_name():
    with pytest.raises(protocols.ProtocolError, match="'case-x': the robot starts overlapping obstacle 0"):
        BatchSim([_case([[0.3, 0.0, 0.0, 0.0, 0.25]])])
    with pytest.raises(protocols.ProtocolError, match="'case-x': the goal lies inside static obstacle 0"):
        protocols.PAPER.apply([_case([[3.0, 0.1, 0.0, 0.0, 0.3]])])
    # a moving obstacle over the goal can leave: scored
    protocols.PAPER.check(_case([[3.0, 0.1, 0.0, 0.5, 0.3]]))


def test_rescoring_at_a_shorter_limit_equals_running_under_it():
    """No controller sees the limit, so re-scoring long episodes is exact (the calibration's premise)."""
    cbf = load_controller("cbf")
    long_p = protocols.Protocol(name="long", version=1, max_time_s=12.0)
    short_p = protocols.Protocol(name="short", version=1, max_time_s=6.0)
    cases = scenarios.suite("val", 6)
    long_rows = [run_episode(s, cbf).row("cbf") for s in long_p.apply(cases)]
    short_rows = [run_episode(s, cbf).row("cbf") for s in short_p.apply(cases)]
    rescored = calibrate.rescore(long_rows, 6.0)
    assert [r["outcome"] for r in rescored] == [r["outcome"] for r in short_rows]
    assert [r["time_s"] for r in rescored] == pytest.approx([r["time_s"] for r in short_rows])


def test_choose_picks_the_limit_nearest_the_paper():
    def rows(times, outcome="success"):
        return [{"outcome": outcome, "time_s": t} for t in times]
    # MPC always succeeds by 6 s; the CBF's successes spread so that 87.15 % fall before 7 s
    mpc = rows([5.0] * 975) + rows([20.0] * 25, "timeout")
    cbf = rows([6.5] * 871) + rows([7.6] * 129)
    doc = calibrate.choose({"mpc": mpc, "cbf": cbf})
    assert 6.5 <= doc["chosen_max_time_s"] < 7.6
    with pytest.raises(Exception, match="calibration needs episodes of cbf"):
        calibrate.choose({"mpc": mpc})


def test_bench_records_the_protocol_and_the_lenient_one_reproduces_the_old_rules(tmp_path, capsys):
    out = tmp_path / "r.json"
    assert main(["bench", "--controllers", "cbf", "--episodes", "2", "--latency-queries", "0", "--workers", "1",
                 "--no-progress", "--out", str(out)]) == 0
    doc = json.loads(out.read_text())
    assert doc["protocol"]["name"] == "paper" and doc["protocol"]["max_time_s"] == protocols.PAPER.max_time_s
    assert doc["controllers"]["cbf"]["controller_kwargs"]["margin"] == str(D_SAFE)
    assert main(["bench", "--controllers", "cbf", "--episodes", "2", "--latency-queries", "0", "--workers", "1",
                 "--no-progress", "--protocol", "lenient-15s", "--out", str(out)]) == 0
    doc = json.loads(out.read_text())
    assert doc["protocol"]["max_time_s"] == 15.0
    assert doc["controllers"]["cbf"]["controller_kwargs"]["margin"] == str(0.5 * D_SAFE)
    assert "timeout (" not in capsys.readouterr().err


def test_collected_datasets_record_their_protocol(tmp_path):
    from pierflow.expert.collect import collect
    ds = collect(1, tmp_path / "d.npz", workers=1, seed=3, chunk=1, progress=False, protocol="paper")
    assert ds.meta["protocol"]["name"] == "paper"
    assert ds.meta["protocol"]["max_time_s"] == protocols.PAPER.max_time_s
