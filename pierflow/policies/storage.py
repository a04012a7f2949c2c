"""How a checkpoint's weights are stored on disk: as trained (float32), float16, or int8.

A PIER-Flow or BC network is three 1024-wide hidden layers, 9 MB in float32.  The broad models
(``reproduce --profile broad``) are shipped packed so that ``data/`` stays under 60 MB:

* ``int8``: each weight matrix ``W`` (out x in) is stored as ``q = round(W / s)`` in int8 with
  one float32 scale per output row, ``s_i = max_j |W_ij| / 127`` (symmetric, per channel); the
  error of a weight is at most ``s_i / 2``.  A quarter of the bytes.
* ``float16``: every floating tensor rounded to half precision.  Half of the bytes.

Small tensors (biases, the normaliser's statistics, the Fourier projection: fewer than
``MIN_PACKED`` numbers) stay float32.  ``load_checkpoint`` unpacks into float32, so a packed
model runs on every backend like any other; its results are the results of the packed weights
(``networks.pack_checkpoint`` records the largest weight change it made).  ``python -m pierflow
pack SRC --dtype int8 --out DST`` writes the packed checkpoint beside its source, which is not
touched.
"""
from __future__ import annotations

import torch

from ..errors import PierflowError

DTYPES = ("float32", "float16", "int8")
MIN_PACKED = 4096                 # tensors with fewer numbers stay float32
SCALE = ".__scale__"              # the key suffix of an int8 tensor's per-row scales


class StorageError(PierflowError, ValueError):
    """An unknown storage dtype, or a packed state dict that cannot be unpacked."""


def pack_state(state: dict, dtype: str) -> tuple[dict, float]:
    """``(packed state dict, largest absolute weight change)`` of a float32 state dict."""
    if dtype not in DTYPES:
        raise StorageError(f"unknown storage dtype {dtype!r}; choose from {', '.join(DTYPES)}")
    out, worst = {}, 0.0
    for name, t in state.items():
        t = t.detach().cpu().contiguous()
        if dtype == "float32" or not t.is_floating_point() or t.numel() < MIN_PACKED:
            out[name] = t
            continue
        if dtype == "float16":
            out[name] = t.half()
        else:
            rows = t.reshape(t.shape[0], -1)
            scale = (rows.abs().amax(dim=1) / 127.0).clamp_min(1e-12)
            out[name] = torch.round(rows / scale[:, None]).clamp(-127, 127).to(torch.int8).reshape(t.shape)
            out[name + SCALE] = scale.float()
        worst = max(worst, float((unpack_state({name: out[name], **_scale_of(out, name)})[name] - t).abs().max()))
    return out, worst


def _scale_of(state: dict, name: str) -> dict:
    key = name + SCALE
    return {key: state[key]} if key in state else {}


def unpack_state(state: dict) -> dict:
    """The float32 state dict of a packed one (a float32 one comes back as it is)."""
    out = {}
    for name, t in state.items():
        if name.endswith(SCALE):
            continue
        if t.dtype == torch.int8:
            if name + SCALE not in state:
                raise StorageError(f"int8 tensor {name!r} has no per-row scales ({name + SCALE!r})")
            scale = state[name + SCALE].float()
            out[name] = (t.reshape(t.shape[0], -1).float() * scale[:, None]).reshape(t.shape)
        else:
            out[name] = t.float() if t.is_floating_point() else t
    return out
