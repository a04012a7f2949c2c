import json
import math

import numpy as np
import pytest

from pierflow.config import SEED_BASE, SEED_SPAN
from pierflow.env import scenarios as sc


def test_family_matches_the_paper():
    for i in range(50):
        s = sc.sample(i, "train")
        assert np.all(np.abs(s.start[:2]) <= 0.2) and s.start[2] == pytest.approx(math.pi / 4)
        assert np.all(np.abs(s.start[3:5]) <= 0.5)
        np.testing.assert_allclose(s.goal, [3, 3, math.pi / 4])
        assert len(s.obstacles) == 3
        assert np.all((s.obstacles[:, 4] >= 0.2) & (s.obstacles[:, 4] <= 0.3))
        speed = np.linalg.norm(s.obstacles[:, 2:4], axis=1)
        assert np.all(speed <= 1.0 + 1e-12)
        # velocities perpendicular to the nominal (start -> goal) path
        along = (s.goal[:2] - s.start[:2]) / np.linalg.norm(s.goal[:2] - s.start[:2])
        np.testing.assert_allclose(s.obstacles[:, 2:4] @ along, 0.0, atol=1e-12)


def test_seeds_are_deterministic_and_families_disjoint():
    assert sc.sample(7, "eval").to_dict() == sc.sample(7, "eval").to_dict()
    assert sc.sample(7, "eval").to_dict() != sc.sample(7, "train").to_dict()
    ranges = [range(b, b + SEED_SPAN) for b in SEED_BASE.values()]
    for a in ranges:
        for b in ranges:
            if a is not b:
                assert max(a.start, b.start) >= min(a.stop, b.stop)


def test_round_trip(tmp_path):
    cases = sc.suite("eval", 5) + [sc.Scenario("empty", np.zeros(6), np.array([1.0, 0, 0]))]
    path = sc.save(tmp_path / "c.json", cases)
    back = sc.load(path)
    assert [s.id for s in back] == [s.id for s in cases]
    for a, b in zip(cases, back):
        np.testing.assert_allclose(a.start, b.start)
        np.testing.assert_allclose(a.obstacles.reshape(-1, 5), b.obstacles)
        assert a.max_time_s == b.max_time_s


def _doc():
    return {"version": 1, "scenarios": [sc.sample(0, "eval").to_dict()]}


BAD = [
    ("not json", None, "not valid JSON"),
    ("missing field", lambda d: d["scenarios"][0]["goal"].pop("y"), "scenario 'eval-0000000', goal: missing field 'y'"),
    ("wrong type", lambda d: d["scenarios"][0]["start"].update(x="0.1"), "field 'x' must be a number"),
    ("NaN", lambda d: d["scenarios"][0]["obstacles"][1].update(vx=float("nan")), "obstacles[1]: field 'vx' must be finite"),
    ("negative radius", lambda d: d["scenarios"][0]["obstacles"][0].update(radius=-0.2), "field 'radius' must be positive"),
    ("unknown version", lambda d: d.update(version=7), "unknown version 7"),
    ("non-positive time", lambda d: d["scenarios"][0].update(max_time_s=0), "field 'max_time_s' must be positive"),
    ("missing id", lambda d: d["scenarios"][0].pop("id"), "scenario #0: field 'id'"),
    ("boolean number", lambda d: d["scenarios"][0]["goal"].update(theta=True), "field 'theta' must be a number"),
]


@pytest.mark.parametrize("what,edit,message", BAD, ids=[b[0] for b in BAD])
def test_malformed_files_are_refused_with_a_named_field(tmp_path, what, edit, message):
    path = tmp_path / "bad.json"
    if edit is None:
        path.write_text("{ this is not json")
    else:
        doc = _doc()
        edit(doc)
        path.write_text(json.dumps(doc))
    with pytest.raises(sc.ScenarioError) as err:
        sc.load(path)
    assert message in str(err.value)


def test_cli_refuses_without_traceback(tmp_path, capsys):
    from pierflow.cli import main
    bad = tmp_path / "bad.json"
    bad.write_text('{"version": 1, "scenarios": [{"id": "x"}]}')
    # the scenarios command writes; reading errors surface through load() in every command
    with pytest.raises(sc.ScenarioError):
        sc.load(bad)
    assert main(["scenarios", "--family", "eval", "--n", "3", "--out", str(tmp_path / "ok.json")]) == 0
    assert len(sc.load(tmp_path / "ok.json")) == 3
    assert main(["scenarios", "--n", "-1", "--out", str(tmp_path / "x.json")]) == 2
    assert "must be non-negative" in capsys.readouterr().err
