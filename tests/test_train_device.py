"""``train --device``: the device is a parameter of the whole training path, tested on the CPU.

No GPU is needed.  Every model kind trains with ``device="cpu"`` through the same code that
``device="cuda"`` takes (``resolve_device`` -> ``Run.device`` -> the model, the data and every
batch moved there), while a torch function mode watches the models' own code: a tensor that the
loss or a validation metric creates without saying its device (``device=`` or a ``*_like`` of an
input) would stay on the CPU under CUDA and fail there, so the test fails on it here.
"""
from __future__ import annotations

import sys
from pathlib import Path

import pytest
import torch
from torch.overrides import TorchFunctionMode

from pierflow.cli import main
from pierflow.policies import networks
from pierflow.policies.train import TrainError, resolve_device, train
from pierflow.policies.train_config import TrainConfig

sys.path.insert(0, str(Path(__file__).parent))
from test_train import _toy  # noqa: E402

ON_DEVICE = ("compute_loss", "x0_error", "x0_errors")            # what training runs on the device
MODEL_CODE = ("flow.py", "diffusion.py", "bc.py", "networks.py")     # pierflow/policies: the models
FACTORIES = {torch.randn, torch.rand, torch.randint, torch.randperm, torch.zeros, torch.ones, torch.full,
             torch.empty, torch.arange, torch.linspace, torch.tensor, torch.as_tensor, torch.eye, torch.normal}


def _model_code(path: Path) -> bool:
    return path.parent.name == "policies" and path.name in MODEL_CODE


class DevicelessTensors(TorchFunctionMode):
    """Records ``file:line`` of every tensor factory called without ``device=`` from the code that
    ``watched(path)`` selects (default: the models' modules)."""

    def __init__(self, watched=_model_code):
        super().__init__()
        self.watched, self.found = watched, set()

    def __torch_function__(self, func, types, args=(), kwargs=None):
        kwargs = kwargs or {}
        kept = func is torch.as_tensor and args and isinstance(args[0], torch.Tensor)   # keeps its device
        if func in FACTORIES and kwargs.get("device") is None and not kept:
            frame = sys._getframe(1)
            while frame is not None and "/torch/" in frame.f_code.co_filename.replace("\\", "/"):
                frame = frame.f_back
            if frame is not None and self.watched(Path(frame.f_code.co_filename)) and _on_device(frame):
                self.found.add(f"{Path(frame.f_code.co_filename).name}:{frame.f_lineno}")
        return func(*args, **kwargs)


def _on_device(frame) -> bool:
    """Whether the call runs inside a loss or metric (after ``model.to(device)``; building the
    model on the CPU and moving it is how every device is reached)."""
    while frame is not None:
        if frame.f_code.co_name in ON_DEVICE:
            return True
        frame = frame.f_back
    return False


@pytest.fixture(scope="module")
def toy(tmp_path_factory):
    return _toy(tmp_path_factory.mktemp("data") / "toy.npz")


@pytest.mark.parametrize("kind", networks.MODEL_KINDS)
def test_every_tensor_of_training_follows_the_device(kind, toy, tmp_path):
    watch = DevicelessTensors()
    with watch:
        s = train(kind, toy, tmp_path / kind, TrainConfig(epochs=2, batch_size=64, device="cpu", max_batches=2),
                  log=lambda *a: None, progress=False)
    assert not watch.found, f"{kind}: tensors made without the training device at {sorted(watch.found)}"
    assert s["device"] == "cpu" and len(s["history"]) == 2
    assert all(torch.isfinite(torch.tensor(h["val"]["total"])) for h in s["history"])
    model, cfg = networks.load_checkpoint(tmp_path / kind, device="cpu")
    assert cfg["training"]["device"] == "cpu"
    assert all(p.device.type == "cpu" for p in model.parameters())


def test_the_watch_catches_a_deviceless_tensor():
    """The watch itself: a factory call without ``device=`` is found, one with it is not."""
    watch = DevicelessTensors(lambda path: path == Path(__file__))

    def compute_loss(x):
        torch.zeros(3, device=x.device)
        torch.randn(2, 2, generator=torch.Generator().manual_seed(0), device="cpu")
        torch.as_tensor(x)
        return torch.full((3,), 0.5) if x.sum() else None

    with watch:
        compute_loss(torch.zeros(1))
        torch.full((3,), 0.5)                      # outside a loss: building on the CPU is fine
    assert not watch.found
    with watch:
        compute_loss(torch.ones(1))
    assert len(watch.found) == 1 and next(iter(watch.found)).startswith("test_train_device.py:")


def test_auto_picks_the_gpu_when_torch_sees_one(monkeypatch):
    assert resolve_device("cpu").type == "cpu"
    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    assert resolve_device("auto").type == "cuda" and resolve_device("cuda").type == "cuda"
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    assert resolve_device("auto").type == "cpu"
    with pytest.raises(TrainError, match="no CUDA device"):
        resolve_device("cuda")


def test_cuda_without_a_gpu_is_one_line(toy, tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    rc = main(["train", "--model", "bc", "--data", str(toy), "--out", str(tmp_path / "bc"), "--device", "cuda",
               "--epochs", "1", "--no-progress"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "no CUDA device" in err[0]
