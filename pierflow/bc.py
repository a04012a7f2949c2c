"""The BC-MLP baseline: behaviour cloning by regression of the whole chunk (Sec. V-B, "BC-MLP").

The same backbone as PIER-Flow (three 1024-unit SiLU layers, ``pierflow.networks``) with no
noise input and no time input maps the normalised S_t straight to the scaled chunk:

    A_hat(S_t) = MLP(norm(S_t)) in R^60,     L_BC = || A_hat(S_t) - gamma_scale A* ||^2 / 60

(mean squared error on the same representation ``gamma_scale * A`` the flow is trained on).
Regression fits the conditional *mean* of the expert's chunks: where the expert passes an
obstacle left in some demonstrations and right in others, BC answers with their average,
which may drive straight into the obstacle (mode averaging; notebook 07).

``BCController`` runs it behind the controller interface: one forward per decision (batched
over episodes in ``plan_batch``), chunk divided by ``gamma_scale`` and clipped to the chassis
limits, first ``E = 2`` commands executed.
"""
from __future__ import annotations

import numpy as np
import torch

from .config import DATA_DIR, GAMMA_SCALE, V_MAX, W_MAX, E, H
from .controller import Controller, Plan, View
from .networks import ConditionalMLP, PolicyModel, load_checkpoint

LIMITS = np.array([V_MAX, V_MAX, W_MAX], dtype=np.float32)


def default_checkpoint(name: str):
    return DATA_DIR / "checkpoints" / name


class BCPolicy(PolicyModel):
    """Behaviour cloning: ``MLP(S_t) -> gamma_scale * A`` with an MSE loss (no noise, no time)."""

    kind = "bc"

    def __init__(self, gamma_scale: float = GAMMA_SCALE, **arch):
        super().__init__()
        self.gamma_scale = float(gamma_scale)
        self.net = ConditionalMLP(x_dim=0, timed=False, **arch)
        self._arch = arch

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        """The scaled chunk ``(B, 60)`` for raw observations ``(B, 24)``."""
        return self.net(obs)

    def compute_loss(self, obs, actions):
        """MSE between the predicted and the expert scaled chunk; ``(loss, {"bc", "total"})``."""
        target = self.gamma_scale * actions.reshape(actions.shape[0], -1)
        loss = torch.mean((self.net(obs) - target) ** 2)
        val = float(loss.detach())
        return loss, {"bc": val, "total": val}

    @torch.inference_mode()
    def sample(self, obs, **kwargs) -> torch.Tensor:
        """Unscaled chunks ``(B, H, 3)`` (BC is deterministic; keywords are ignored)."""
        obs = torch.as_tensor(obs, dtype=torch.float32)
        return (self.net(obs) / self.gamma_scale).reshape(obs.shape[0], H, 3)

    def config(self) -> dict:
        return {"kind": self.kind, "gamma_scale": self.gamma_scale, **self._arch}


class BCController(Controller):
    """BC-MLP behind the controller interface: one network forward per decision."""

    name = "bc"
    learned = True

    def __init__(self, model: BCPolicy, execute_steps: int = E):
        self.model = model.eval()
        self.network = model.net
        self.execute_steps = int(execute_steps)
        self._inv_scale = 1.0 / model.gamma_scale

    def _obs(self, view: View) -> torch.Tensor:
        return torch.from_numpy(np.asarray(view.obs, dtype=np.float32).reshape(-1, view.obs.shape[-1]))

    def plan_batch(self, view: View) -> np.ndarray:
        with torch.inference_mode():
            out = self.network(self._obs(view))
        chunk = out.numpy().reshape(-1, H, 3) * self._inv_scale
        return np.clip(chunk, -LIMITS, LIMITS)

    def plan(self, view: View) -> Plan:
        return Plan(chunk=self.plan_batch(view)[0], t=float(view.t), info={})

    def network_forward(self, view: View):
        with torch.inference_mode():
            return self.network(self._obs(view))


def make_controller(checkpoint=None, **kwargs) -> BCController:
    """``load_controller("bc")``: the reference weights ``data/checkpoints/bc`` unless ``checkpoint``."""
    model, _ = load_checkpoint(checkpoint or default_checkpoint("bc"), expect_kind="bc")
    return BCController(model, **kwargs)
