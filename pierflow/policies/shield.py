"""The safety filter: any controller, with every executed command made safe at the chassis rate.

Why PIER-Flow needs one (chapter 06).  The velocity field that flow matching learns is, at
``tau = 0``, ``v*(z_0, 0, S) = E[z_1 | S] - z_0`` (Eq. 4-5 at their minimiser), so one Euler step
``z_1 = z_0 + v(z_0, 0, S)`` sends every latent of the bank to the same point ``E[A | S]``: the M
candidates of Eq. (10) are one chunk, and the feasibility selector has nothing to choose
between.  The collisions that remain are the ones the conditional mean makes.

What it does.  ``Shield`` wraps a controller and keeps its chunk, its replanning rate
(``execute_steps``) and its backend.  The episode runners (``pierflow.env.sim``) hand each command
of the chunk, at the 20 Hz step where it is executed, to ``filter_commands`` with the robot's state
and the obstacles the controller perceives at that instant; the filter returns the command closest
to it that satisfies the control-barrier rows of the CBF baseline (``cbf.barrier_rows`` and the
CBF's QP, ``CBFController.filter``; one QP in the package):

    min_u |u - u_chunk|^2   s.t.   n_i^T u >= n_i^T v_o,i - alpha h_i / (2 |d_i|),   |u| <= V_MAX,

with ``h_i = |d_i|^2 - (R_rob + R_i + margin)^2``.  It is minimally invasive: a command that
already satisfies every row (after the chassis' own saturation) passes unchanged, and
``omega`` is never touched.  When the rows cannot all hold, the CBF's relaxed QP brakes.

Non-finite input never reaches the chassis: a view with a non-finite observation is answered by
a stopping chunk without asking the wrapped controller, and a non-finite command is replaced by a
stop; both are counted (``stops``).  The filter counts what it does in each episode the runners
name (``episode``): the commands it changed and the size of each change in m/s (``filter_record``),
which the benchmark reports beside the row.

The filter is a function of one row's state, obstacles and command, so lockstep batches and
episode-by-episode runs give the same commands (``tests/test_shield.py``).
"""
from __future__ import annotations

import math

import numpy as np

from ..config import CMD_LIMITS, R_ROB, H
from ..env.controller import Controller, Plan, View
from ..env.sim import saturate
from .cbf import CBFController, barrier_rows, closing_rate

# chosen on the val family by the rule in data/README.md ("The safety filter's settings")
DEFAULTS = {"margin": 0.05, "alpha": 8.0}


def settings_for(name: str) -> dict:
    """The filter settings of the controller ``name`` (unshielded): its shielded row's in the registry
    (``ControllerSpec.settings``), else ``DEFAULTS``."""
    from ..registry import filter_settings
    return filter_settings(name) or dict(DEFAULTS)


class Shield(Controller):
    """``inner`` behind the safety filter; the name is ``<inner>-shielded``.

    ``margin`` [m] inflates each obstacle inside the barrier ``h``; ``alpha`` [1/s] is the barrier
    condition's class-K gain (smaller: keeps farther away, earlier); ``kappa`` [s/m] lowers it for an
    obstacle that closes on the robot (``cbf.closing_rate``; 0: one rate for all); ``max_constraints``
    obstacles (the nearest in ``h``) enter the QP.
    """

    filters = True

    def __init__(self, inner: Controller, margin: float = DEFAULTS["margin"], alpha: float = DEFAULTS["alpha"],
                 max_constraints: int = 8, kappa: float = 0.0):
        self.inner = inner
        self.name = f"{inner.name}-shielded"
        self.learned = inner.learned
        self.execute_steps = inner.execute_steps
        self.lockstep_exact = inner.lockstep_exact
        self.margin, self.alpha, self.kappa = float(margin), float(alpha), float(kappa)
        if not (self.kappa >= 0.0 and math.isfinite(self.kappa)):
            raise ValueError(f"the filter's kappa must be a finite rate >= 0 s/m, got {kappa!r}")
        self.qp = CBFController(alpha=self.alpha, margin=self.margin, max_constraints=max_constraints)
        self.stops = 0          # non-finite views or commands answered by a stop
        self.counts: dict = {}  # per episode, what the filter did to its executed commands (``_count``)

    def __getattr__(self, attr):
        # backend, checkpoint_config, M, k, ... of the wrapped controller
        if attr == "inner":
            raise AttributeError(attr)
        return getattr(self.inner, attr)

    @property
    def settings(self) -> dict:
        out = {"margin": self.margin, "alpha": self.alpha, "max_constraints": self.qp.m}
        return dict(out, kappa=self.kappa) if self.kappa else out

    def reset(self, scenario=None) -> None:
        self.inner.reset(scenario)
        self.counts = {}

    def plan(self, view: View) -> Plan:
        """The wrapped controller's plan; a stopping chunk when the view is not finite."""
        if not _finite_view(view):
            self.stops += 1
            return Plan(chunk=np.zeros((H, 3)), t=float(np.nan_to_num(view.t)), info={"shield": "stop"})
        return self.inner.plan(view)

    def plan_batch(self, view: View) -> np.ndarray:
        ok = np.array([_finite_view(view.item(i)) for i in range(len(view))])
        chunks = np.zeros((len(view), H, 3))
        if ok.all():
            return np.asarray(self.inner.plan_batch(view))
        self.stops += int((~ok).sum())
        if ok.any():
            chunks[ok] = self.inner.plan_batch(view.rows(np.flatnonzero(ok)))
        return chunks

    def filter_command(self, state, obstacles, mask, u) -> np.ndarray:
        """One command ``u (3,)`` made safe for the world ``state`` and perceived ``obstacles``."""
        u = np.asarray(u, dtype=float)
        if not (np.all(np.isfinite(u)) and np.all(np.isfinite(state))):
            self.stops += 1
            return np.zeros(3)
        u = saturate(u)
        n, rhs, _ = barrier_rows(state, obstacles, mask, self.margin, self.alpha, self.kappa)
        if not len(rhs):
            return u
        v, _ = self.qp.filter(u[:2], n, rhs)
        return np.array([v[0], v[1], u[2]])

    def filter_commands(self, state, obstacles, mask, u, episode=None, cap: bool = False) -> np.ndarray:
        """``filter_command`` for a batch of rows, counted per episode when ``episode`` names each row's.

        ``cap`` scales a filtered command down to the chunk's speed: the deployment asks for it when
        perception is stale, as the filter must not speed the robot up on obstacles it no longer sees.
        A row's answer never depends on the rows beside it."""
        u = np.asarray(u, dtype=float)
        safe = np.array(self._filtered(state, obstacles, mask, u), dtype=float)
        if not (cap or episode is not None):
            return safe
        base = saturate(u)
        over = np.zeros(len(u), bool)
        if cap:
            speed, limit = np.linalg.norm(safe[:, :2], axis=1), np.linalg.norm(base[:, :2], axis=1)
            over = speed > limit
            safe[over, :2] *= (limit[over] / speed[over])[:, None]
        if episode is not None:
            self._count(np.atleast_1d(episode), u, base, safe, over)
        return safe

    def _count(self, episodes, u, base, safe, capped) -> None:
        """Add one executed command per row to its episode's counts: changed or not (against the
        saturated chunk command), the size of the change in m/s, a stop for non-finite input, a cap.
        The counts are arrays indexed by episode (the runners number a batch's episodes 0..N-1)."""
        episodes = np.asarray(episodes, int)
        size = int(episodes.max()) + 1 if episodes.size else 0
        have = len(self.counts.get("commands", ()))
        if size > have:
            self.counts = {k: np.concatenate([self.counts.get(k, np.zeros(0)), np.zeros(size - have)])
                           for k in COUNTS}
        c = self.counts
        dv = np.linalg.norm(safe[:, :2] - base[:, :2], axis=1)
        c["commands"][episodes] += 1
        c["changed"][episodes] += np.any(np.abs(safe - base) > 1e-9, axis=1)
        c["dv_sum"][episodes] += dv
        c["dv_max"][episodes] = np.maximum(c["dv_max"][episodes], dv)
        c["stops"][episodes] += ~np.all(np.isfinite(u), axis=1)
        c["capped"][episodes] += capped

    def filter_record(self, episode: int) -> dict | None:
        """What the filter did in ``episode`` since the last ``reset``: executed commands, those it
        changed, its stops, the sum and largest change in m/s, and the capped commands when the cap
        acted; ``None`` when it filtered nothing there."""
        i = int(episode)
        if i >= len(self.counts.get("commands", ())) or not self.counts["commands"][i]:
            return None
        f = {k: float(v[i]) for k, v in self.counts.items()}
        rec = {"commands": int(f["commands"]), "changed": int(f["changed"]), "stops": int(f["stops"]),
               "dv_sum": round(f["dv_sum"], 6), "dv_max": round(f["dv_max"], 6)}
        if f["capped"]:
            rec["capped"] = int(f["capped"])        # the deployment's stale-perception cap acted
        return rec

    def _filtered(self, state, obstacles, mask, u) -> np.ndarray:
        """The safe commands of a batch.  Rows whose saturated command satisfies every barrier row
        with room to spare (``_clear``, vectorised) pass unchanged, as the QP would return them; the
        rest go through ``filter_command`` one by one."""
        if len(u) == 1:            # one robot at 20 Hz: the same test in plain floats, without numpy's overhead
            row = u[0].tolist()
            if all(map(math.isfinite, row)):
                sat = [max(-lim, min(lim, v)) for v, lim in zip(row, CMD_LIMITS)]     # = saturate(u)
                if _clear_one(state[0], obstacles[0], mask[0], sat, self.margin, self.alpha, self.kappa):
                    return np.array([sat])
            return self.filter_command(state[0], obstacles[0], mask[0], u[0])[None]
        out = saturate(u)
        todo = ~_clear(np.asarray(state, float), np.asarray(obstacles, float), np.asarray(mask, bool), out,
                       self.margin, self.alpha, self.kappa)
        todo |= ~np.all(np.isfinite(u), axis=1)
        for i in np.flatnonzero(todo):
            out[i] = self.filter_command(state[i], obstacles[i], mask[i], u[i])
        return out

    def network_forward(self, view: View):
        return self.inner.network_forward(view)

    def __repr__(self) -> str:
        rate = f", kappa={self.kappa:g} s/m" if self.kappa else ""
        return f"<Shield margin={self.margin:g} m, alpha={self.alpha:g}/s{rate} around {self.inner!r}>"


COUNTS = ("commands", "changed", "dv_sum", "dv_max", "stops", "capped")   # per episode (``Shield._count``)


def _clear(state, obstacles, mask, u, margin: float, alpha: float, kappa: float = 0.0,
           slack: float = 1e-7) -> np.ndarray:
    """Rows ``(N,)`` whose command ``u`` meets every barrier row of ``cbf.barrier_rows`` by more
    than ``slack`` (so the QP would return it as it is); the same rows, vectorised over N x n."""
    if obstacles.shape[1] == 0:
        return np.isfinite(state).all(axis=1)
    c, s = np.cos(state[:, 2])[:, None], np.sin(state[:, 2])[:, None]
    wx, wy = state[:, None, 0] - obstacles[..., 0], state[:, None, 1] - obstacles[..., 1]
    dx, dy = c * wx + s * wy, -s * wx + c * wy                          # body frame
    vx, vy = c * obstacles[..., 2] + s * obstacles[..., 3], -s * obstacles[..., 2] + c * obstacles[..., 3]
    dist = np.maximum(np.sqrt(dx * dx + dy * dy), 1e-9)
    h = dist * dist - (R_ROB + obstacles[..., 4] + margin) ** 2
    closing = (dx * vx + dy * vy) / dist
    rhs = closing - closing_rate(alpha, kappa, closing) * h / (2.0 * dist)
    lhs = (dx * u[:, None, 0] + dy * u[:, None, 1]) / dist
    ok = (lhs >= rhs + slack) | ~mask
    return ok.all(axis=1) & np.isfinite(state).all(axis=1)


def _clear_one(state, obstacles, mask, u, margin: float, alpha: float, kappa: float = 0.0,
               slack: float = 1e-7) -> bool:
    """``_clear`` for one row, in Python floats.  It may round differently from the vectorised test
    by a few ulps, but a row within ``slack`` of a barrier goes to the QP either way, and the QP
    returns a command that meets every row unchanged, so both give the same command."""
    x, y, th = float(state[0]), float(state[1]), float(state[2])
    if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(th)):
        return False
    c, s = math.cos(th), math.sin(th)
    ux, uy = float(u[0]), float(u[1])
    for (ox, oy, ovx, ovy, r), real in zip(obstacles.tolist(), mask.tolist()):
        if not real:
            continue
        wx, wy = x - ox, y - oy
        dx, dy = c * wx + s * wy, -s * wx + c * wy
        dist = max(math.sqrt(dx * dx + dy * dy), 1e-9)
        h = dist * dist - (R_ROB + r + margin) ** 2
        vx, vy = c * ovx + s * ovy, -s * ovx + c * ovy
        closing = (dx * vx + dy * vy) / dist
        rate = alpha / (1.0 + kappa * max(closing, 0.0)) if kappa else alpha
        if (dx * ux + dy * uy) / dist < closing - rate * h / (2.0 * dist) + slack:
            return False
    return True


def _finite_view(view: View) -> bool:
    return bool(np.all(np.isfinite(view.obs)) and np.all(np.isfinite(view.state)))


def wrap(inner: Controller, margin: float = DEFAULTS["margin"], alpha: float = DEFAULTS["alpha"],
         max_constraints: int = 8, kappa: float = 0.0) -> Shield:
    """``load_controller(name, shield=True or {settings})``: ``inner`` behind the filter (``DEFAULTS``;
    ``load_controller`` passes ``settings_for(name)``)."""
    return Shield(inner, margin=margin, alpha=alpha, max_constraints=max_constraints, kappa=kappa)
