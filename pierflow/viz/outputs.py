"""The files that go with a results JSON: its markdown tables and figures.

The parts that compute (``pierflow.eval``, ``pierflow.deploy``) return data and write their JSON;
they never draw.  What is drawn from that data lives here, and is called by the command line
(``after_command``, run by ``pierflow.cli`` once a command has written its JSON), by
``pierflow.reproduce`` (``write_benchmark``, ``write_ablations``, ``write_deploy_table``: the
writers of those parts, plus the markdown and the figures) and by the chapters.
"""
from __future__ import annotations

import json
import re
from pathlib import Path
from types import SimpleNamespace

import numpy as np

from ..io import atomic_write_text
from . import eval as viz_eval

README_BEGIN = "<!-- table2:begin (python -m pierflow readme-table --update README.md) -->"
README_END = "<!-- table2:end -->"


def _write_md(text: str, md, log) -> None:
    if md:
        atomic_write_text(md, text)
        log(f"wrote the markdown table(s) to {md}")


def _write_figure(fig_fn, doc, figure, log) -> None:
    if figure:
        viz_eval.save_figure(fig_fn(doc), figure)
        log(f"wrote the figure to {figure}")


def write_benchmark(doc, out=None, md=None, figure=None, log=print) -> None:
    """``bench.write_outputs`` (the JSON), then Table II as markdown and the success-vs-latency figure."""
    from ..eval import bench
    bench.write_outputs(doc, out, log=log)
    _write_md(viz_eval.markdown_table(doc), md, log)
    _write_figure(viz_eval.figure_benchmark, doc, figure, log)


def write_ablations(doc, out, md=None, figure=None, log=print) -> None:
    """``ablate.write_outputs`` (the JSON), then the ablation tables and figure."""
    from ..eval import ablate
    ablate.write_outputs(doc, out, log=log)
    _write_md(viz_eval.ablation_markdown(doc), md, log)
    _write_figure(viz_eval.figure_ablations, doc, figure, log)


def write_deploy_table(result: dict, out, latency: str, seed: int, html=None, log=print) -> list[Path]:
    """``deploy.table.write_table`` (JSON, markdown, scene), then the latency CDF and the trajectories."""
    from ..deploy.table import write_table
    from .deploy import save_table_figures
    written = write_table(result, out, latency, seed, html=html, log=log)
    figures = save_table_figures(result["runs"], Path(out).parent)
    for p in figures:
        log(f"wrote {p}")
    return written + figures


def runs_from_table(doc: dict) -> dict:
    """The runs of a ``deploy --all`` table JSON as the records the deployment figures draw.

    The trajectory is the JSON's per-tick trace (``[t, x, y, theta]``); the obstacles are the
    scenario's, moved to each instant (they move at constant velocity).
    """
    from ..deploy.scenarios import scenario
    runs = {}
    for r in doc["runs"]:
        traj = np.array([[s["t"], *s["pose"]] for s in r["trace"]], dtype=float)
        sc = scenario(r["scenario"])
        obst = np.stack([sc.obstacles_at(t) for t in traj[:, 0]]) if len(sc.obstacles) else np.zeros((len(traj), 0, 5))
        runs[(r["scenario"], r["controller"])] = SimpleNamespace(
            trajectory=traj, obstacles=obst, outcome=r["outcome"], time_s=r["time_s"],
            latency_ms=list(r.get("latency_samples_ms", [])))
    return runs


def _read(path) -> dict:
    return json.loads(Path(path).read_text())


def after_command(args, log=print) -> None:
    """What a command's ``--md`` / ``--figure`` ask for, drawn from the JSON it has just written."""
    command = getattr(args, "command", None)
    md, figure = getattr(args, "md", None), getattr(args, "figure", None)
    if command in ("bench", "bench-merge") and (md or figure):
        doc = _read(args.out)
        _write_md(viz_eval.markdown_table(doc), md, log)
        _write_figure(viz_eval.figure_benchmark, doc, figure, log)
    elif command == "ablate" and (md or figure):
        doc = _read(args.out)
        _write_md(viz_eval.ablation_markdown(doc), md, log)
        _write_figure(viz_eval.figure_ablations, doc, figure, log)
    elif command == "calibrate" and figure:
        _write_figure(viz_eval.figure_calibration, _read(args.out), figure, log)
    elif command == "deploy" and getattr(args, "all", False):
        from .deploy import save_table_figures
        for p in save_table_figures(runs_from_table(_read(args.out)), Path(args.out).parent):
            log(f"wrote {p}")


# ----------------------------------------------------------------------------------------
# the README's Table II, made from a benchmark JSON
# ----------------------------------------------------------------------------------------
def readme_table(doc) -> str:
    """Table II in one table, ours beside the paper's: success [95 % CI], collisions, timeouts,
    clearance and mean decision latency, with the file's scenarios, protocol and machine."""
    sc, m, proto = doc["scenarios"], doc.get("machine", {}), doc.get("protocol", {})
    lines = [f"{sc['count']} cases ({sc['source']}), protocol `{proto.get('name', '?')}` "
             f"({proto.get('max_time_s', '?')} s limit); ours on {m.get('cpu', '?')}, {m.get('cores', '?')} cores, "
             "one thread a decision; the paper's on an RTX 3090. Each cell: ours / the paper's.", "",
             "| method | success % [95 % CI] | collision % | timeout % | min clearance (m) | mean latency (ms) |",
             "|---|---|---|---|---|---|"]
    for name in viz_eval.ordered(doc["controllers"]):
        c = doc["controllers"][name]
        p = viz_eval.PAPER_TABLE2.get(name)
        lo, hi = c.get("success_ci95", (None, None))
        ci = f" [{100 * lo:.2f}, {100 * hi:.2f}]" if lo is not None else ""
        lat = viz_eval._ms(c.get("latency_ms"), "mean")
        clear = "-" if c.get("min_clearance_m") is None else f"{c['min_clearance_m']:.3f}"
        ours = (f"{100 * c['success_rate']:.2f}{ci}", f"{100 * c['collision_rate']:.2f}",
                f"{100 * c['timeout_rate']:.2f}", clear, lat)
        theirs = ("", "", "", "", "") if p is None else \
            (f" / {p[0]:.2f}", f" / {p[1]:.2f}", f" / {p[2]:.2f}", f" / {p[3]:.3f}", f" / {p[4]:.2f}")
        lines.append(f"| {viz_eval.label(name)} | " + " | ".join(a + b for a, b in zip(ours, theirs)) + " |")
    return "\n".join(lines) + "\n"


def update_readme(readme, doc) -> bool:
    """Replace the Table II block of ``readme`` (between its markers) with ``readme_table(doc)``;
    whether the file changed."""
    path = Path(readme)
    text = path.read_text()
    pattern = re.compile(re.escape(README_BEGIN) + r"\n.*?" + re.escape(README_END), re.S)
    if not pattern.search(text):
        raise ValueError(f"{readme} has no Table II block ({README_BEGIN} ... {README_END})")
    new = pattern.sub(lambda _: f"{README_BEGIN}\n{readme_table(doc)}{README_END}", text)
    if new != text:
        atomic_write_text(path, new)
    return new != text


def readme_block(readme) -> str:
    """The Table II block of ``readme`` as it stands (the text between its markers)."""
    text = Path(readme).read_text()
    start = text.index(README_BEGIN) + len(README_BEGIN) + 1
    return text[start:text.index(README_END)]


def add_cli(sub) -> None:
    from ..config import DATA_DIR
    p = sub.add_parser("readme-table", help="print Table II against the paper's, from a benchmark JSON")
    p.add_argument("--results", default=str(DATA_DIR / "results" / "benchmark.json"),
                   help="the benchmark JSON (default: the shipped Table II)")
    p.add_argument("--update", metavar="README", help="rewrite the Table II block of this file instead")
    p.set_defaults(func=_cli)


def _cli(args) -> int:
    doc = _read(args.results)
    if args.update:
        changed = update_readme(args.update, doc)
        print(f"{'rewrote' if changed else 'unchanged:'} the Table II block of {args.update} from {args.results}")
    else:
        print(readme_table(doc), end="")
    return 0
