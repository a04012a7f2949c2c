"""The studies behind the record of trials (``python -m pierflow study NAME``), each run in quick mode."""
import json
import re

import pytest

from pierflow.cli import main
from pierflow.config import DATA_DIR
from pierflow.eval import studies

SHIPPED = DATA_DIR / "results" / "benchmark.json"


def _run(capsys, *argv) -> str:
    assert main(["study", *map(str, argv)]) == 0
    return capsys.readouterr().out


@pytest.fixture(scope="module")
def shipped():
    return json.loads(SHIPPED.read_text())


def _changed_copy(doc, tmp_path, controller="pierflow"):
    """The shipped file with the first success of ``controller`` turned into a timeout."""
    doc = json.loads(json.dumps(doc))
    first = next(e for e in doc["episodes"] if e["controller"] == controller and e["outcome"] == "success")
    first["outcome"] = "timeout"
    path = tmp_path / "changed.json"
    path.write_text(json.dumps(doc))
    return path, first["scenario"]


def test_the_help_lists_every_study_and_each_study_has_its_own_help(capsys):
    with pytest.raises(SystemExit):
        main(["study", "--help"])
    out = capsys.readouterr().out
    assert all(name in out for name in studies.STUDIES)
    for name in studies.STUDIES:
        with pytest.raises(SystemExit) as exc:
            main(["study", name, "--help"])
        assert exc.value.code == 0
        assert f"python -m pierflow study {name}" in capsys.readouterr().out


def test_an_unknown_study_is_refused(capsys):
    with pytest.raises(SystemExit):
        main(["study", "no-such-study"])
    assert "invalid choice" in capsys.readouterr().err


def test_same_episodes_sees_one_changed_episode(capsys, shipped, tmp_path):
    changed, _ = _changed_copy(shipped, tmp_path)
    out = _run(capsys, "same-episodes", SHIPPED, changed)
    n = {c: v["episodes"] for c, v in shipped["controllers"].items()}
    for c in shipped["controllers"]:
        same = n[c] - (c == "pierflow")
        assert f"{c}: {same} of {n[c]} the same" in out


def test_outcome_counts_and_transitions_agree_with_the_file(capsys, shipped, tmp_path):
    c = shipped["controllers"]["pierflow"]
    out = _run(capsys, "outcome-counts", f"pf={SHIPPED},{SHIPPED}", "--controller", "pierflow")
    lo, hi = (100 * x for x in c["success_ci95"])
    assert out.startswith(f"pf: {c['success']}/{c['collision']}/{c['timeout']} | ")
    assert f"| {2 * c['episodes']}: {100 * c['success_rate']:.2f} %" in out
    assert float(re.search(r"\[([\d.]+),", out).group(1)) > lo      # twice the cases: a narrower interval
    changed, _ = _changed_copy(shipped, tmp_path)
    rows = _run(capsys, "transitions", "--a", SHIPPED, "--b", changed, "--controller", "pierflow").splitlines()
    assert rows[1].split() == ["success", str(c["success"] - 1), "0", "1"]
    assert rows[2].split() == ["collision", "0", str(c["collision"]), "0"]
    assert rows[3].split() == ["timeout", "0", "0", str(c["timeout"])]


def test_episode_overlap_of_a_changed_copy(capsys, shipped, tmp_path):
    changed, case = _changed_copy(shipped, tmp_path)
    c = shipped["controllers"]["pierflow"]
    out = _run(capsys, "episode-overlap", changed, SHIPPED, "--controller", "pierflow")
    # A = the copy: its timeouts are the file's plus one case that B (the file) succeeds in
    assert out.startswith(f"A's timeouts {c['timeout'] + 1}: B times out in {c['timeout']}, succeeds in 1")
    assert f"both succeed in {c['success'] - 1}: A slower by 0.0 s" in out


def test_candidate_spread_and_int8_gap(capsys):
    out = _run(capsys, "candidate-spread")
    med, p95, mx = (float(x) for x in re.search(r"median ([\d.]+)\s+P95 ([\d.]+)\s+max ([\d.]+)", out).groups())
    assert "(200 observations)" in out and 0 < med <= p95 <= mx
    out = _run(capsys, "int8-gap", "--limit", "50")
    assert "(50 observations)" in out
    with pytest.raises(SystemExit):
        main(["study", "int8-gap", "--limit", "0"])
    assert "--limit must be a whole number of at least 1, got '0'" in capsys.readouterr().err
    mean, p99, mx = (float(x) for x in re.search(r"mean ([\d.]+)\s+P99 ([\d.]+)\s+max ([\d.]+)", out).groups())
    assert 0 < mean <= mx and p99 <= mx < 0.25          # the tolerance of tests/test_export.py


def test_replays_of_the_shipped_float32_row_repeat(capsys):
    out = _run(capsys, "collisions-replay", SHIPPED, "--controller", "pierflow-fp32").splitlines()
    assert len(out) == 3 and all(line.split()[1:3] == ["collision", "True"] for line in out[1:])
    assert all(line.split()[-1] == "True" for line in out[1:])     # three obstacles, K = 3: all seen
    out = _run(capsys, "timeouts-replay", SHIPPED, "--controller", "pierflow-fp32")
    assert out.startswith("2 timeouts replayed (2 repeat)")


def test_selector_commands(capsys):
    out = _run(capsys, "selector-commands", "--E", "2,20").splitlines()
    assert [line.split()[:2] for line in out] == [["E", "2"], ["E", "20"]]
    for line in out:
        assert "(executes 2)" in line
        s, c, t = (int(re.search(rf"{k} (\d+)", line).group(1)) for k in ("success", "collision", "timeout"))
        assert s + c + t == 3


def test_timing_studies(capsys):
    out = _run(capsys, "step-timing", "bc", "--threads", "1")
    assert float(re.search(r"step median ([\d.]+) ms", out).group(1)) > 0 and "(3 steps)" in out
    out = _run(capsys, "closed-loop-timing", "pierflow", "--cases", "2", "--threads", "1")
    assert out.startswith("pierflow: ") and "for 2 val cases" in out
