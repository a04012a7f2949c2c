"""The registry of controllers: ``load_controller(name)`` builds any of them by name.

Names map to factories by dotted path, so that importing the registry imports no model code.
"""
from __future__ import annotations

import importlib

from .env.controller import Controller
from .errors import PierflowError

# ----------------------------------------------------------------------------------------
# registry
# ----------------------------------------------------------------------------------------
REGISTRY = {
    "goal": "pierflow.env.controller:GoToGoal",
    "mpc": "pierflow.expert.mpc:make_controller",
    "mpc-single-start": "pierflow.expert.mpc:make_single_start",
    "cbf": "pierflow.policies.cbf:make_controller",
    "cbf-half-margin": "pierflow.policies.cbf:make_half_margin",
    "bc": "pierflow.policies.bc:make_controller",
    "ddpm": "pierflow.policies.diffusion:make_ddpm",
    "ddim": "pierflow.policies.diffusion:make_ddim",
    "pierflow": "pierflow.policies.pierflow_controller:make_controller",
    "pierflow-fp32": "pierflow.policies.pierflow_controller:make_fp32",
    "pierflow-action-only": "pierflow.policies.pierflow_controller:make_action_only",
}
PAPER_CONTROLLERS = ("mpc", "cbf", "bc", "ddpm", "ddim", "pierflow")
# the learned controllers: their factories take ``backend=`` (``pierflow.policies.ort_backend.BACKENDS``);
# ``pierflow-fp32`` takes it and stays on torch (it is the float32 twin by definition)
LEARNED = ("bc", "ddpm", "ddim", "pierflow", "pierflow-fp32", "pierflow-action-only")


class UnknownControllerError(PierflowError, ValueError):
    """A controller name that is not in ``REGISTRY``; the message lists the valid ones."""


def load_controller(name: str, **kwargs) -> Controller:
    """The controller ``name`` (see ``REGISTRY``), with the reference weights in ``data/``.

    Keyword arguments go to the controller (e.g. ``checkpoint=``, ``M=``, ``k=``).
    """
    if name not in REGISTRY:
        raise UnknownControllerError(f"unknown controller {name!r}; choose from {', '.join(REGISTRY)}")
    module, attr = REGISTRY[name].split(":")
    return getattr(importlib.import_module(module), attr)(**kwargs)


def parse_names(text: str) -> list[str]:
    """``"pierflow,mpc"`` -> ``["pierflow", "mpc"]``, refusing unknown names."""
    names = [n.strip() for n in text.split(",") if n.strip()]
    bad = [n for n in names if n not in REGISTRY]
    if bad or not names:
        raise UnknownControllerError(f"unknown controller(s) {bad or text!r}; choose from {', '.join(REGISTRY)}")
    return names
