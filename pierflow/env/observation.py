"""The 24-d egocentric observation S_t of Eq. (3).

    S_t = [ s_goal (3), s_ego (3), o^(1) (5), o^(2) (5), o^(3) (5), u_{t-1} (3) ]

* ``s_goal = [d_g, cos a_g, sin a_g]``: distance and body-frame bearing of the goal.
* ``s_ego  = [v_x, v_y, omega]``: the robot's body velocity.
* ``o^(j)  = [d_s, cos a, sin a, v_x,rel, v_y,rel]``: surface distance
  ``|p_o - p| - R_rob - R_o``, body-frame bearing, and the obstacle's velocity relative to the
  robot, rotated into the body frame.
* ``u_{t-1}``: the previously executed command (short-term intention memory, Sec. III-A).

**Most threatening (our rule, the paper does not give one).** For every obstacle we predict
the constant-velocity closest approach within the next chunk (1 s): with relative position
``r`` and velocity ``v_r``, ``t* = clip(-r.v_r / |v_r|^2, 0, 1 s)`` and
``d* = |r + v_r t*| - R_rob - R_o``.  The K = 3 obstacles with the smallest ``d*`` are kept,
nearest first; ties break on the current surface distance.

**Dummies.** Missing obstacles (fewer than K in view) are encoded as
``[DUMMY_DIST = 5 m, cos = -1, sin = 0, 0, 0]``: far away, straight behind, at rest.

Everything is computed in the body frame, so rotating or translating the whole world leaves
S_t unchanged.  ``observe`` works on numpy arrays and ``observe_torch`` on torch tensors with
the same code path (``_observe``); both are batched.
"""
from __future__ import annotations

import numpy as np

from ..config import DT, DUMMY_DIST, OBS_DIM, R_ROB, H, K

HORIZON_S = H * DT
DUMMY_FEATURE = (DUMMY_DIST, -1.0, 0.0, 0.0, 0.0)
DUMMY_BODY = (-(DUMMY_DIST + R_ROB), 0.0, 0.0, 0.0, 0.0)

# slices of S_t, for readers and plots
GOAL = slice(0, 3)
EGO = slice(3, 6)
OBSTACLES = slice(6, 6 + 5 * K)
PREV_U = slice(6 + 5 * K, OBS_DIM)
FEATURE_NAMES = (["d_g", "cos a_g", "sin a_g", "v_x", "v_y", "omega"]
                 + [f"{n}^{j + 1}" for j in range(K) for n in ("d_s", "cos a", "sin a", "v_rel,x", "v_rel,y")]
                 + ["u_x(t-1)", "u_y(t-1)", "u_w(t-1)"])


class _NP:
    cos, sin, sqrt, clip, minimum = np.cos, np.sin, np.sqrt, np.clip, np.minimum
    stack = staticmethod(lambda xs, axis: np.stack(xs, axis=axis))
    cat = staticmethod(lambda xs, axis: np.concatenate(xs, axis=axis))
    where = staticmethod(np.where)
    argsort = staticmethod(lambda a, axis: np.argsort(a, axis=axis, kind="stable"))
    take = staticmethod(lambda a, idx, axis: np.take_along_axis(a, idx, axis=axis))
    full_like = staticmethod(lambda a, v: np.full_like(a, v))
    repeat5 = staticmethod(lambda idx: np.repeat(idx[..., None], 5, -1))
    const = staticmethod(lambda row, like: np.asarray(row, dtype=like.dtype))
    inf = np.inf


def _torch_ns():
    import torch

    class _T:
        cos, sin, sqrt, minimum = torch.cos, torch.sin, torch.sqrt, torch.minimum
        clip = staticmethod(lambda a, lo, hi: torch.clamp(a, lo, hi))
        stack = staticmethod(lambda xs, axis: torch.stack(xs, dim=axis))
        cat = staticmethod(lambda xs, axis: torch.cat(xs, dim=axis))
        where = staticmethod(torch.where)
        argsort = staticmethod(lambda a, axis: torch.argsort(a, dim=axis, stable=True))
        take = staticmethod(lambda a, idx, axis: torch.gather(a, axis, idx))
        full_like = staticmethod(lambda a, v: torch.full_like(a, v))
        repeat5 = staticmethod(lambda idx: idx[..., None].expand(*idx.shape, 5))
        const = staticmethod(lambda row, like: like.new_tensor(row))
        inf = float("inf")
    return _T


def _relative(xp, state, obstacles):
    """The world -> body rotation of ``state`` and every obstacle's world-frame position and
    velocity relative to the robot: ``(to_body, rx, ry, vrx, vry)``."""
    th = state[..., 2]
    c, s = xp.cos(th), xp.sin(th)

    def to_body(vx, vy):  # world -> body rotation, broadcast over trailing obstacle axis
        cc, ss = c[..., None] if vx.ndim > c.ndim else c, s[..., None] if vx.ndim > s.ndim else s
        return cc * vx + ss * vy, -ss * vx + cc * vy

    vwx = c * state[..., 3] - s * state[..., 4]
    vwy = s * state[..., 3] + c * state[..., 4]
    rx = obstacles[..., 0] - state[..., None, 0]
    ry = obstacles[..., 1] - state[..., None, 1]
    vrx = obstacles[..., 2] - vwx[..., None]
    vry = obstacles[..., 3] - vwy[..., None]
    return to_body, rx, ry, vrx, vry


def _observe(xp, state, goal, obstacles, mask, u_prev):
    to_body, rx, ry, vrx, vry = _relative(xp, state, obstacles)
    # goal
    gx, gy = to_body(goal[..., 0] - state[..., 0], goal[..., 1] - state[..., 1])
    d_g = xp.sqrt(gx * gx + gy * gy)
    safe = xp.where(d_g > 1e-9, d_g, d_g * 0 + 1.0)
    goal_f = xp.stack([d_g, xp.where(d_g > 1e-9, gx / safe, gx * 0 + 1.0), gy / safe], -1)
    rad = obstacles[..., 4]
    dist = xp.sqrt(rx * rx + ry * ry)
    d_s = dist - R_ROB - rad
    vv = vrx * vrx + vry * vry
    t_star = xp.clip(-(rx * vrx + ry * vry) / (vv + 1e-9), 0.0, HORIZON_S)
    cx, cy = rx + vrx * t_star, ry + vry * t_star
    d_star = xp.sqrt(cx * cx + cy * cy) - R_ROB - rad
    score = xp.where(mask, d_star + 1e-3 * d_s, xp.full_like(d_star, xp.inf))
    bx, by = to_body(rx, ry)
    bvx, bvy = to_body(vrx, vry)
    dsafe = xp.where(dist > 1e-9, dist, dist * 0 + 1.0)
    feat = xp.stack([d_s, bx / dsafe, by / dsafe, bvx, bvy], -1)               # (..., n, 5)
    body = xp.stack([bx, by, bvx, bvy, rad], -1)                               # (..., n, 5)
    order = xp.argsort(score, -1)[..., :K]
    sel_score = xp.take(score, order, -1)
    idx5 = xp.repeat5(order)
    feat = xp.take(feat, idx5, -2)
    body = xp.take(body, idx5, -2)
    absent = (sel_score == xp.inf)[..., None]
    feat = xp.where(absent, feat * 0 + xp.const(DUMMY_FEATURE, feat), feat)
    body = xp.where(absent, body * 0 + xp.const(DUMMY_BODY, body), body)
    obs = xp.cat([goal_f, state[..., 3:6], feat.reshape(*feat.shape[:-2], 5 * K), u_prev], -1)
    return obs, body


def _prep_np(state, goal, obstacles, mask, u_prev):
    state = np.asarray(state, dtype=float)
    goal = np.broadcast_to(np.asarray(goal, dtype=float), state.shape[:-1] + (3,))
    obstacles = np.asarray(obstacles, dtype=float)
    if obstacles.size == 0:
        obstacles = np.zeros(state.shape[:-1] + (0, 5))
    obstacles = np.broadcast_to(obstacles, state.shape[:-1] + obstacles.shape[-2:])
    mask = np.ones(obstacles.shape[:-1], bool) if mask is None else np.broadcast_to(mask, obstacles.shape[:-1])
    u_prev = np.zeros(state.shape[:-1] + (3,)) if u_prev is None else np.broadcast_to(np.asarray(u_prev, float), state.shape[:-1] + (3,))
    n = obstacles.shape[-2]
    if n < K:  # pad with masked rows so that there are always at least K columns
        obstacles = np.concatenate([obstacles, np.zeros(obstacles.shape[:-2] + (K - n, 5))], -2)
        mask = np.concatenate([mask, np.zeros(mask.shape[:-1] + (K - n,), bool)], -1)
    return state, goal, obstacles, mask, u_prev


def observe(state, goal, obstacles, u_prev=None, mask=None):
    """S_t (Eq. 3) and the K selected obstacles in the body frame, numpy, batched.

    state ``(..., 6)`` ``[x, y, theta, v_x, v_y, omega]`` (velocities in the body frame);
    goal ``(..., 3)``; obstacles ``(..., n, 5)`` world ``[x, y, vx, vy, radius]`` (n >= 0);
    u_prev ``(..., 3)``; mask ``(..., n)`` marks real obstacles (padding rows are ``False``).
    Returns ``obs (..., 24)`` and ``threats (..., K, 5)`` = body-frame
    ``[x, y, vx_rel, vy_rel, radius]`` of the kept obstacles (dummies far behind, radius 0).
    """
    return _observe(_NP, *_prep_np(state, goal, obstacles, mask, u_prev))


def body_obstacles(state, obstacles, mask=None) -> np.ndarray:
    """Every perceived obstacle in the body frame, ``(..., max(n, K), 5)`` ``[x, y, vx_rel, vy_rel,
    radius]`` as ``observe``'s threats, unranked and not cut to K: what the selector of Eq. (10)
    scores with ``perceive="all"``.  Rows that ``mask`` marks absent (and the padding up to K)
    are the dummy far behind with radius 0, which the selector ignores."""
    state, _, obstacles, mask, _ = _prep_np(state, np.zeros(3), obstacles, mask, None)
    to_body, rx, ry, vrx, vry = _relative(_NP, state, obstacles)
    bx, by = to_body(rx, ry)
    bvx, bvy = to_body(vrx, vry)
    body = np.stack([bx, by, bvx, bvy, obstacles[..., 4]], -1)
    return np.where(mask[..., None], body, np.asarray(DUMMY_BODY))


def observe_torch(state, goal, obstacles, u_prev=None, mask=None):
    """The torch twin of ``observe`` (same code path); all inputs are tensors of one dtype."""
    import torch
    if mask is None:
        mask = torch.ones(obstacles.shape[:-1], dtype=torch.bool, device=obstacles.device)
    if u_prev is None:
        u_prev = torch.zeros(state.shape[:-1] + (3,), dtype=state.dtype, device=state.device)
    n = obstacles.shape[-2]
    if n < K:
        obstacles = torch.cat([obstacles, obstacles.new_zeros(obstacles.shape[:-2] + (K - n, 5))], -2)
        mask = torch.cat([mask, mask.new_zeros(mask.shape[:-1] + (K - n,))], -1)
    return _observe(_torch_ns(), state, goal, obstacles, mask, u_prev)
