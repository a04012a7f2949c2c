"""Small statistics shared by the benchmark and latency reports."""
from __future__ import annotations

import math
import os
import platform

import numpy as np


def summarize_ms(values) -> dict:
    """``{"mean", "p50", "p95", "max"}`` of a list of milliseconds (rounded to microseconds)."""
    v = np.asarray(values, dtype=float)
    if v.size == 0:
        return {"mean": None, "p50": None, "p95": None, "max": None, "n": 0}
    r = lambda x: round(float(x), 4)  # noqa: E731
    return {"mean": r(v.mean()), "p50": r(np.percentile(v, 50)), "p95": r(np.percentile(v, 95)),
            "max": r(v.max()), "n": int(v.size)}


def wilson(successes: int, n: int, z: float = 1.959964) -> tuple[float, float]:
    """95 % Wilson score interval of a binomial proportion."""
    if n == 0:
        return (0.0, 1.0)
    p = successes / n
    den = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / den
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / den
    return (round(max(0.0, centre - half), 5), round(min(1.0, centre + half), 5))


def machine_info() -> dict:
    """What machine a measurement was taken on."""
    cpu = platform.processor() or ""
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    info = {"platform": platform.platform(), "python": platform.python_version(), "cpu": cpu,
            "cores": os.cpu_count()}
    try:
        import torch
        info.update(torch=torch.__version__, torch_threads=torch.get_num_threads(),
                    cuda=torch.cuda.is_available())
    except ImportError:  # pragma: no cover
        pass
    return info
