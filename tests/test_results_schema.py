"""book/results_schema.md against ``pierflow.eval.results``: every table of the page is one schema
class, field for field, type for type, required or not; the page's example passes
``check_results``; a document missing any required field, or holding one of the wrong type, is
refused with one line naming it; every field the code writes is in the schema."""
import copy
import json
import re
from pathlib import Path

import pytest

from pierflow import cli
from pierflow.eval import bench, results

ROOT = Path(__file__).resolve().parents[1]
PAGE = (ROOT / "book" / "results_schema.md").read_text()
SCHEMAS = {s.__name__: s for s in (results.Results, results.ScenariosBlock, results.ControllerSummary,
                                   results.EpisodeRow, results.FilterRecord, results.FilterSummary)}


def _tables() -> dict:
    """``{class name: {field: (type words, required)}}`` from the page's marked tables."""
    out = {}
    for name, body in re.findall(r"<!-- schema: (\w+) -->\n(.*?)(?=\n\n|\Z)", PAGE, re.S):
        rows = re.findall(r"^\| `(\w+)` \| ([^|]+) \| (yes|no) \|", body, re.M)
        out[name] = {f: (t.strip(), req == "yes") for f, t, req in rows}
    return out


def _example() -> dict:
    m = re.search(r"<!-- example: results -->\s*```json\n(.*?)```", PAGE, re.S)
    assert m, "book/results_schema.md has no example"
    return json.loads(m.group(1))


def test_every_table_on_the_page_is_a_schema_class_field_for_field():
    tables = _tables()
    assert set(tables) == set(SCHEMAS)
    for name, table in tables.items():
        code = {k: (results.describe(h), req) for k, (h, req) in results.fields(SCHEMAS[name]).items()}
        assert table == code, (name, set(table.items()) ^ set(code.items()))


def test_the_example_passes_and_every_required_field_is_checked():
    doc = _example()
    assert results.check_results(doc) is doc
    ctrl = next(iter(doc["controllers"]))
    places = {"Results": lambda d: d, "ScenariosBlock": lambda d: d["scenarios"],
              "ControllerSummary": lambda d: d["controllers"][ctrl], "EpisodeRow": lambda d: d["episodes"][1],
              "FilterRecord": lambda d: d["episodes"][1]["filter"],
              "FilterSummary": lambda d: d["controllers"][ctrl]["filter"]}
    checked = 0
    for name, table in _tables().items():
        for field, (_, required) in table.items():
            bad = copy.deepcopy(doc)
            if required:
                del places[name](bad)[field]
                message = f"lacks '{field}'" if field != "version" else "not a version-1"
            elif field in places[name](bad):
                places[name](bad)[field] = "text" if results.describe(results.fields(SCHEMAS[name])[field][0]) \
                    != "string" else 7
                message = f"'{field}' = .*, not "
            else:
                continue
            with pytest.raises(bench.BenchError, match=message):
                results.check_results(bad)
            checked += required
    assert checked == sum(req for table in _tables().values() for _, req in table.values()) == 35


@pytest.mark.parametrize("spoil, message", [
    (lambda d: d["episodes"][0].update(outcome="crash"), "outcome 'crash'"),
    (lambda d: d["episodes"][0].update(time_s="4.45"), "'time_s' = '4.45', not number"),
    (lambda d: d["episodes"][0].update(frozen=0), "'frozen' = 0, not true or false"),
    (lambda d: d["controllers"]["pierflow-shielded"].update(success=2), "counts 2 success episodes, its rows hold 1"),
    (lambda d: d["episodes"].pop(), "has 1 episode rows"),
    (lambda d: d["episodes"][1].update(scenario="eval-0000000"), "repeated scenarios"),
])
def test_a_document_that_disagrees_with_itself_is_refused(spoil, message):
    doc = _example()
    spoil(doc)
    with pytest.raises(bench.BenchError, match=message):
        results.check_results(doc)


def test_a_bad_file_is_one_line_naming_the_field(tmp_path, capsys):
    doc = _example()
    del doc["controllers"]["pierflow-shielded"]["timeout_rate"]
    path = tmp_path / "r.json"
    path.write_text(json.dumps(doc))
    assert cli.main(["bench-merge", str(path), "--out", str(tmp_path / "m.json")]) == 2
    err = capsys.readouterr().err.strip()
    assert "controller 'pierflow-shielded' lacks 'timeout_rate'" in err and "Traceback" not in err
    assert len(err.splitlines()) == 1 and not (tmp_path / "m.json").exists()


def test_every_field_the_code_writes_is_in_the_schema():
    shipped = [json.loads((ROOT / "data" / "results" / f).read_text())
               for f in ("benchmark.json", "benchmark-lenient-15s.json")]
    scen, source = bench.evaluation_suite(6, seed=3)
    parts = [bench.run(["goal"], *bench.shard(scen, source, f"{i}/3"), latency_queries=0, progress=False, log=None)
             for i in range(2)]
    docs = shipped + parts + [bench.merge(parts, partial=True)]
    known = {n: set(results.fields(s)) for n, s in SCHEMAS.items()}
    for doc in docs:
        results.check_results(doc)
        assert set(doc) <= known["Results"]
        assert set(doc["scenarios"]) <= known["ScenariosBlock"], set(doc["scenarios"]) - known["ScenariosBlock"]
        for c in doc["controllers"].values():
            assert set(c) <= known["ControllerSummary"], set(c) - known["ControllerSummary"]
            assert set(c.get("filter", {})) <= known["FilterSummary"]
        for r in doc["episodes"]:
            assert set(r) <= known["EpisodeRow"] and set(r.get("filter", {})) <= known["FilterRecord"]
    assert {"shards", "shards_run"} <= set(docs[-1]["controllers"]["goal"])
