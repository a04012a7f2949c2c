"""The latency protocol: warm-up excluded, queries counted, network timed beside, JSON schema."""
import json

import numpy as np
import pytest

from pierflow import cli, registry
from pierflow.config import H
from pierflow.env.controller import GoToGoal, Plan, View
from pierflow.errors import PierflowError
from pierflow.eval import latency


class CountingGoal(GoToGoal):
    """Go-to-goal that counts its calls (a "learned" one times a fake network too)."""

    def __init__(self, learned=False):
        super().__init__()
        self.learned = learned
        self.backend = "counting-backend"      # recorded in the latency block
        self.plans = self.forwards = 0
        self.execute_steps = 2

    def plan(self, view):
        self.plans += 1
        return super().plan(view)

    def network_forward(self, view):
        self.forwards += 1
        return np.tanh(np.outer(view.obs, view.obs)).sum()


def test_warmup_is_executed_but_not_recorded():
    c = CountingGoal()
    raw = latency.measure(c, queries=30, warmup=5)       # warm-up is raised to the minimum 20
    assert len(raw["latency_ms"]) == 30
    assert c.plans == raw["decisions"] == 30 + latency.WARMUP_MIN
    assert raw["network_ms"] is None and c.forwards == 0
    assert all(v > 0 for v in raw["latency_ms"])


def test_learned_controllers_time_the_network_on_the_same_views():
    c = CountingGoal(learned=True)
    raw = latency.measure(c, queries=40)
    assert len(raw["network_ms"]) == len(raw["latency_ms"]) == 40
    assert c.forwards == c.plans == 60
    with pytest.raises(PierflowError):
        latency.measure(c, queries=0)


def test_cli_writes_the_latency_document(monkeypatch, tmp_path):
    monkeypatch.setitem(registry.REGISTRY, "counting", f"{__name__}:CountingGoal")
    out = tmp_path / "lat.json"
    assert cli.main(["latency", "--controllers", "goal,counting", "--queries", "25", "--out", str(out)]) == 0
    doc = json.loads(out.read_text())
    assert doc["version"] == 1 and doc["protocol"]["queries"] == 25 and doc["machine"]["cores"] >= 1
    for name in ("goal", "counting"):
        block = doc["controllers"][name]
        assert set(block["latency_ms"]) >= {"mean", "p50", "p95", "max"}
        assert block["queries"] == 25 and block["threads"] == 1
        assert block["latency_ms"]["p50"] <= block["latency_ms"]["p95"] <= block["latency_ms"]["max"]
    assert "backend" not in doc["controllers"]["goal"]          # recorded only where there is one
    assert doc["controllers"]["counting"]["backend"] == "counting-backend"
    assert cli.main(["latency", "--controllers", "bogus", "--queries", "5", "--out", str(out)]) == 2


def test_cli_passes_options_to_the_controller_and_records_them(tmp_path, capsys):
    out = tmp_path / "lat.json"
    assert cli.main(["latency", "--controllers", "pierflow", "--queries", "5", "--option", "pierflow.M=4",
                     "--out", str(out)]) == 0
    block = json.loads(out.read_text())["controllers"]["pierflow"]
    assert block["options"] == {"M": 4} and block["queries"] == 5
    assert cli.main(["latency", "--controllers", "pierflow", "--queries", "5", "--option", "mpc.M=4",
                     "--out", str(out)]) == 2
    assert "--option 'mpc.M=4': 'mpc' is not one of --controllers (pierflow)" in capsys.readouterr().err


def test_checkpoint_arguments():
    assert latency.parse_checkpoints(["a.json"], ["pierflow"]) == {"pierflow": {"checkpoint": "a.json"}}
    assert latency.parse_checkpoints(["bc=x", "ddpm=y"], ["bc", "ddpm"]) == {
        "bc": {"checkpoint": "x"}, "ddpm": {"checkpoint": "y"}}
    with pytest.raises(PierflowError):
        latency.parse_checkpoints(["x"], ["bc", "ddpm"])


def test_plan_chunk_shape_is_what_the_protocol_executes():
    p = GoToGoal().plan(View.from_world(0.0, np.zeros(6), np.array([3.0, 3.0, 0.0]), np.zeros((0, 5))))
    assert isinstance(p, Plan) and p.chunk.shape == (H, 3)
