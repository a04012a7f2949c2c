"""The generic trainer: every model kind of ``networks.MODEL_KINDS`` trains through it.

``python -m pierflow train --model {pierflow,pierflow-action-only,bc,ddpm} --data PATH --out PATH``

What it does, the same for every kind (so the comparison of Table II is fair):

1. Loads the expert dataset (``pierflow.dataset.load``) and splits it 90/10 *by episode*
   (``pierflow.dataset.split`` with the fixed split seed ``SPLIT_SEED``, so every model and
   every training seed sees the same training and validation episodes).
2. Builds a fresh model (``networks.build_model(kind)``), seeds torch, and fits the observation
   normaliser ``model.net.normalizer`` on the training split only.
3. Adam, mini-batches drawn by a seeded permutation each epoch, the learning rate decayed
   along a cosine from ``lr`` to ``lr * LR_FLOOR`` over the planned epochs (computed from the
   epoch index, so a resumed run follows the same schedule).
4. After each epoch the validation losses (every term the model reports) are computed with a
   fixed noise seed, so epochs are comparable; the checkpoint with the lowest validation
   ``total`` is kept at ``OUT`` (safetensors + JSON, see ``networks.save_checkpoint``).
5. A resume state (current weights, Adam moments, history) is written atomically after each
   epoch beside ``OUT`` as ``OUT.resume.safetensors`` + ``OUT.resume.json`` (no pickle); with
   ``--resume`` training continues from it.  It is removed when the run completes unless
   ``keep_resume`` is set.

The model interface it relies on (``networks.PolicyModel``): ``.net`` (a ``ConditionalMLP`` with
its ``normalizer``), ``compute_loss(obs, actions) -> (loss, {term: float, "total": float})``
and ``config()``.
"""
from __future__ import annotations

import argparse
import itertools
import json
import math
import sys
import time
from pathlib import Path

import numpy as np
import torch

from .config import DATA_DIR, quick_or
from .errors import PierflowError
from .io import atomic_path, atomic_write_json
from .networks import MODEL_KINDS, build_model, checkpoint_paths, count_parameters, save_checkpoint

SPLIT_SEED = 0          # the 90/10 episode split is the same for every model and training seed
VAL_FRAC = 0.1
VAL_NOISE_SEED = 12345  # validation losses use the same noise draws every epoch
LR_FLOOR = 0.1          # the cosine schedule ends at lr * LR_FLOOR
DEFAULTS = {"epochs": 20, "batch_size": 256, "lr": 1e-3, "seed": 0}
CHECKPOINT_DIR = DATA_DIR / "checkpoints"


class TrainError(PierflowError):
    """Bad training arguments, an unusable dataset or resume state."""


# ----------------------------------------------------------------------------------------
# helpers
# ----------------------------------------------------------------------------------------
def resolve_device(device: str = "auto") -> torch.device:
    """``auto``: the GPU when torch sees one, else the CPU."""
    if device in (None, "auto"):
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if device == "cuda" and not torch.cuda.is_available():
        raise TrainError("--device cuda: no CUDA device is visible to torch")
    if device not in ("cpu", "cuda"):
        raise TrainError(f"--device must be auto, cpu or cuda, got {device!r}")
    return torch.device(device)


def fit_normalizer(normalizer, obs) -> None:
    """Fit ``normalizer`` on ``obs``; features that are constant in the data keep a unit scale.

    The MPC expert never turns (zero commanded yaw rate), so ``omega`` and ``u_{t-1}[omega]`` are
    exactly 0 in every demonstration.  A tiny fitted std would blow a learned policy's own small
    yaw rates up into huge, never-seen network inputs; with std = 1 they stay tiny.
    """
    normalizer.fit(obs)
    with torch.no_grad():
        const = torch.as_tensor(np.asarray(obs).std(0) < 1e-6)
        normalizer.std[const] = 1.0


def lr_at(epoch: int, epochs: int, lr: float) -> float:
    """Cosine decay from ``lr`` (epoch 0) to ``lr * LR_FLOOR`` (last epoch)."""
    if epochs <= 1:
        return lr
    frac = epoch / (epochs - 1)
    return lr * (LR_FLOOR + (1 - LR_FLOOR) * 0.5 * (1 + math.cos(math.pi * frac)))


def load_data(data):
    """``(dataset, source, hash)`` from a path (``pierflow.dataset.load``) or a loaded dataset object."""
    from . import dataset as ds_mod
    if isinstance(data, (str, Path)):
        path = Path(data)
        if not path.exists():
            raise TrainError(f"dataset {path} does not exist (make one with `python -m pierflow collect`)")
        ds = ds_mod.load(path)
        return ds, str(path), ds_mod.content_hash(ds)
    if isinstance(data, ds_mod.Dataset):
        return data, str(data.path or "in-memory dataset"), ds_mod.content_hash(data)
    raise TrainError(f"train: data must be a dataset path or a pierflow.dataset.Dataset, got {type(data).__name__}")


def resume_paths(out) -> tuple[Path, Path]:
    wpath, _ = checkpoint_paths(out)
    stem = wpath.with_suffix("")
    return stem.with_name(stem.name + ".resume.safetensors"), stem.with_name(stem.name + ".resume.json")


def _save_resume(out, model, opt, state: dict) -> None:
    """Weights + Adam moments as safetensors, counters and history as JSON (both atomic)."""
    from safetensors.torch import save_file
    wpath, jpath = resume_paths(out)
    tensors = {f"model.{k}": v.detach().cpu().contiguous() for k, v in model.state_dict().items()}
    osd = opt.state_dict()
    for idx, st in osd["state"].items():
        for key, val in st.items():
            t = val if torch.is_tensor(val) else torch.tensor(float(val))
            tensors[f"opt.{idx}.{key}"] = t.detach().cpu().contiguous()
    with atomic_path(wpath) as tmp:
        save_file(tensors, str(tmp))
    state = dict(state, param_groups=osd["param_groups"])
    atomic_write_json(jpath, state)


def _load_resume(out, model, opt, device) -> dict:
    from safetensors import SafetensorError
    from safetensors.torch import load_file
    wpath, jpath = resume_paths(out)
    if not (wpath.exists() and jpath.exists()):
        raise TrainError(f"--resume: no resume state beside {out} ({wpath.name}, {jpath.name})")
    try:
        state = json.loads(jpath.read_text())
        tensors = load_file(str(wpath), device=str(device))
    except (json.JSONDecodeError, SafetensorError, OSError) as exc:
        raise TrainError(f"--resume: resume state beside {out} is unreadable ({exc})") from None
    msd = {k[6:]: v for k, v in tensors.items() if k.startswith("model.")}
    try:
        model.load_state_dict(msd, strict=True)
    except RuntimeError as exc:
        raise TrainError(f"--resume: resume state does not fit this model ({str(exc).splitlines()[0]})") from None
    osd_state: dict = {}
    for k, v in tensors.items():
        if k.startswith("opt."):
            _, idx, key = k.split(".", 2)
            osd_state.setdefault(int(idx), {})[key] = v
    opt.load_state_dict({"state": osd_state, "param_groups": state["param_groups"]})
    return state


def _batches(n: int, batch_size: int, generator: torch.Generator | None):
    order = torch.randperm(n, generator=generator) if generator is not None else torch.arange(n)
    for i in range(0, n, batch_size):
        yield order[i:i + batch_size]


def _accumulate(acc: dict, terms: dict, weight: int) -> None:
    for k, v in terms.items():
        acc[k] = acc.get(k, 0.0) + float(v) * weight


def evaluate(model, obs: torch.Tensor, actions: torch.Tensor, batch_size: int = 1024,
             seed: int = VAL_NOISE_SEED) -> dict:
    """Mean of every loss term over a split, with the model's noise drawn from a fixed seed."""
    was_training = model.training
    model.eval()
    acc: dict = {}
    n = obs.shape[0]
    devices = [obs.device] if obs.device.type == "cuda" else []
    with torch.no_grad(), torch.random.fork_rng(devices=devices):
        torch.manual_seed(seed)
        for idx in _batches(n, batch_size, None):
            _, terms = model.compute_loss(obs[idx], actions[idx])
            _accumulate(acc, terms, len(idx))
    model.train(was_training)
    return {k: v / max(n, 1) for k, v in acc.items()}


def _fmt(terms: dict) -> str:
    return " ".join(f"{k} {v:.4g}" for k, v in terms.items())


# ----------------------------------------------------------------------------------------
# the trainer
# ----------------------------------------------------------------------------------------
def train(kind: str, data_path, out, epochs: int = DEFAULTS["epochs"], batch_size: int = DEFAULTS["batch_size"],
          lr: float = DEFAULTS["lr"], seed: int = DEFAULTS["seed"], device: str = "auto", resume: bool = False,
          log=print, progress: bool = True, max_batches: int | None = None, keep_resume: bool = False,
          model_kwargs: dict | None = None, command: str | None = None, log_every: int = 10,
          time_budget_s: float | None = None, init_from=None) -> dict:
    """Train a ``kind`` model on a dataset and write its best checkpoint to ``out``.

    ``data_path`` is a dataset file (or an already loaded dataset object).  ``max_batches``
    caps the mini-batches per epoch (short demonstration runs).  ``time_budget_s`` fixes the
    number of epochs after the first one of this run: ``min(epochs, budget / seconds of that epoch)``
    (the cosine schedule then follows the fixed number).  ``init_from`` starts from the weights of
    an earlier checkpoint of the same kind and dataset (a warm restart: fresh Adam, a new cosine
    cycle; the earlier epochs are recorded as ``previous_epochs``).  Returns a summary dict:
    ``checkpoint``, ``epochs``, ``best_epoch``, ``history`` (per epoch: ``train`` and ``val``
    loss terms, ``lr``, ``seconds``), ``final_train``, ``final_val``, ``best_val``, ``wall_s``,
    ``seconds_per_epoch``, ``dataset_hash``, ``n_train``, ``n_val``, ``device``, and ``steps``:
    the training loss terms of every ``log_every``-th mini-batch (``{"step", **terms}``, this run only).
    """
    from . import dataset as ds_mod
    if kind not in MODEL_KINDS:
        raise TrainError(f"unknown model {kind!r}; choose from {', '.join(MODEL_KINDS)}")
    if epochs < 1 or batch_size < 1 or not lr > 0:
        raise TrainError(f"epochs ({epochs}) and batch size ({batch_size}) must be >= 1 and lr ({lr}) > 0")
    log = log or (lambda *a, **k: None)
    dev = resolve_device(device)
    t_start = time.perf_counter()
    ds, source, dhash = load_data(data_path)
    train_idx, val_idx = ds_mod.split(ds, val_frac=VAL_FRAC, seed=SPLIT_SEED)
    train_idx, val_idx = np.asarray(train_idx), np.asarray(val_idx)
    if len(train_idx) == 0 or len(val_idx) == 0:
        raise TrainError(f"dataset {source}: too few episodes for a {1 - VAL_FRAC:.0%}/{VAL_FRAC:.0%} split")
    obs_all = np.asarray(ds.obs, dtype=np.float32)
    act_all = np.asarray(ds.actions, dtype=np.float32)

    torch.manual_seed(seed)
    model = build_model(kind, **(model_kwargs or {}))
    fit_normalizer(model.net.normalizer, obs_all[train_idx])   # statistics of the training split only
    previous = None
    if init_from is not None:
        from .networks import load_checkpoint
        init_model, init_cfg = load_checkpoint(init_from, expect_kind=kind)
        if init_cfg.get("dataset", {}).get("sha256") != dhash:
            raise TrainError(f"--init-from {init_from}: trained on another dataset")
        model.load_state_dict(init_model.state_dict())
        prev_tr = init_cfg.get("training", {})
        previous = {"checkpoint": str(init_from), "epochs": prev_tr.get("epochs_total", prev_tr.get("epochs_done")),
                    "wall_s": prev_tr.get("wall_s_total", prev_tr.get("wall_s")), "command": prev_tr.get("command"),
                    "history": chained_history(prev_tr),
                    "runs": list(prev_tr.get("previous_runs") or []) + [
                        {"command": prev_tr.get("command"), "epochs": prev_tr.get("epochs_done"),
                         "wall_s": prev_tr.get("wall_s")}]}
        log(f"starting from {init_from} ({previous['epochs']} epochs trained before)")
    model.to(dev).train()
    tr_obs = torch.as_tensor(obs_all[train_idx], device=dev)
    tr_act = torch.as_tensor(act_all[train_idx], device=dev)
    va_obs = torch.as_tensor(obs_all[val_idx], device=dev)
    va_act = torch.as_tensor(act_all[val_idx], device=dev)
    opt = torch.optim.Adam(model.parameters(), lr=lr)

    history: list = []
    steps: list = []
    step = 0
    start_epoch, best_val, best_epoch, elapsed_before = 0, math.inf, -1, 0.0
    if resume:
        state = _load_resume(out, model, opt, dev)
        if state.get("kind") != kind or state.get("dataset_hash") != dhash:
            raise TrainError(f"--resume: the resume state beside {out} is for {state.get('kind')!r} on "
                             "another dataset; start without --resume")
        history, start_epoch = state["history"], state["epoch"]
        best_val, best_epoch = state["best_val"], state["best_epoch"]
        elapsed_before = state.get("wall_s", 0.0)
        log(f"resuming {kind} from epoch {start_epoch} (best val total {best_val:.4g} at epoch {best_epoch})")
    if start_epoch >= epochs:
        log(f"nothing to do: {start_epoch} of {epochs} epochs already trained")

    n_par = count_parameters(model)
    log(f"training {kind} ({n_par:,} parameters) on {dev}: {len(train_idx):,} train / {len(val_idx):,} val "
        f"samples from {source}, {epochs} epochs, batch {batch_size}, lr {lr:g}, seed {seed}")
    try:
        from tqdm.auto import tqdm
    except ImportError:  # pragma: no cover
        tqdm = None
    n_tr = tr_obs.shape[0]
    per_epoch = math.ceil(n_tr / batch_size)
    if max_batches:
        per_epoch = min(per_epoch, int(max_batches))

    for epoch in itertools.count(start_epoch):
        if epoch >= epochs:
            break
        t0 = time.perf_counter()
        cur_lr = lr_at(epoch, epochs, lr)
        for g in opt.param_groups:
            g["lr"] = cur_lr
        gen = torch.Generator().manual_seed(seed * 100_003 + epoch)
        torch.manual_seed(seed * 1_000_003 + epoch)       # the model's own noise (z_0, tau, ...)
        acc: dict = {}
        seen = 0
        bar = tqdm(total=per_epoch, desc=f"{kind} epoch {epoch + 1}/{epochs}", leave=False,
                   disable=not progress, file=sys.stderr) if tqdm else None
        for b, idx in enumerate(_batches(n_tr, batch_size, gen)):
            if b >= per_epoch:
                break
            idx = idx.to(dev)
            loss, terms = model.compute_loss(tr_obs[idx], tr_act[idx])
            if not torch.isfinite(loss):
                raise TrainError(f"{kind}: the loss became {float(loss)} in epoch {epoch + 1}; try a smaller --lr")
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            _accumulate(acc, terms, len(idx))
            seen += len(idx)
            step += 1
            if log_every and step % log_every == 0:
                steps.append({"step": step, "epoch": epoch + 1, **terms})
            if bar is not None:
                bar.update(1)
                if b % 20 == 0:
                    bar.set_postfix(loss=f"{terms['total']:.4g}")
        if bar is not None:
            bar.close()
        tr_terms = {k: v / max(seen, 1) for k, v in acc.items()}
        va_terms = evaluate(model, va_obs, va_act)
        secs = time.perf_counter() - t0
        history.append({"epoch": epoch + 1, "lr": cur_lr, "seconds": round(secs, 2),
                        "train": tr_terms, "val": va_terms})
        if time_budget_s and epoch == start_epoch:
            fit = max(epoch + 1, min(epochs, int((time_budget_s - (time.perf_counter() - t_start)) / secs) + epoch + 1))
            if fit != epochs:
                log(f"time budget {time_budget_s:.0f} s at {secs:.0f} s/epoch: {fit} epochs instead of {epochs}")
                epochs = fit
        improved = va_terms["total"] < best_val
        wall = elapsed_before + time.perf_counter() - t_start
        if improved:
            best_val, best_epoch = va_terms["total"], epoch + 1
            extra = _extra(kind, source, dhash, epoch + 1, epochs, best_epoch, history, wall, batch_size,
                           lr, seed, dev, command, len(train_idx), len(val_idx), max_batches)
            extra["architecture"] = dict(model.net.arch)
            _add_previous(extra, previous)
            extra["normalization"].update(mean=[round(float(x), 6) for x in model.net.normalizer.mean],
                                          std=[round(float(x), 6) for x in model.net.normalizer.std])
            save_checkpoint(out, model, extra=extra)
        _save_resume(out, model, opt, {"kind": kind, "dataset_hash": dhash, "epoch": epoch + 1,
                                       "epochs": epochs, "best_val": best_val, "best_epoch": best_epoch,
                                       "history": history, "wall_s": wall})
        log(f"epoch {epoch + 1}/{epochs} ({secs:.1f} s): train {_fmt(tr_terms)} | val {_fmt(va_terms)}"
            + ("  * best" if improved else ""))

    wall = elapsed_before + time.perf_counter() - t_start
    wpath, cpath = checkpoint_paths(out)
    if history and cpath.exists():   # record the whole run in the kept (best) checkpoint's config
        cfg = json.loads(cpath.read_text())
        cfg["training"] = _extra(kind, source, dhash, len(history), epochs, best_epoch, history, wall,
                                 batch_size, lr, seed, dev, command, len(train_idx), len(val_idx),
                                 max_batches)["training"]
        _add_previous(cfg, previous)
        atomic_write_json(cpath, cfg)
    if not keep_resume:
        for p in resume_paths(out):
            p.unlink(missing_ok=True)
    summary = {"kind": kind, "checkpoint": str(wpath), "epochs": len(history), "best_epoch": best_epoch,
               "best_val": best_val, "history": history,
               "final_train": history[-1]["train"] if history else None,
               "final_val": history[-1]["val"] if history else None,
               "wall_s": round(wall, 2),
               "seconds_per_epoch": round(float(np.mean([h["seconds"] for h in history])), 2) if history else None,
               "dataset": source, "dataset_hash": dhash, "n_train": int(len(train_idx)),
               "n_val": int(len(val_idx)), "device": str(dev), "n_parameters": n_par,
               "steps": steps}
    log(f"wrote {wpath} (best epoch {best_epoch}, val total {best_val:.4g}) in {wall:.0f} s")
    return summary


def chained_history(tr: dict) -> list[dict]:
    """Every epoch of a checkpoint's training, earlier warm-started runs first, numbered 1, 2, ...

    ``tr`` is a checkpoint's ``cfg["training"]``: its ``previous_history`` (the runs before,
    already chained) followed by its own ``history``.
    """
    hist = [dict(h) for h in tr.get("previous_history") or []]
    start = len(hist)
    hist += [{"epoch": start + i + 1, "train_total": h["train_total"], "val_total": h["val_total"]}
             for i, h in enumerate(tr.get("history") or [])]
    return hist


def _add_previous(cfg: dict, previous: dict | None) -> None:
    """Record a warm start (``init_from``) in a checkpoint config: totals and history over all runs."""
    if not previous:
        return
    tr = cfg["training"]
    tr["init_from"] = {k: previous[k] for k in ("checkpoint", "epochs", "wall_s", "command")}
    tr["previous_history"] = previous["history"]
    tr["previous_runs"] = previous["runs"]
    tr["epochs_total"] = (previous["epochs"] or 0) + tr["epochs_done"]
    tr["wall_s_total"] = round((previous["wall_s"] or 0) + tr["wall_s"], 2)


def _extra(kind, source, dhash, done, epochs, best_epoch, history, wall, batch_size, lr, seed, dev,
           command, n_train, n_val, max_batches) -> dict:
    """The ``extra`` block of the checkpoint JSON: where the weights came from."""
    best = history[best_epoch - 1] if best_epoch >= 1 else history[-1]
    return {"dataset": {"source": source, "sha256": dhash, "n_train": n_train, "n_val": n_val,
                        "split": {"by": "episode", "val_frac": VAL_FRAC, "seed": SPLIT_SEED}},
            "normalization": {"source": "training split", "n": n_train},
            "training": {"kind": kind, "epochs_done": done, "epochs_planned": epochs,
                         "best_epoch": best_epoch, "batch_size": batch_size, "lr": lr,
                         "lr_schedule": f"cosine to {LR_FLOOR:g} x lr", "optimizer": "Adam",
                         "seed": seed, "device": str(dev), "max_batches": max_batches,
                         "wall_s": round(wall, 2),
                         "seconds_per_epoch": round(float(np.mean([h["seconds"] for h in history])), 2),
                         "best_train": best["train"], "best_val": best["val"],
                         "final_train": history[-1]["train"], "final_val": history[-1]["val"],
                         "history": [{"epoch": h["epoch"], "train_total": h["train"]["total"],
                                      "val_total": h["val"]["total"]} for h in history],
                         "command": command or " ".join(["python -m pierflow"] + sys.argv[1:])}}


# ----------------------------------------------------------------------------------------
# command line
# ----------------------------------------------------------------------------------------
def add_cli(sub) -> None:
    p = sub.add_parser("train", help="train a policy (pierflow, pierflow-action-only, bc, ddpm) on a dataset",
                       formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("--model", required=True, choices=list(MODEL_KINDS))
    p.add_argument("--data", default=None, help="dataset .npz (default: the full dataset in data/)")
    p.add_argument("--out", required=True, help="checkpoint path (NAME, NAME.safetensors or NAME.json)")
    p.add_argument("--epochs", type=int, default=quick_or(DEFAULTS["epochs"], 2), help="passes over the training split")
    p.add_argument("--batch-size", type=int, default=DEFAULTS["batch_size"], help="samples per Adam step")
    p.add_argument("--lr", type=float, default=DEFAULTS["lr"], help=f"initial Adam learning rate (cosine to {LR_FLOOR:g} x)")
    p.add_argument("--seed", type=int, default=DEFAULTS["seed"], help="initialisation, batches and noise "
                   f"(the train/val split is fixed, seed {SPLIT_SEED})")
    p.add_argument("--device", default="auto", choices=["auto", "cpu", "cuda"], help="auto: the GPU if present")
    p.add_argument("--resume", action="store_true", help="continue from OUT.resume.* of an interrupted run")
    p.add_argument("--max-batches", type=int, default=None, help="cap on mini-batches per epoch")
    p.add_argument("--keep-resume", action="store_true", help="keep OUT.resume.* after the run")
    p.add_argument("--no-progress", action="store_true", help="no tqdm bars")
    p.add_argument("--init-from", default=None, help="start from this checkpoint's weights (warm restart)")
    p.add_argument("--time-budget-min", type=float, default=None,
                   help="fix the number of epochs after the first so that training fits this many minutes")
    p.set_defaults(func=_cli)


def _command_line(args, data) -> str:
    """The canonical command line of a run (every option spelled out, for the checkpoint JSON)."""
    cmd = (f"python -m pierflow train --model {args.model} --data {data} --out {args.out} "
           f"--epochs {args.epochs} --batch-size {args.batch_size} --lr {args.lr:g} --seed {args.seed} "
           f"--device {args.device}")
    if args.max_batches:
        cmd += f" --max-batches {args.max_batches}"
    if args.time_budget_min:
        cmd += f" --time-budget-min {args.time_budget_min:g}"
    if args.init_from:
        cmd += f" --init-from {args.init_from}"
    return cmd + (" --resume" if args.resume else "")


def _cli(args) -> int:
    data = args.data
    if data is None:
        from .dataset import DEFAULT_FULL
        data = DEFAULT_FULL
    summary = train(args.model, data, args.out, epochs=args.epochs, batch_size=args.batch_size, lr=args.lr,
                    seed=args.seed, device=args.device, resume=args.resume, progress=not args.no_progress,
                    max_batches=args.max_batches, keep_resume=args.keep_resume,
                    time_budget_s=args.time_budget_min * 60 if args.time_budget_min else None,
                    init_from=args.init_from,
                    command=_command_line(args, data))
    fv = summary["final_val"] or {}
    print(f"{args.model}: {summary['epochs']} epochs in {summary['wall_s']:.0f} s "
          f"({summary['seconds_per_epoch']} s/epoch), final val {_fmt(fv)}; best epoch {summary['best_epoch']} "
          f"-> {summary['checkpoint']}")
    return 0
