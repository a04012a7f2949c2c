"""The stages of ``reproduce``: each builds one content-addressed ``Step`` (``steps.py``).

collect -> dataset-info -> train-<model> -> bench-<controller> (one step per Table II row, so a
row is not rebuilt with a model it does not drive) -> ablate -> deploy -> latency (one run per
backend, every controller side by side) -> table (the rows and the latency joined into
``benchmark.json``).  Every stage returns its step record; the trained ones
also return ``(checkpoint, step hash)`` for the stages that consume them.
"""
from __future__ import annotations

from pathlib import Path

from ..eval.bench import EVALUATION_VERSION
from ..registry import CHECKPOINT_OF, LEARNED, PAPER_CONTROLLERS, SHIELDED, unshielded
from ..viz.outputs import write_ablations, write_benchmark, write_deploy_table
from .steps import Step, run_step

# which trained model each learned controller drives: registry.CHECKPOINT_OF (a shielded row: its policy's)
TORCH_LATENCY = tuple(n for n in PAPER_CONTROLLERS if n in LEARNED)   # the float32-torch latency run (the int8 one has all)
ROW_PARTS = 8       # a Table II row that may run in parts does, each saved (an MPC row takes ~50 min)


def _shield_config(names) -> dict:
    """``{"shield": settings}`` when a step runs a shielded controller (so new settings rebuild it), else
    ``{}``; ``{"shield": {name: settings}}`` when its shielded controllers have different settings."""
    from ..policies.shield import settings_for
    own = {n: settings_for(SHIELDED[n]) for n in names if n in SHIELDED}
    if not own:
        return {}
    distinct = {tuple(sorted(v.items())) for v in own.values()}
    return {"shield": next(iter(own.values())) if len(distinct) == 1 else own}


def _candidates_config(name: str) -> dict:
    """The candidate and selector settings of ``pierflow-broad`` (``config.M_BROAD``, ``CHECKED_BROAD``,
    ``LATENT_SCALE_BROAD``, ``TIE_BROAD``, ``PERCEIVE_BROAD``) for a step that runs it, with or without the filter:
    they are not the paper's, and a new setting must rebuild its rows; ``{}`` otherwise."""
    from ..config import CHECKED_BROAD, LATENT_SCALE_BROAD, M_BROAD, PERCEIVE_BROAD, TIE_BROAD
    if unshielded(name) != "pierflow-broad":
        return {}
    cfg = {"M": M_BROAD, "checked": CHECKED_BROAD, "latent_scale": LATENT_SCALE_BROAD, "tie": TIE_BROAD}
    if PERCEIVE_BROAD != "threats":       # a key only off the default, so the rows made before keep their hashes
        cfg["perceive"] = PERCEIVE_BROAD
    return cfg


def shipped_hash(model: str) -> str | None:
    """The SHA-256 (12 hex) of a shipped checkpoint, so a run of shipped weights follows them."""
    from ..config import CHECKPOINT_DIR
    from ..errors import PierflowError
    from ..policies.networks import read_checkpoint_config
    try:
        return read_checkpoint_config(CHECKPOINT_DIR / model)["sha256"][:12]
    except PierflowError:
        return None


def _ckpt_files(prefix: Path) -> dict:
    from ..policies.networks import checkpoint_paths
    weights, config = checkpoint_paths(prefix)
    return {"weights": str(weights), "config": str(config)}


def _family(cfg) -> str:
    """The scenario family a profile trains on (``paper`` unless it names another)."""
    return cfg.get("family", "paper")


def _suffix(cfg) -> str:
    """``-broad`` on the step names of a profile that trains on the broad family; ``""`` for the paper's."""
    return "" if _family(cfg) == "paper" else f"-{_family(cfg)}"


def collect_step(root, cfg) -> Step:
    fam = _family(cfg)
    step = Step(root, f"collect{_suffix(cfg)}", {"rollouts": cfg["rollouts"], "seed": cfg["collect_seed"],
                                                "solver": "fatrop", "protocol": cfg["protocol"],
                                                **({} if fam == "paper" else {"family": fam})})
    step.command = (f"python -m pierflow collect --rollouts {cfg['rollouts']} --workers {cfg['workers']} "
                    f"--seed {cfg['collect_seed']} --protocol {cfg['protocol']}"
                    + ("" if fam == "paper" else f" --family {fam}") + f" --out {step.dir}/dataset.npz")
    return step


def collect(root, cfg, profile, log, need_files: bool = False) -> tuple[dict, Step]:
    """The expert dataset; ``need_files``: rebuilt when its record is there but the file is not
    (step folders are kept without their 43 MB dataset) and a training still has to read it."""
    step = collect_step(root, cfg)

    def work(step):
        from ..expert.collect import collect as run_collect
        out = step.dir / "dataset.npz"
        ds = run_collect(cfg["rollouts"], out, workers=cfg["workers"], seed=cfg["collect_seed"], solver="fatrop",
                         command=f"pierflow reproduce --profile {profile}", protocol=cfg["protocol"],
                         family=_family(cfg))
        return {"dataset": str(out), "samples": int(len(ds.obs)), "episodes": int(len(ds.episode_ends)),
                "rejected": ds.meta.get("rejected") if isinstance(ds.meta, dict) else None}

    return run_step(step, work, log, need_files=need_files), step


def dataset_info(root, data_rec: dict, log, suffix: str = "") -> dict:
    dataset = data_rec["outputs"]["dataset"]
    step = Step(root, f"dataset-info{suffix}", {"data": data_rec["hash"]})
    step.command = f"python -m pierflow dataset-info {dataset} --out {step.dir}/expert_dataset.json"

    def work(step):
        from ..expert.dataset import describe
        from ..io import atomic_write_json
        info = describe(dataset)
        info["path"] = _from_root(dataset)          # no machine's folders in a shipped file
        info["collect_wall_s"] = data_rec["wall_s"]
        out = step.dir / "expert_dataset.json"
        atomic_write_json(out, info)
        log(f"dataset: {info['samples']:,} samples in {info['episodes']} episodes, sha256 {info['sha256'][:16]}")
        return {"results": str(out)}

    return run_step(step, work, log)


def untrained(root, cfg, kinds) -> bool:
    """True while one of ``kinds`` is not trained yet on the profile's data (so the dataset must be on disk)."""
    data = collect_step(root, cfg)
    return any(not train_step(root, cfg, k, data.hash, data.dir / "dataset.npz").done for k in kinds)


def train_step(root, cfg, kind: str, data_hash: str, dataset, tag: str = "", select_on: str | None = None) -> Step:
    """The step that trains ``kind`` with its recipe (``_recipe``); ``tag`` ends its name (``-dagger``).
    ``select_on`` names the closed loop's val ranges (``train --closed-loop-family``); without it,
    the profile's family's (the range the trainer would read from the data, ``selection.val_range``)."""
    recipe, model_kwargs = _recipe(cfg, kind), _model_kwargs(cfg, kind)
    from ..env.scenarios import split
    named = f" --closed-loop-family {select_on}" if select_on else ""
    select_on = select_on or (None if _family(cfg) == "paper" else split(_family(cfg), "val"))
    fam = {"closed_loop_family": select_on} if select_on else {}
    step = Step(root, f"train-{kind}{_suffix(cfg)}{tag}", {"kind": kind, "data": data_hash, **recipe, **model_kwargs, **fam})
    step.command = (f"python -m pierflow train --model {kind} --data {dataset} --out {step.dir / kind} "
                    f"--epochs {recipe['epochs']} --batch-size {recipe['batch_size']} --lr {recipe['lr']:g} "
                    f"--seed {recipe['seed']} --select {recipe['select']} --closed-loop-every {recipe['closed_loop_every']} "
                    f"--closed-loop-cases {recipe['closed_loop_cases']} --no-progress"
                    + (f" --patience {recipe['patience']}" if recipe["patience"] else "")
                    + (f" --tau-zero-frac {model_kwargs['tau_zero_frac']:g}" if model_kwargs else "")
                    + (f" --ema {recipe['ema']:g}" if recipe.get("ema") else "")
                    + (f" --std-floor {recipe['std_floor']:g}" if recipe.get("std_floor") else "")
                    + named)
    return step


def _recipe(cfg, kind: str) -> dict:
    """The trainer's settings for ``kind``: the DDPM has its own epochs and learning rate (``ddpm_lr``,
    default ``lr``), the other three share one recipe.  ``ema`` (the decay of the weight average, all
    four) and ``std_floor`` (the normaliser's unit-scale floor, ``train.fit_normalizer``) enter the
    recipe only when set, so a profile without them keeps its step hashes."""
    ddpm = kind == "ddpm"
    return {"epochs": cfg["ddpm_epochs"] if ddpm else cfg["epochs"], "batch_size": cfg["batch_size"],
            "lr": cfg.get("ddpm_lr", cfg["lr"]) if ddpm else cfg["lr"], "seed": cfg["train_seed"], "select": cfg["select"],
            "closed_loop_every": cfg["closed_loop_every"], "closed_loop_cases": cfg["closed_loop_cases"],
            "patience": cfg.get("patience") or None, **({"ema": cfg["ema"]} if cfg.get("ema") else {}),
            **({"std_floor": cfg["std_floor"]} if cfg.get("std_floor") else {})}


def _model_kwargs(cfg, kind: str) -> dict:
    return {"tau_zero_frac": cfg["tau_zero_frac"]} if kind.startswith("pierflow") else {}


def train(root, cfg, profile, kind: str, data_rec: dict, log, tag: str = "", select_on: str | None = None) -> dict:
    """One trained model on the collected dataset (``train_step``)."""
    dataset = data_rec["outputs"]["dataset"]
    step = train_step(root, cfg, kind, data_rec["hash"], dataset, tag, select_on)
    out, recipe, model_kwargs = step.dir / kind, _recipe(cfg, kind), _model_kwargs(cfg, kind)

    def work(step):
        from ..policies.train import resume_paths
        from ..policies.train import train as run_train
        summary = run_train(kind, dataset, out, resume=resume_paths(out)[1].exists(),
                            command=f"pierflow reproduce --profile {profile}", log=log, progress=False,
                            model_kwargs=model_kwargs, closed_loop_family=step.config.get("closed_loop_family"),
                            **recipe)
        return {"checkpoint": str(out), **_ckpt_files(out), "best_val": summary.get("best_val"),
                "best_epoch": summary.get("best_epoch"), "epochs": summary.get("epochs"),
                "seconds_per_epoch": summary.get("seconds_per_epoch"),
                "wall_s_all_runs": summary.get("wall_s")}     # every finished epoch, resumed runs included

    return run_step(step, work, log)


def bench_row(root, cfg, name: str, model: tuple | None, log, family: str = "eval", tag: str = "") -> dict:
    """One Table II row on the profile's evaluation cases of ``family`` (``bench --family``);
    ``model``: ``(checkpoint, hash of the step or file that made it)``; ``tag`` goes into the step name."""
    fam = {} if family == "eval" else {"family": family}
    step = Step(root, f"bench-{tag}{name}", {"controller": name, "episodes": cfg["episodes"], "seed": cfg["eval_seed"],
                                             "workers": cfg["workers"], "protocol": cfg["protocol"],
                                             "model": model[1] if model else None, **fam,
                                             "evaluation": EVALUATION_VERSION, **_shield_config([name]),
                                             **_candidates_config(name)})
    ck = f" --checkpoint {model[0]}" if model else ""
    step.command = (f"python -m pierflow bench --controllers {name} --episodes {cfg['episodes']} "
                    f"--seed {cfg['eval_seed']}" + (f" --family {family}" if fam else "")
                    + f" --workers {cfg['workers']} --latency-queries 0 "
                    f"--protocol {cfg['protocol']}{ck} --out {step.dir}/rows.json")

    def work(step):
        from ..eval import bench, ray_tasks
        from ..io import atomic_write_json
        scen, source = bench.evaluation_suite(cfg["episodes"], cfg["eval_seed"], family)
        kwargs = {name: {"checkpoint": model[0]}} if model else {}

        def run(sc, src):
            with ray_tasks.strategy(cfg.get("ray")) as mode:      # --ray: the same rows, on the cluster
                return bench.run([name], sc, src, workers=cfg["workers"], latency_queries=0, controller_kwargs=kwargs,
                                 log=log, protocol=cfg["protocol"], progress=False, mode=mode)

        in_parts = _episode_wise(name, kwargs)
        doc = _in_parts(step, run, scen, source) if in_parts else run(scen, source)
        out = step.dir / "rows.json"
        atomic_write_json(out, bench.check_results(doc), indent=None)
        # a row resumed from saved parts took the time of all of them (bench.merge sums them)
        return {"results": str(out), "wall_s_all_runs": doc["controllers"][name]["wall_s"] if in_parts else None}

    return run_step(step, work, log)


def _episode_wise(name: str, kwargs: dict) -> bool:
    """True when an episode's outcome cannot depend on the episodes run beside it, so a row may run
    in parts: the rows run episode by episode (MPC, CBF) and the int8 lockstep ones (each query
    quantised on its own range, ``ort_backend.Int8Session``).  Float32 torch
    lockstep rows run whole: a batched matrix product may round differently from a smaller one."""
    from ..registry import load_controller
    ctrl = load_controller(name, **kwargs.get(name, {}))
    lockstep = ctrl.learned and ctrl.lockstep_exact        # how bench.evaluate runs it
    return not lockstep or getattr(ctrl, "backend", "torch") == "onnx-int8"


def _in_parts(step, run, scen, source, parts: int = ROW_PARTS) -> dict:
    """One row run as ``parts`` blocks of cases, each saved when done (``parts/``), then joined
    (``bench.merge``): an interrupted row resumes from its finished blocks, with the same rows."""
    from ..eval import bench
    from ..io import atomic_write_json
    n = max(1, min(parts, len(scen)))
    docs = []
    for i in range(n):
        path = step.dir / "parts" / f"part-{i}-of-{n}.json"
        if path.exists():
            docs.append(bench.load_results(path))
            continue
        path.parent.mkdir(parents=True, exist_ok=True)
        docs.append(run(*bench.shard(scen, source, f"{i}/{n}")))
        atomic_write_json(path, docs[-1], indent=None)
    return bench.merge(docs)


def _checkpoint_flags(names, models: dict) -> str:
    """``--checkpoint NAME=PATH`` for each learned controller of ``names``: the run's own weights, so
    that a step's recorded command reruns what the pipeline ran."""
    return " ".join(f"--checkpoint {n}={models[CHECKPOINT_OF[n]][0]}" for n in names if n in CHECKPOINT_OF)


def _model_hashes(names, models: dict) -> dict:
    """The weights of each learned controller of ``names`` by its train step's hash (part of a step's
    configuration, so new weights rebuild the step)."""
    return {n: models[CHECKPOINT_OF[n]][1] for n in names if n in CHECKPOINT_OF}


def latency(root, cfg, names, models: dict, backend: str | None, log) -> dict:
    """Single-query latency of ``names`` side by side, on one backend (``None``: each default)."""
    tag = "latency" if backend is None else f"latency-{backend}"
    step = Step(root, tag, {"controllers": list(names), "queries": cfg["latency_queries"], "backend": backend,
                            **_shield_config(names),
                            "models": _model_hashes(names, models)})
    cks = _checkpoint_flags(names, models)
    step.command = (f"python -m pierflow latency --controllers {','.join(names)} --queries {cfg['latency_queries']}"
                    + (f" --backend {backend}" if backend else "") + f" {cks} --out {step.dir}/latency.json")

    def work(step):
        from ..eval import latency as lat
        from ..io import atomic_write_json
        kwargs = {n: {"checkpoint": models[CHECKPOINT_OF[n]][0]} for n in names if n in CHECKPOINT_OF}
        doc = lat.run(names, queries=cfg["latency_queries"], controller_kwargs=lat.with_backend(kwargs, names, backend),
                      protocol_name=cfg["protocol"], log=log)
        out = step.dir / "latency.json"
        atomic_write_json(out, doc)
        return {"results": str(out)}

    return run_step(step, work, log)


def _from_root(path) -> str:
    """``path`` relative to the repository root when it lies under it (so a command runs as printed
    from the root of any clone, and the files it records name no machine's folders), else as it is."""
    from ..config import REPO_DIR
    p, root = Path(path).resolve(), REPO_DIR.resolve()
    return str(p.relative_to(root)) if p.is_relative_to(root) else str(path)


def table(root, rows: dict, latency_rec: dict | None, log) -> dict:
    """Table II: the per-controller rows joined, with the latency of one side-by-side run."""
    step = Step(root, "table", {"rows": {n: r["hash"] for n, r in rows.items()},
                                "latency": latency_rec["hash"] if latency_rec else None})
    from ..config import REPO_DIR
    files = [_from_root(r["outputs"]["results"]) for r in rows.values()]
    latency = [_from_root(latency_rec["outputs"]["results"])] if latency_rec else []
    paths = {"results": step.dir / "benchmark.json", "table": step.dir / "benchmark.md",
             "figure": step.dir / "success_vs_latency.png"}
    step.command = (f"python -m pierflow bench-merge {' '.join(files)}" + "".join(f" --latency {p}" for p in latency)
                    + f" --out {paths['results']} --md {paths['table']} --figure {paths['figure']}")

    def work(step):
        from ..eval import bench
        doc = bench.merge_files(files, latency, base=REPO_DIR)   # what the recorded bench-merge command does
        write_benchmark(bench.check_results(doc), paths["results"], paths["table"], paths["figure"], log=log)
        return {k: str(v) for k, v in paths.items()}

    return run_step(step, work, log)


def ablate(root, cfg, models: dict, log) -> dict:
    twins = ("pierflow", "pierflow-action-only")
    step = Step(root, "ablate", {"episodes": cfg["ablate_episodes"], "seed": cfg["eval_seed"], **_shield_config(["pierflow-shielded"]),
                                 "steps": list(cfg["steps"]), "candidates": list(cfg["candidates"]),
                                 "latency_queries": cfg["latency_queries"], "protocol": cfg["protocol"],
                                 "models": {m: models[m][1] for m in twins}, "evaluation": EVALUATION_VERSION})
    step.command = (f"python -m pierflow ablate --episodes {cfg['ablate_episodes']} --seed {cfg['eval_seed']} "
                    f"--steps {','.join(map(str, cfg['steps']))} --candidates {','.join(map(str, cfg['candidates']))} "
                    f"--protocol {cfg['protocol']} {_checkpoint_flags(twins, models)} --out {step.dir}/ablations.json")

    def work(step):
        from ..eval import ablate as run_ablate
        from ..eval import bench
        scen, source = bench.evaluation_suite(cfg["ablate_episodes"], cfg["eval_seed"])
        doc = run_ablate.run(scen, source, steps=cfg["steps"], candidates=cfg["candidates"],
                             checkpoints={m: models[m][0] for m in twins},
                             latency_queries=cfg["latency_queries"], log=log, protocol=cfg["protocol"],
                             parts_dir=step.dir / "parts")      # an interrupted ablation resumes by variant
        paths = {"results": step.dir / "ablations.json", "table": step.dir / "ablations.md",
                 "figure": step.dir / "ablations.png"}
        write_ablations(doc, paths["results"], paths["table"], paths["figure"], log=log)
        return {**{k: str(v) for k, v in paths.items()}, "wall_s_all_runs": doc["variants_wall_s"]}

    return run_step(step, work, log)


def deploy(root, cfg, models: dict, log) -> dict:
    """The Table III analogue (edge latency model) with the run's own checkpoints, and its scene."""
    names = list(cfg["deploy_controllers"])
    step = Step(root, "deploy", {"controllers": names, "latency": "edge", "seed": 0, **_shield_config(names),
                                 "models": _model_hashes(names, models)})
    step.command = (f"python -m pierflow deploy --all --controllers {','.join(names)} "
                    f"{_checkpoint_flags(names, models)} "
                    f"--out {step.dir}/table.json --html {step.dir}/scene.html")

    def work(step):
        from ..deploy.table import run_table
        from ..registry import load_controller
        ctrls = [load_controller(n, checkpoint=models[CHECKPOINT_OF[n]][0]) if n in LEARNED else n for n in names]
        res = run_table(ctrls, latency="edge", seed=0, log=log)
        out = step.dir / "table.json"
        write_deploy_table(res, out, "edge", 0, html=step.dir / "scene.html", log=log)
        return {"results": str(out), "table": str(out.with_suffix(".md")), "scene": str(step.dir / "scene.html"),
                "latency_cdf": str(step.dir / "latency_cdf.png"), "trajectories": str(step.dir / "trajectories.png")}

    return run_step(step, work, log)
