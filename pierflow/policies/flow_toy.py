"""Rectified flow on a 2-D toy with two modes (notebook 04): the same maths as ``flow.py``, tiny.

Data ``x_1`` comes from two well separated Gaussian blobs; the noise is ``x_0 ~ N(0, I)``.
A small MLP ``v(x, tau)`` is trained with the flow-matching loss of Eq. (5) on the straight
interpolation ``x_tau = (1 - tau) x_0 + tau x_1`` (tau = 0 noise, tau = 1 data).

Facts the notebook shows with it:

* **Regression averages the modes.** The minimiser of ``E ||f - x_1||^2`` is the mean
  ``E[x_1]``, which lies between the blobs, where there is no data.
* **One Euler step from tau = 0 is the mean too.** At ``tau = 0`` the noise says nothing
  about which blob it is paired with, so the best ``v(x_0, 0) = E[x_1] - x_0`` and
  ``x_0 + v(x_0, 0) = E[x_1]`` for every ``x_0``. Many small steps follow the curved ODE
  and do reach the modes.
* **Reflow straightens the paths.** Retraining on the pairs ``(x_0, ODE(x_0))`` that the first
  flow produced (Liu et al.'s "rectification") gives paths that hardly cross, and then one
  step lands on the modes.

PIER-Flow is conditional: S_t usually decides the mode (pass left or right), so its
``p(A | S_t)`` is mostly unimodal and a single step from the fixed latent bank is a good
action. Where it is not, the latent bank and the selector pick between candidates.
"""
from __future__ import annotations

import numpy as np
import torch
from torch import nn

MODES = np.array([[-2.0, 1.0], [2.0, 1.0]])
MODE_STD = 0.25


def two_modes(n: int, seed: int = 0, modes=MODES, std: float = MODE_STD) -> np.ndarray:
    """``n`` points ``(n, 2)``: half from each blob, in random order."""
    rng = np.random.default_rng(seed)
    which = rng.integers(0, len(modes), n)
    return (np.asarray(modes)[which] + std * rng.standard_normal((n, 2))).astype(np.float32)


class ToyField(nn.Module):
    """``v(x, tau)``: ``[x (2), tau (1)] -> 2`` through three SiLU layers of ``width`` units."""

    def __init__(self, width: int = 128):
        super().__init__()
        self.mlp = nn.Sequential(nn.Linear(3, width), nn.SiLU(), nn.Linear(width, width), nn.SiLU(),
                                 nn.Linear(width, width), nn.SiLU(), nn.Linear(width, 2))

    def forward(self, x: torch.Tensor, tau: torch.Tensor) -> torch.Tensor:
        return self.mlp(torch.cat([x, tau.reshape(-1, 1).expand(x.shape[0], 1)], -1))


def train_flow(steps: int = 2000, batch: int = 512, lr: float = 2e-3, seed: int = 0, pairs=None,
               width: int = 128) -> tuple[ToyField, list]:
    """Flow matching (Eq. 5) on the toy; ``pairs=(x0, x1)`` arrays trains on fixed couplings (reflow).

    Returns the field and the loss of every step.
    """
    torch.manual_seed(seed)
    gen = np.random.default_rng(seed)
    field = ToyField(width)
    opt = torch.optim.Adam(field.parameters(), lr=lr)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, steps, eta_min=lr * 0.05)
    losses = []
    for i in range(steps):
        if pairs is None:
            x1 = torch.from_numpy(two_modes(batch, seed=int(gen.integers(1 << 31))))
            x0 = torch.randn(batch, 2)
        else:
            idx = torch.from_numpy(gen.integers(0, len(pairs[0]), batch))
            x0, x1 = torch.as_tensor(pairs[0])[idx], torch.as_tensor(pairs[1])[idx]
        tau = torch.rand(batch)
        xt = (1 - tau[:, None]) * x0 + tau[:, None] * x1
        loss = ((field(xt, tau) - (x1 - x0)) ** 2).sum(-1).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
        sched.step()
        losses.append(float(loss.detach()))
    return field.eval(), losses


@torch.no_grad()
def euler(field: ToyField, x0, k: int = 1) -> np.ndarray:
    """The Euler path ``(k + 1, n, 2)`` of ``dx/dtau = v(x, tau)`` from ``x0`` at tau = 0 to tau = 1."""
    x = torch.as_tensor(np.asarray(x0, dtype=np.float32))
    path = [x.numpy().copy()]
    for i in range(k):
        x = x + field(x, torch.full((x.shape[0],), i / k)) / k
        path.append(x.numpy().copy())
    return np.stack(path)


def regression_answer(n: int = 20000, seed: int = 0) -> np.ndarray:
    """What least-squares regression with no input returns: the data mean (between the modes)."""
    return two_modes(n, seed).mean(0)


def mode_distance(points) -> np.ndarray:
    """Distance of each point to the nearest mode centre (small = on a mode)."""
    d = np.linalg.norm(np.asarray(points)[:, None, :] - MODES[None], axis=-1)
    return d.min(-1)


def straightness(path) -> float:
    """Mean of ``|x_1 - x_0| / sum |x_{i+1} - x_i|`` over points: 1 for perfectly straight paths."""
    seg = np.linalg.norm(np.diff(path, axis=0), axis=-1).sum(0)
    chord = np.linalg.norm(path[-1] - path[0], axis=-1)
    return float(np.mean(chord / np.maximum(seg, 1e-9)))
