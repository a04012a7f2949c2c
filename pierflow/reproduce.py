"""``python -m pierflow reproduce``: the whole paper from nothing, skipping what is already built.

The pipeline (Sec. V): collect expert demonstrations with the MPC (``pierflow.expert.collect``) ->
train PIER-Flow, its action-only twin, BC-MLP and DDPM on them (``pierflow.policies.train``) ->
benchmark the six controllers on the evaluation cases (``pierflow.eval.bench``, Table II) ->
the ablations (``pierflow.eval.ablate``, Fig. 5, Table IV) -> a report with the tables and figures.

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

from .config import CHECKPOINT_DIR, RESULTS_DIR
from .errors import PierflowError
from .io import atomic_write_json, atomic_write_text, read_json
from .registry import PAPER_CONTROLLERS

PIPELINE_VERSION = 2
MODELS = ("pierflow", "pierflow-action-only", "bc", "ddpm")
CONTROLLERS = PAPER_CONTROLLERS
CHECKPOINT_OF = {"pierflow": "pierflow", "bc": "bc", "ddpm": "ddpm", "ddim": "ddpm"}
DEFAULT_PROFILE = "reference"

PROFILES = {
    # the default of `make reproduce`: the shipped reference checkpoints on held-out evaluation cases
    "reference": {"shipped": True, "controllers": list(CONTROLLERS), "episodes": 300, "eval_seed": 0,
                  "latency_queries": 200, "workers": 2, "protocol": "paper"},
    # a demonstration of the pipeline on tiny data: its models are barely trained, not a result
    "quick": {"rollouts": 30, "collect_seed": 0, "epochs": 3, "batch_size": 256, "lr": 3e-4, "train_seed": 0,
              "controllers": list(CONTROLLERS), "episodes": 20, "eval_seed": 0, "latency_queries": 20,
              "ablate_episodes": 20, "steps": [1, 5, 10, 15, 20], "candidates": [1, 2, 4, 8], "workers": 2,
              "protocol": "paper"},
    # the reference recipe in one run (the shipped checkpoints: 53 epochs in three warm-restarted runs, data/README.md)
    "full": {"rollouts": 2000, "collect_seed": 0, "epochs": 50, "batch_size": 512, "lr": 1e-3, "train_seed": 0,
             "controllers": list(CONTROLLERS), "episodes": 2000, "eval_seed": 0, "latency_queries": 200,
             "ablate_episodes": 2000, "steps": [1, 5, 10, 15, 20], "candidates": [1, 2, 4, 8], "workers": 2,
             "protocol": "paper"},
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
        return read_json(self.marker, "reproduce step record", ReproduceError)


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


def _settings(profile: str, overrides: dict | None) -> dict:
    if profile not in PROFILES:
        raise ReproduceError(f"unknown profile {profile!r}; choose from {', '.join(PROFILES)}")
    cfg = dict(PROFILES[profile])
    for k, v in (overrides or {}).items():
        if k not in cfg:
            raise ReproduceError(f"--set {k}: unknown setting; the profile has {', '.join(cfg)}")
        cfg[k] = v
    bad = [n for n in cfg["controllers"] if n not in CONTROLLERS]
    if bad:
        raise ReproduceError(f"controllers {bad} are not part of Table II ({', '.join(CONTROLLERS)})")
    return cfg


def _collect(root, cfg, profile, log) -> tuple[dict, Step]:
    step = Step(root, "collect", {"rollouts": cfg["rollouts"], "seed": cfg["collect_seed"], "solver": "fatrop",
                                  "protocol": cfg["protocol"]})

    def work(step):
        from .expert.collect import collect
        out = step.dir / "dataset.npz"
        ds = collect(cfg["rollouts"], out, workers=cfg["workers"], seed=cfg["collect_seed"], solver="fatrop",
                     command=f"pierflow reproduce --profile {profile}", protocol=cfg["protocol"])
        return {"dataset": str(out), "samples": int(len(ds.obs)), "episodes": int(len(ds.episode_ends)),
                "rejected": ds.meta.get("rejected") if isinstance(ds.meta, dict) else None}

    return _run_step(step, work, log), step


def _train(root, cfg, profile, dataset: str, data_step: Step, log) -> tuple[dict, dict]:
    """The four trained models; returns their records and ``{kind: (checkpoint, step hash)}``."""
    records, checkpoints = {}, {}
    for kind in MODELS:
        step = Step(root, f"train-{kind}", {"kind": kind, "data": data_step.hash, "epochs": cfg["epochs"],
                                            "batch_size": cfg["batch_size"], "lr": cfg["lr"],
                                            "seed": cfg["train_seed"]})

        def work(step, kind=kind):
            from .policies.train import resume_paths, train
            out = step.dir / kind
            summary = train(kind, dataset, out, epochs=cfg["epochs"], batch_size=cfg["batch_size"], lr=cfg["lr"],
                            seed=cfg["train_seed"], resume=resume_paths(out)[1].exists(),
                            command=f"pierflow reproduce --profile {profile}", log=log)
            return {"checkpoint": str(out), "best_val": summary.get("best_val"),
                    "final_val": summary.get("final_val"), "epochs": summary.get("epochs"),
                    "wall_s": summary.get("wall_s"), "seconds_per_epoch": summary.get("seconds_per_epoch")}

        records[step.name] = _run_step(step, work, log)
        checkpoints[kind] = (records[step.name]["outputs"]["checkpoint"], step.hash)
    return records, checkpoints


def _bench(root, cfg, checkpoints: dict | None, log) -> dict:
    """Table II on the profile's evaluation cases; ``checkpoints`` ``None``: the shipped weights."""
    names = list(cfg["controllers"])
    models = ({c: checkpoints[m][1] for c, m in CHECKPOINT_OF.items() if c in names} if checkpoints
              else {c: _shipped_hash(m) for c, m in CHECKPOINT_OF.items() if c in names})
    step = Step(root, "bench", {"controllers": names, "episodes": cfg["episodes"], "seed": cfg["eval_seed"],
                                "latency_queries": cfg["latency_queries"], "workers": cfg["workers"],
                                "protocol": cfg["protocol"], "models": models})

    def work(step):
        from .eval import bench
        scen, source = bench.evaluation_suite(cfg["episodes"], cfg["eval_seed"])
        kwargs = ({c: {"checkpoint": checkpoints[m][0]} for c, m in CHECKPOINT_OF.items()} if checkpoints else {})
        doc = bench.run(names, scen, source, workers=cfg["workers"], latency_queries=cfg["latency_queries"],
                        controller_kwargs=kwargs, log=log, protocol=cfg["protocol"])
        paths = {"results": step.dir / "benchmark.json", "table": step.dir / "benchmark.md",
                 "figure": step.dir / "success_vs_latency.png"}
        bench.write_outputs(bench.check_results(doc), paths["results"], paths["table"], paths["figure"], log=log)
        return {k: str(v) for k, v in paths.items()}

    return _run_step(step, work, log)


def _ablate(root, cfg, checkpoints: dict, log) -> dict:
    twins = ("pierflow", "pierflow-action-only")
    step = Step(root, "ablate", {"episodes": cfg["ablate_episodes"], "seed": cfg["eval_seed"],
                                 "steps": list(cfg["steps"]), "candidates": list(cfg["candidates"]),
                                 "latency_queries": cfg["latency_queries"], "protocol": cfg["protocol"],
                                 "models": {m: checkpoints[m][1] for m in twins}})

    def work(step):
        from .eval import ablate, bench
        scen, source = bench.evaluation_suite(cfg["ablate_episodes"], cfg["eval_seed"])
        doc = ablate.run(scen, source, steps=cfg["steps"], candidates=cfg["candidates"],
                         checkpoints={m: checkpoints[m][0] for m in twins},
                         latency_queries=cfg["latency_queries"], log=log, protocol=cfg["protocol"])
        paths = {"results": step.dir / "ablations.json", "table": step.dir / "ablations.md",
                 "figure": step.dir / "ablations.png"}
        ablate.write_outputs(doc, paths["results"], paths["table"], paths["figure"], log=log)
        return {k: str(v) for k, v in paths.items()}

    return _run_step(step, work, log)


def _shipped_hash(model: str) -> str | None:
    """The SHA-256 (12 hex) of a shipped checkpoint, so the reference run follows the weights."""
    from .policies.networks import read_checkpoint_config
    try:
        return read_checkpoint_config(CHECKPOINT_DIR / model)["sha256"][:12]
    except PierflowError:
        return None


def run(profile: str = DEFAULT_PROFILE, root=None, overrides: dict | None = None, only=None, log=print) -> dict:
    """The pipeline of ``profile``; returns ``{step name: record}`` (config, outputs, wall time).

    ``reference``: Table II of the shipped checkpoints on held-out cases (no training).
    ``quick`` / ``full``: collect -> train -> bench -> ablate from nothing.  ``only="train"``
    stops after the training steps.
    """
    cfg = _settings(profile, overrides)
    root = Path(root) if root else RESULTS_DIR / "reproduce"
    root.mkdir(parents=True, exist_ok=True)
    t_all = time.perf_counter()
    if cfg.get("shipped"):
        records = {"bench": _bench(root, cfg, None, log)}
        return _report(root, profile, cfg, records, time.perf_counter() - t_all, log)
    records: dict = {}
    records["collect"], data_step = _collect(root, cfg, profile, log)
    trained, checkpoints = _train(root, cfg, profile, records["collect"]["outputs"]["dataset"], data_step, log)
    records.update(trained)
    if only != "train":
        records["bench"] = _bench(root, cfg, checkpoints, log)
        records["ablate"] = _ablate(root, cfg, checkpoints, log)
    return _report(root, profile, cfg, records, time.perf_counter() - t_all, log)


DEMO_BANNER = ("**A demonstration of the pipeline, not a result**: profile `quick` trains on a few dozen "
               "expert rollouts for a few epochs, so its learned rows show untrained models. The reproduced "
               "results are `make reproduce` (the shipped checkpoints) and `make reproduce-full`.")


def summary_lines(doc, profile: str) -> list[str]:
    """Our Table II rows against the paper's, one line per controller (printed at the end)."""
    from .viz.eval import PAPER_TABLE2, label, ordered
    proto = doc.get("protocol", {})
    out = [f"Table II, {doc['scenarios']['count']} held-out cases, protocol {proto.get('name', '?')} "
           f"({proto.get('max_time_s', '?')} s limit); ours [95 % CI] vs the paper:"]
    for name in ordered(doc["controllers"]):
        c = doc["controllers"][name]
        lo, hi = c["success_ci95"]
        lat = (c.get("latency_ms") or {}).get("mean")
        paper = PAPER_TABLE2.get(name)
        ptxt = f"   paper {paper[0]:.2f} / {paper[1]:.2f} / {paper[2]:.2f} %, {paper[4]:g} ms" if paper else ""
        out.append(f"  {label(name):>10}: success {100 * c['success_rate']:6.2f} % [{100 * lo:.1f}, {100 * hi:.1f}]"
                   f"  collision {100 * c['collision_rate']:5.2f} %  timeout {100 * c['timeout_rate']:5.2f} %"
                   f"  latency {lat if lat is None else round(lat, 3)} ms{ptxt}")
    if profile == "quick":
        out.append("  (profile quick: barely trained models, a demonstration of the pipeline, not a result)")
    return out


def _report(root: Path, profile: str, cfg: dict, records: dict, wall: float, log) -> dict:
    """``results/reproduce/<profile>.md`` and ``.json``: what was built where, tables, figures;
    ends by printing our Table II against the paper's and where the report is."""
    lines = [f"# pierflow reproduce --profile {profile}", ""]
    if profile == "quick":
        lines += [DEMO_BANNER, ""]
    lines += [f"Settings: `{json.dumps(cfg, sort_keys=True)}`", "",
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
    atomic_write_text(root / f"{profile}.md", "\n".join(lines) + "\n")
    atomic_write_json(root / f"{profile}.json", {"profile": profile, "settings": cfg, "wall_s": round(wall, 2),
                                                 "steps": records})
    if "bench" in records:
        doc = read_json(records["bench"]["outputs"]["results"], "benchmark results", ReproduceError)
        for line in summary_lines(doc, profile):
            log(line)
        log(f"figure: {records['bench']['outputs']['figure']}")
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
    p.add_argument("--profile", choices=tuple(PROFILES), default=DEFAULT_PROFILE,
                   help="reference: the shipped models on held-out cases; quick: a demonstration of the "
                        "pipeline on tiny data (not a result); full: the paper's scale from nothing")
    p.add_argument("--root", default=None, help="where the step folders go (default results/reproduce)")
    p.add_argument("--set", action="append", metavar="KEY=VALUE",
                   help="override one profile setting, e.g. --set episodes=100 (repeatable)")
    p.set_defaults(func=_cli)


def _cli(args) -> int:
    t0 = time.perf_counter()
    run(args.profile, root=args.root, overrides=_parse_set(args.set))
    print(f"total wall time {time.perf_counter() - t0:.1f} s")
    return 0
