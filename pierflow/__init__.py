"""pierflow: PIER-Flow, physics-informed efficient rectified flow for mobile robot navigation.

The package follows the data flow of the book: ``scenarios`` -> ``sim`` -> ``observation`` ->
a controller (``mpc``, ``cbf``, ``bc``, ``diffusion``, ``policy``) -> chunks executed by the
simulator; ``collect`` / ``train`` / ``bench`` / ``deploy`` build on these.
"""
from .config import DT, OBS_DIM, E, H, K, M  # noqa: F401
from .controller import Controller, Plan, View, load_controller  # noqa: F401

__version__ = "0.1.0"
