"""``python -m pierflow reproduce``: the whole paper from nothing, skipping what is already built.

The pipeline (Sec. V): collect expert demonstrations with the MPC (``pierflow.collect``) ->
train PIER-Flow, its action-only twin, BC-MLP and DDPM on them (``pierflow.train``) ->
benchmark the six controllers on the evaluation cases (``pierflow.bench``, Table II) ->
the ablations (``pierflow.ablate``, Fig. 5, Table IV) -> a report with the tables and figures.

Content addressing.  Each step's output lives in ``results/reproduce/<step>-<hash>/`` where
``hash`` digests the step's configuration *and the hashes of the steps it consumes*; the
folder is complete once its ``step.json`` exists (written last, atomically).  A rerun skips
complete steps, resumes interrupted ones (collection and training resume from their partial
files), and a changed setting rebuilds only what depends on it.  Nothing under ``data/`` is
read or written: the run is independent of the shipped artifacts.

Profiles.  ``quick`` (the default of ``make reproduce``) is a small but real run of the same
code, end to end in minutes on a laptop CPU; ``full`` is the paper's scale (2000 expert
rollouts, 2000 evaluation episodes).  ``--set key=value`` overrides one setting of a profile.
"""
from __future__ import annotations

import argparse
import hashlib
import json
import time
from pathlib import Path

from .config import RESULTS_DIR
from .errors import PierflowError
from .io import atomic_write_json, atomic_write_text

PIPELINE_VERSION = 1
MODELS = ("pierflow", "pierflow-action-only", "bc", "ddpm")
CONTROLLERS = ("mpc", "cbf", "bc", "ddpm", "ddim", "pierflow")

PROFILES = {
    "quick": {"rollouts": 30, "collect_seed": 0, "epochs": 3, "batch_size": 256, "lr": 3e-4, "train_seed": 0,
              "controllers": list(CONTROLLERS), "episodes": 20, "eval_seed": 0, "latency_queries": 20,
              "ablate_episodes": 20, "steps": [1, 5, 10, 15, 20], "candidates": [1, 2, 4, 8], "workers": 2},
    # the reference recipe in one run (the shipped checkpoints: 53 epochs in three warm-restarted runs, data/README.md)
    "full": {"rollouts": 2000, "collect_seed": 0, "epochs": 50, "batch_size": 512, "lr": 1e-3, "train_seed": 0,
             "controllers": list(CONTROLLERS), "episodes": 2000, "eval_seed": 0, "latency_queries": 200,
             "ablate_episodes": 2000, "steps": [1, 5, 10, 15, 20], "candidates": [1, 2, 4, 8], "workers": 2},
}


class ReproduceError(PierflowError):
    """Bad reproduce arguments."""


def digest(obj) -> str:
    """A short, stable hash of a JSON-able configuration."""
    return hashlib.sha256(json.dumps(obj, sort_keys=True).encode()).hexdigest()[:12]


class Step:
    """One content-addressed step: ``root/<name>-<hash>/`` with ``step.json`` once complete."""

    def __init__(self, root: Path, name: str, config: dict):
        self.name = name
        self.config = dict(config, pipeline_version=PIPELINE_VERSION)
        self.hash = digest({"step": name, **self.config})
        self.dir = Path(root) / f"{name}-{self.hash}"
        self.marker = self.dir / "step.json"

    @property
    def done(self) -> bool:
        return self.marker.exists()

    def finish(self, outputs: dict, wall_s: float) -> dict:
        rec = {"step": self.name, "hash": self.hash, "config": self.config, "outputs": outputs,
               "wall_s": round(wall_s, 2), "finished": time.strftime("%Y-%m-%d %H:%M:%S")}
        atomic_write_json(self.marker, rec)
        return rec

    def record(self) -> dict:
        return json.loads(self.marker.read_text())


def _run_step(step: Step, work, log) -> dict:
    """Run ``work(step) -> outputs`` unless the step is complete; returns its record."""
    if step.done:
        rec = step.record()
        log(f"[{step.name}] up to date ({step.dir}, built in {rec['wall_s']:.0f} s): skipped")
        return rec
    step.dir.mkdir(parents=True, exist_ok=True)
    log(f"[{step.name}] building {step.dir} ...")
    t0 = time.perf_counter()
    outputs = work(step)
    rec = step.finish(outputs, time.perf_counter() - t0)
    log(f"[{step.name}] done in {rec['wall_s']:.1f} s")
    return rec


def run(profile: str = "quick", root=None, overrides: dict | None = None, only=None, log=print) -> dict:
    """The pipeline; returns ``{step name: record}`` (each with config, outputs, wall time).

    ``only="train"`` stops after the training steps (the report then lists what was built).
    """
    if profile not in PROFILES:
        raise ReproduceError(f"unknown profile {profile!r}; choose from {', '.join(PROFILES)}")
    cfg = dict(PROFILES[profile])
    for k, v in (overrides or {}).items():
        if k not in cfg:
            raise ReproduceError(f"--set {k}: unknown setting; the profile has {', '.join(cfg)}")
        cfg[k] = v
    root = Path(root) if root else RESULTS_DIR / "reproduce"
    root.mkdir(parents=True, exist_ok=True)
    t_all = time.perf_counter()
    records: dict = {}

    # 1. expert demonstrations ---------------------------------------------------------
    collect_step = Step(root, "collect", {"rollouts": cfg["rollouts"], "seed": cfg["collect_seed"],
                                          "solver": "fatrop"})

    def do_collect(step):
        from .collect import collect
        out = step.dir / "dataset.npz"
        ds = collect(cfg["rollouts"], out, workers=cfg["workers"], seed=cfg["collect_seed"], solver="fatrop",
                     command=f"pierflow reproduce --profile {profile}")
        return {"dataset": str(out), "samples": int(len(ds.obs)), "episodes": int(len(ds.episode_ends)),
                "rejected": ds.meta.get("rejected") if isinstance(ds.meta, dict) else None}

    records["collect"] = _run_step(collect_step, do_collect, log)
    dataset = records["collect"]["outputs"]["dataset"]

    # 2. the four trained models -------------------------------------------------------
    checkpoints = {}
    for kind in MODELS:
        step = Step(root, f"train-{kind}", {"kind": kind, "data": collect_step.hash, "epochs": cfg["epochs"],
                                            "batch_size": cfg["batch_size"], "lr": cfg["lr"],
                                            "seed": cfg["train_seed"]})

        def do_train(step, kind=kind):
            from .train import resume_paths, train
            out = step.dir / kind
            summary = train(kind, dataset, out, epochs=cfg["epochs"], batch_size=cfg["batch_size"], lr=cfg["lr"],
                            seed=cfg["train_seed"], resume=resume_paths(out)[1].exists(),
                            command=f"pierflow reproduce --profile {profile}", log=log)
            return {"checkpoint": str(out), "best_val": summary.get("best_val"),
                    "final_val": summary.get("final_val"), "epochs": summary.get("epochs"),
                    "wall_s": summary.get("wall_s"), "seconds_per_epoch": summary.get("seconds_per_epoch")}

        records[step.name] = _run_step(step, do_train, log)
        checkpoints[kind] = (records[step.name]["outputs"]["checkpoint"], step.hash)
    if only == "train":
        return _report(root, profile, cfg, records, time.perf_counter() - t_all, log)

    # 3. Table II ----------------------------------------------------------------------
    ck_of = {"pierflow": "pierflow", "bc": "bc", "ddpm": "ddpm", "ddim": "ddpm"}
    names = list(cfg["controllers"])
    bad = [n for n in names if n not in CONTROLLERS]
    if bad:
        raise ReproduceError(f"controllers {bad} are not part of Table II ({', '.join(CONTROLLERS)})")
    bench_step = Step(root, "bench", {"controllers": names, "episodes": cfg["episodes"],
                                      "seed": cfg["eval_seed"], "latency_queries": cfg["latency_queries"],
                                      "workers": cfg["workers"],
                                      "models": {c: checkpoints[m][1] for c, m in ck_of.items() if c in names}})

    def do_bench(step):
        from . import bench
        scen, source = bench.evaluation_suite(cfg["episodes"], cfg["eval_seed"])
        kwargs = {c: {"checkpoint": checkpoints[m][0]} for c, m in ck_of.items()}
        doc = bench.run(names, scen, source, workers=cfg["workers"],
                        latency_queries=cfg["latency_queries"], controller_kwargs=kwargs, log=log)
        paths = {"results": step.dir / "benchmark.json", "table": step.dir / "benchmark.md",
                 "figure": step.dir / "success_vs_latency.png"}
        bench.write_outputs(bench.check_results(doc), paths["results"], paths["table"], paths["figure"], log=log)
        return {k: str(v) for k, v in paths.items()}

    records["bench"] = _run_step(bench_step, do_bench, log)

    # 4. ablations ---------------------------------------------------------------------
    abl_step = Step(root, "ablate", {"episodes": cfg["ablate_episodes"], "seed": cfg["eval_seed"],
                                     "steps": list(cfg["steps"]), "candidates": list(cfg["candidates"]),
                                     "latency_queries": cfg["latency_queries"],
                                     "models": {m: checkpoints[m][1] for m in ("pierflow", "pierflow-action-only")}})

    def do_ablate(step):
        from . import ablate, bench
        scen, source = bench.evaluation_suite(cfg["ablate_episodes"], cfg["eval_seed"])
        doc = ablate.run(scen, source, steps=cfg["steps"], candidates=cfg["candidates"],
                         checkpoints={m: checkpoints[m][0] for m in ("pierflow", "pierflow-action-only")},
                         latency_queries=cfg["latency_queries"], log=log)
        paths = {"results": step.dir / "ablations.json", "table": step.dir / "ablations.md",
                 "figure": step.dir / "ablations.png"}
        ablate.write_outputs(doc, paths["results"], paths["table"], paths["figure"], log=log)
        return {k: str(v) for k, v in paths.items()}

    records["ablate"] = _run_step(abl_step, do_ablate, log)
    return _report(root, profile, cfg, records, time.perf_counter() - t_all, log)


def _report(root: Path, profile: str, cfg: dict, records: dict, wall: float, log) -> dict:
    """``results/reproduce/<profile>.md`` and ``.json``: what was built where, tables, figures."""
    lines = [f"# pierflow reproduce --profile {profile}", "",
             f"Settings: `{json.dumps(cfg, sort_keys=True)}`", "",
             f"This run: {wall:.1f} s (steps skipped when already built).", "",
             "| Step | Folder | Built in (s) |", "|---|---|---|"]
    for name, rec in records.items():
        lines.append(f"| {name} | `{Path(root, name + '-' + rec['hash']).relative_to(root.parent)}` | "
                     f"{rec['wall_s']:.1f} |")
    for name in ("bench", "ablate"):
        if name in records:
            table = Path(records[name]["outputs"]["table"])
            fig = Path(records[name]["outputs"]["figure"])
            lines += ["", f"## {name}", "", table.read_text(), "",
                      f"![{name}]({fig.relative_to(root) if fig.is_relative_to(root) else fig})"]
    # the latest run of each profile, next to the step folders
    atomic_write_text(root / f"{profile}.md", "\n".join(lines) + "\n")
    atomic_write_json(root / f"{profile}.json", {"profile": profile, "settings": cfg, "wall_s": round(wall, 2),
                                                 "steps": records})
    log(f"reproduce ({profile}) finished in {wall:.1f} s; report: {root / (profile + '.md')}")
    return records


def _parse_set(items) -> dict:
    out = {}
    for item in items or []:
        if "=" not in item:
            raise ReproduceError(f"--set {item!r}: write KEY=VALUE")
        k, v = item.split("=", 1)
        try:
            out[k] = json.loads(v)
        except json.JSONDecodeError:
            out[k] = v
    return out


def add_cli(sub) -> None:
    p = sub.add_parser("reproduce", help="collect -> train -> bench -> ablate -> report, skipping what is built",
                       formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("--profile", choices=tuple(PROFILES), default="quick")
    p.add_argument("--root", default=None, help="where the step folders go (default results/reproduce)")
    p.add_argument("--set", action="append", metavar="KEY=VALUE",
                   help="override one profile setting, e.g. --set episodes=100 (repeatable)")
    p.set_defaults(func=_cli)


def _cli(args) -> int:
    t0 = time.perf_counter()
    run(args.profile, root=args.root, overrides=_parse_set(args.set))
    print(f"total wall time {time.perf_counter() - t0:.1f} s")
    return 0
