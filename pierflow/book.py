"""Helpers for the notebooks: the shared header cell calls ``book.setup()``."""
from __future__ import annotations

import random

import numpy as np

from .config import quick

HEADER = """# pierflow: the shared header of every chapter
%matplotlib inline
import numpy as np
import matplotlib.pyplot as plt
import pierflow
from pierflow import book
book.setup()"""


def setup(seed: int = 0, verbose: bool = True) -> None:
    """Seed everything, set the figure style, and say whether quick mode is on."""
    random.seed(seed)
    np.random.seed(seed)
    try:
        import torch
        torch.manual_seed(seed)
    except ImportError:  # pragma: no cover
        pass
    import matplotlib.pyplot as plt
    plt.rcParams.update({"figure.figsize": (6.4, 4.4), "figure.dpi": 100, "axes.grid": True,
                         "grid.alpha": 0.3, "axes.spines.top": False, "axes.spines.right": False})
    if verbose:
        from . import __version__
        mode = "QUICK mode (PIERFLOW_QUICK=1): long loops are shrunk" if quick() else "full mode"
        print(f"pierflow {__version__} - {mode}")


def scale(full, small):
    """``full`` normally, ``small`` in quick mode (for loop sizes in notebook cells)."""
    return small if quick() else full
