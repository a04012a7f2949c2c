"""The MPC expert: the finite-horizon NLP of Eq. (1), built once in CasADi, re-solved every step.

Eq. (1) of the paper, with the stage costs written out (the paper leaves J and J_T open)::

    min_{U, eps}  sum_{k=0}^{N-1} [ w_goal |p_k - g|^2 + w_u |u_k|^2 + w_du |u_k - u_{k-1}|^2 ]
                  + w_term |p_N - g|^2
                  + sum_{j=1}^{K} sum_{k=1}^{N} [ W_col eps_{j,k}^2 + W_lin eps_{j,k} ]
    s.t.  x_{k+1} = f_kin(x_k, u_k)                                   (Eq. 2, forward Euler)
          -V_MAX <= v_x,k, v_y,k <= V_MAX,   omega_k = 0               (zero commanded yaw rate)
          |p_k - p_obs,k^(j)|^2 + eps_{j,k} >= (R_rob + R_obs^(j) + d_safe)^2,   eps_{j,k} >= 0

* ``u_{-1}`` is the previously executed command, so the first step is smooth too.
* Obstacles move at constant velocity: ``p_obs,k = p_obs,0 + k dt v_obs`` (world frame).
* With omega^c = 0 the heading stays at the measured theta over the horizon, so Eq. (2) is
  linear in the commands: ``p_{k+1} = p_k + R(theta) u_k dt``.  The collision constraints are
  the only nonlinearity (non-convex: the robot may pass either side, hence multimodal data).
* ``eps`` are slacks: the NLP is feasible from any start (even inside a safety disc), and the
  paper's quadratic penalty W_col eps^2 is joined by a small linear term W_lin eps (our
  addition) which makes the penalty *exact*: when the constraints can be met, eps = 0.
* The constraint on p_0 is omitted (p_0 is measured, not decided; a slack there is a constant).

Stage-wise layout (what the ``fatrop`` solver needs to detect the OCP structure): the
decision vector is ``[z_0, u_0, e_0, z_1, u_1, e_1, ..., z_N]`` with stage state
``z_k = [p_x, p_y, u_{k-1,x}, u_{k-1,y}]`` (carrying the previous command makes the
Delta-u cost stage-local), control ``u_k`` (body frame) and slacks ``e_k`` (K, constraining
``p_{k+1}``, written through ``p_k + R u_k dt`` so that it stays inside stage k).  The
constraints are ordered the same way: [initial condition], stage-k collision rows, gap
``z_{k+1} - F(z_k, u_k) = 0``.

Warm start: the previous primal and dual solution shifted by one stage (the last stage
repeated); cold start: a straight, saturated go-to-goal guess.  The solver's own success flag
is checked on every solve; on failure the controller falls back to the shifted previous
plan, then to braking, and says so in ``Plan.info["fallback"]``.
"""
from __future__ import annotations

import time

import casadi as ca
import numpy as np

from .config import D_SAFE, DT, H, K, R_ROB, V_MAX
from .controller import Controller, Plan, View

# our weights (the paper gives none); chosen by the closed-loop runs reported in data/README.md
WEIGHTS = {"w_goal": 1.0, "w_term": 10.0, "w_u": 0.01, "w_du": 0.2, "W_col": 1e4, "W_lin": 10.0}
DUMMY_FAR = 100.0     # padded (absent) obstacles sit this far behind the robot, radius 0


class MPCSolver:
    """The parametric NLP of Eq. (1) and its solver, built once.

    ``solve(state, goal, obstacles, u_prev)`` with ``obstacles (K, 5)`` world
    ``[x, y, vx, vy, radius]`` returns a dict with the body-frame commands ``u (N, 2)``,
    predicted positions ``pred (N+1, 2)``, slacks ``eps (N, K)``, ``success``, ``status``,
    ``solve_ms`` (wall time of the solver call) and ``iters``.
    """

    def __init__(self, N: int = H, dt: float = DT, K_obs: int = K, solver: str = "fatrop",
                 warm_start: bool = True, weights: dict | None = None, max_iter: int = 100,
                 tol: float = 1e-6):
        if solver not in ("fatrop", "ipopt"):
            raise ValueError(f"solver must be 'fatrop' or 'ipopt', got {solver!r}")
        self.N, self.dt, self.K, self.solver_name = N, dt, K_obs, solver
        self.warm_start = warm_start
        self.w = dict(WEIGHTS, **(weights or {}))
        self._build(max_iter, tol)
        self.reset()

    # --------------------------------------------------------------------------------------
    def _build(self, max_iter: int, tol: float) -> None:
        N, Kk, dt, w = self.N, self.K, self.dt, self.w
        nz, nu = 4, 2
        # parameters: [x0, y0, theta, u_prev(2), goal(2), K x (x, y, vx, vy, radius)]
        p = ca.SX.sym("p", 7 + 5 * Kk)
        x0, y0, th, up, g = p[0], p[1], p[2], p[3:5], p[5:7]
        obs = [p[7 + 5 * j: 12 + 5 * j] for j in range(Kk)]
        c, s = ca.cos(th), ca.sin(th)
        w_parts, g_parts, eq, lbx, ubx, lbg, ubg = [], [], [], [], [], [], []
        J = 0
        self._gdyn, self._gcol = [], []

        def add(expr, equality, lo, hi):
            i0 = len(lbg)
            g_parts.append(expr)
            m = expr.numel()
            eq.extend([equality] * m)
            lbg.extend([lo] * m)
            ubg.extend([hi] * m)
            return np.arange(i0, i0 + m)

        z = ca.SX.sym("z0", nz)
        self._zidx, self._uidx, self._eidx = [], [], []
        n = 0
        for k in range(N + 1):
            w_parts.append(z)
            self._zidx.append(np.arange(n, n + nz))
            n += nz
            lbx += [-ca.inf] * nz
            ubx += [ca.inf] * nz
            pk = z[0:2]
            if k == N:
                J += w["w_term"] * ca.sumsqr(pk - g)
                break
            u = ca.SX.sym(f"u{k}", nu)
            e = ca.SX.sym(f"e{k}", Kk)
            w_parts += [u, e]
            self._uidx.append(np.arange(n, n + nu))
            n += nu
            self._eidx.append(np.arange(n, n + Kk))
            n += Kk
            lbx += [-V_MAX] * nu + [0.0] * Kk
            ubx += [V_MAX] * nu + [ca.inf] * Kk
            J += (w["w_goal"] * ca.sumsqr(pk - g) + w["w_u"] * ca.sumsqr(u)
                  + w["w_du"] * ca.sumsqr(u - z[2:4]) + w["W_col"] * ca.sumsqr(e) + w["W_lin"] * ca.sum1(e))
            # Eq. (2) with omega = 0: world velocity R(theta) u.  Stage-k rows, in fatrop's
            # order: the gap z_{k+1} = F(z_k, u_k) first, then the path rows of stage k.
            p_next = pk + dt * ca.vertcat(c * u[0] - s * u[1], s * u[0] + c * u[1])
            z_next = ca.SX.sym(f"z{k + 1}", nz)
            self._gdyn.append(add(z_next - ca.vertcat(p_next, u), True, 0.0, 0.0))
            if k == 0:   # initial condition: a path row of stage 0
                add(z - ca.vertcat(x0, y0, up), True, 0.0, 0.0)
            t_next = (k + 1) * dt
            rows = []
            for j in range(Kk):
                o = obs[j]
                d = p_next - (o[0:2] + t_next * o[2:4])
                rows.append(ca.sumsqr(d) + e[j] - (R_ROB + o[4] + D_SAFE) ** 2)
            self._gcol.append(add(ca.vertcat(*rows), False, 0.0, ca.inf))
            z = z_next
        self.nx, self.ng = n, len(lbg)
        self._lbx, self._ubx = np.array(lbx), np.array(ubx)
        self._lbg, self._ubg = np.array(lbg), np.array(ubg)
        nlp = {"x": ca.vertcat(*w_parts), "p": p, "f": J, "g": ca.vertcat(*g_parts)}
        if self.solver_name == "fatrop":
            opts = {"expand": True, "structure_detection": "auto", "equality": eq,
                    "print_time": False, "debug": False,
                    "fatrop": {"print_level": 0, "max_iter": max_iter, "tol": tol}}
            if self.warm_start:
                opts["fatrop"].update({"mu_init": 1e-3, "bound_push": 1e-6})
        else:
            opts = {"expand": True, "print_time": False,
                    "ipopt": {"print_level": 0, "sb": "yes", "max_iter": max_iter, "tol": tol}}
            if self.warm_start:
                opts["ipopt"].update({"warm_start_init_point": "yes", "mu_init": 1e-3,
                                      "warm_start_bound_push": 1e-6, "warm_start_mult_bound_push": 1e-6})
        self._solver = ca.nlpsol("mpc", self.solver_name, nlp, opts)
        # index maps for the one-stage shift of the warm start (the last stage repeated)
        self._shift_x = np.arange(self.nx)
        for k in range(N):
            self._shift_x[self._zidx[k]] = self._zidx[k + 1]
        for k in range(N - 1):
            self._shift_x[self._uidx[k]] = self._uidx[k + 1]
            self._shift_x[self._eidx[k]] = self._eidx[k + 1]
        self._shift_g = np.arange(self.ng)
        for k in range(N - 1):
            self._shift_g[self._gdyn[k]] = self._gdyn[k + 1]
            self._shift_g[self._gcol[k]] = self._gcol[k + 1]

    def reset(self) -> None:
        """Forget the previous solution (the next solve is cold-started)."""
        self._prev = None

    # --------------------------------------------------------------------------------------
    def params(self, state, goal, obstacles, u_prev) -> np.ndarray:
        obstacles = np.asarray(obstacles, dtype=float).reshape(-1, 5)
        if len(obstacles) != self.K:
            raise ValueError(f"MPCSolver was built for K={self.K} obstacles, got {len(obstacles)}")
        return np.concatenate([np.asarray(state, float)[:3], np.asarray(u_prev, float)[:2],
                               np.asarray(goal, float)[:2], obstacles.ravel()])

    def cold_guess(self, p: np.ndarray) -> np.ndarray:
        """A straight, saturated drive at the goal, rolled out with Eq. (2); slacks that fit."""
        x = np.zeros(self.nx)
        pos, th, up, g = p[0:2].copy(), p[2], p[3:5], p[5:7]
        c, s = np.cos(th), np.sin(th)
        obs = p[7:].reshape(self.K, 5)
        prev = up.copy()
        for k in range(self.N + 1):
            x[self._zidx[k]] = [pos[0], pos[1], prev[0], prev[1]]
            if k == self.N:
                break
            dw = g - pos
            db = np.array([c * dw[0] + s * dw[1], -s * dw[0] + c * dw[1]])
            u = np.clip(db / max(self.dt * self.N, 1e-9) * 2.0, -V_MAX, V_MAX)
            pos = pos + self.dt * np.array([c * u[0] - s * u[1], s * u[0] + c * u[1]])
            t = (k + 1) * self.dt
            d2 = np.sum((pos - (obs[:, :2] + t * obs[:, 2:4])) ** 2, axis=1)
            x[self._uidx[k]] = u
            x[self._eidx[k]] = np.maximum(0.0, (R_ROB + obs[:, 4] + D_SAFE) ** 2 - d2)
            prev = u
        return x

    def solve(self, state, goal, obstacles, u_prev) -> dict:
        p = self.params(state, goal, obstacles, u_prev)
        args = {"p": p, "lbx": self._lbx, "ubx": self._ubx, "lbg": self._lbg, "ubg": self._ubg}
        if self.warm_start and self._prev is not None:
            xw, lam_x, lam_g = self._prev
            args["x0"] = xw[self._shift_x]
            args["lam_x0"] = lam_x[self._shift_x]
            args["lam_g0"] = lam_g[self._shift_g]
        else:
            args["x0"] = self.cold_guess(p)
        t0 = time.perf_counter()
        sol = self._solver(**args)
        solve_ms = (time.perf_counter() - t0) * 1e3
        st = self._solver.stats()
        x = np.asarray(sol["x"]).ravel()
        ok = bool(st.get("success", False)) and np.all(np.isfinite(x))
        if ok and self.warm_start:
            self._prev = (x, np.asarray(sol["lam_x"]).ravel(), np.asarray(sol["lam_g"]).ravel())
        elif not ok:
            self._prev = None
        u = np.stack([x[i] for i in self._uidx])
        return {"u": u, "pred": np.stack([x[i[:2]] for i in self._zidx]),
                "eps": np.stack([x[i] for i in self._eidx]), "success": ok,
                "status": str(st.get("return_status", "")), "solve_ms": solve_ms,
                "iters": int(st.get("iter_count", -1)), "cost": float(sol["f"])}


def select_world_obstacles(view: View, K_obs: int = K) -> np.ndarray:
    """The K most threatening obstacles of a view, world frame ``(K, 5)`` ``[x, y, vx, vy, r]``.

    Uses the same selection as S_t (``view.threats``, see ``pierflow.observation``) mapped back
    to the world frame; absent ones become far dummies (DUMMY_FAR behind, radius 0, at rest).
    """
    st = np.asarray(view.state, float)
    th = st[2]
    c, s = np.cos(th), np.sin(th)
    rot = np.array([[c, -s], [s, c]])
    v_world = rot @ st[3:5]
    out = np.zeros((K_obs, 5))
    thr = np.asarray(view.threats, float)[:K_obs]
    for j in range(K_obs):
        if j >= len(thr) or thr[j, 4] <= 0.0:
            out[j] = [st[0] - DUMMY_FAR * c, st[1] - DUMMY_FAR * s, 0.0, 0.0, 0.0]
            continue
        out[j, 0:2] = st[0:2] + rot @ thr[j, 0:2]
        out[j, 2:4] = rot @ thr[j, 2:4] + v_world
        out[j, 4] = thr[j, 4]
    return out


class MPCController(Controller):
    """The MPC expert behind the controller interface; replans every control step.

    ``plan(view)`` returns the optimal chunk ``(H, 3)`` (body frame ``[v_x, v_y, 0]``) and
    ``info = {"status", "solve_ms", "fallback": None | "shifted" | "brake", "slack_max",
    "pred": (N+1, 3) predicted world poses, "iters", "obstacles": the K used}``.
    """

    name = "mpc"
    learned = False
    execute_steps = 1

    def __init__(self, solver: str = "fatrop", warm_start: bool = True, weights: dict | None = None,
                 N: int = H, dt: float = DT, max_shift: int = H // 2, **solver_kw):
        self.nlp = MPCSolver(N=N, dt=dt, solver=solver, warm_start=warm_start, weights=weights, **solver_kw)
        self.N, self.dt = N, dt
        self.max_shift = max_shift
        self.reset()

    def reset(self, scenario=None) -> None:
        self.nlp.reset()
        self._last_chunk, self._age = None, 0

    def plan(self, view: View) -> Plan:
        obstacles = select_world_obstacles(view, self.nlp.K)
        res = self.nlp.solve(view.state, view.goal, obstacles, view.u_prev)
        th = float(view.state[2])
        fallback = None
        if res["success"]:
            chunk = np.zeros((self.N, 3))
            chunk[:, :2] = np.clip(res["u"], -V_MAX, V_MAX)
            self._last_chunk, self._age = chunk, 0
        elif self._last_chunk is not None and self._age + 1 <= self.max_shift:
            # the previous optimal plan, shifted by the steps executed since it was computed
            self._age += 1
            chunk = np.concatenate([self._last_chunk[self._age:],
                                    np.repeat(self._last_chunk[-1:], self._age, axis=0)])
            fallback = "shifted"
        else:
            chunk = np.zeros((self.N, 3))
            fallback = "brake"
            self._last_chunk = None
        pred = np.column_stack([res["pred"], np.full(self.N + 1, th)])
        info = {"status": res["status"], "solve_ms": res["solve_ms"], "fallback": fallback,
                "slack_max": float(np.max(res["eps"])) if res["success"] else float("nan"),
                "pred": pred, "iters": res["iters"], "obstacles": obstacles, "cost": res["cost"]}
        return Plan(chunk=chunk, t=float(view.t), dt=self.dt, info=info)


def make_controller(**kwargs) -> MPCController:
    """Registry factory (``load_controller("mpc", solver="ipopt", warm_start=False)``)."""
    kwargs.pop("checkpoint", None)   # the MPC has no weights
    return MPCController(**kwargs)
