"""Emulated edge deployment (Sec. VI): LiDAR perception, planning under latency, action chunking.

On the paper's robot the LiDAR frames and the planner run at f_plan = 10 Hz and the chassis
executes commands at f_ctrl = 20 Hz, so each chunk contributes E = f_ctrl / f_plan = 2 commands
before the next one arrives (Sec. III-C, Fig. 4).  ``deploy`` replays that as a discrete-event
loop over the simulator (``pierflow.sim.BatchSim``, one episode, so outcomes follow exactly the
simulator's rules: lagged chassis, swept collisions, one outcome per episode).

Timeline (all times in seconds from the episode start)

* **Chassis ticks** at ``t_k = k dt`` (dt = 0.05 s).  At each tick the chassis takes from the
  timestamped command buffer the command stamped ``t_k`` (saturated by ``sim.saturate``) and
  holds it for one step.  Commands stamped earlier are dropped as stale; an empty buffer (no
  command for ``t_k``) brakes: the command is zero, never an old command reused.
* **LiDAR frames** at ``t_f = phase + j / f_plan``.  The two loops run on independent timers;
  we fix the frame ``phase`` at half a chassis period (25 ms) after a tick, so a plan that
  takes less than 25 ms is in time for the next tick.  The state at ``t_f`` is interpolated
  exactly inside the simulator step (the chassis model moves linearly within a step).  Every
  frame that arrives goes through the perception pipeline (``pierflow.lidar``): scan, NMS
  clusters, tracker; the controller sees the world only through it (``View.from_world``).
* **Planning.**  If the planner is free at a frame, the controller plans from that frame's
  view; the plan becomes usable at ``t_ready = t_f + latency``.  Its command ``chunk[h]`` is
  stamped ``t_first + h dt``, where ``t_first`` is the first tick after ``t_f``: chunk[0]
  is the command for "now".  At the first tick at or after ``t_ready`` the newest plan replaces
  the whole buffer; its commands already in the past are stale and never executed.  While a
  plan is being computed the planner is busy: if the latency exceeds 0.1 s, the next plan
  starts at the first frame after it finishes.  This is how latency becomes dead time.

Latency sources (``latency=``)

* ``"live"``: the controller's measured compute time of ``plan(view)`` on this machine.
* ``"edge"``: a seeded draw from ``edge_model(controller, scenario)``, a shifted log-normal
  fitted to the paper's Table III (Jetson Orin Nano): per controller and scenario, the mean
  and the maximum of the row (the maximum read as the 99th percentile, about the largest of
  the ~100 frames of a run).  See ``EDGE_TABLE`` and ``ShiftedLogNormal.fit``.
* any ``LatencyModel`` instance (``Constant(ms)`` is handy in tests and notebooks).

The latency is the planner's (Table III reports inference latency); the perception pipeline's own
compute time is measured and reported apart (``perception_ms``, a few ms here), not added.

Faults (``faults="lidar-drop=P,latency-spike=P:MS,noise=SIGMA"``): each LiDAR frame is lost
with probability P (the tracker coasts, no plan is started from it); each plan is delayed by
an extra MS milliseconds with probability P; the LiDAR range noise becomes SIGMA metres.
Whatever is injected is recorded (``DeployResult.faults["injected"]``).  Under any faults
every executed command is finite and inside the chassis limits (saturated at the buffer's
output), a controller that raises leaves its buffer to drain (and the robot to brake), and
the episode ends with exactly one outcome (``success``, ``collision`` or ``timeout``).

The four deterministic scenarios (``SCENARIOS``) mirror the paper's real-robot tests (Sec.
VI-B): single static, multi static, single dynamic, multi dynamic, each with a 4.2 m
start-goal distance like the evaluation family (and the paper's ~5 m paths).
"""
from __future__ import annotations

import math
import time
import zlib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .config import DT, F_CTRL, F_PLAN, E, H
from .controller import View, load_controller
from .errors import PierflowError
from .io import atomic_write_json, atomic_write_text
from .lidar import N_BEAMS, RANGE_NOISE, Perception, evaluate_frame
from .scenarios import Scenario
from .sim import BatchSim, saturate
from .stats import summarize_ms

FRAME_PERIOD = 1.0 / F_PLAN
PHASE = DT / 2                          # LiDAR frame offset after a chassis tick [s]
DEPLOY_MAX_TIME = 20.0                  # time limit of the four scenarios [s]
TABLE_CONTROLLERS = ("pierflow", "mpc", "cbf", "ddim")
_EPS = 1e-9


class DeployError(PierflowError, ValueError):
    """Bad deployment arguments (scenario name, fault spec, latency model)."""


# ----------------------------------------------------------------------------------------
# scenarios (Sec. VI-B)
# ----------------------------------------------------------------------------------------
def _line_point(frac: float, offset: float):
    """A point at ``frac`` of the way from (0, 0) to (3, 3), ``offset`` metres to the left."""
    along = np.array([1.0, 1.0]) / math.sqrt(2.0)
    normal = np.array([-along[1], along[0]])
    return frac * 3.0 * math.sqrt(2.0) * along + offset * normal, normal


def _crossing(frac: float, offset: float, speed: float, radius: float):
    """An obstacle ``offset`` to one side of the path at ``frac``, moving across it at ``speed``."""
    pos, normal = _line_point(frac, offset)
    vel = -np.sign(offset) * speed * normal
    return [pos[0], pos[1], vel[0], vel[1], radius]


def _static(frac: float, offset: float, radius: float):
    pos, _ = _line_point(frac, offset)
    return [pos[0], pos[1], 0.0, 0.0, radius]


SCENARIOS = {
    # one static obstacle almost on the straight line (the robot must choose a side)
    "single-static": [_static(0.5, 0.08, 0.3)],
    # two obstacles almost on the line and one beside it that closes the left-hand gap
    "multi-static": [_static(0.3, 0.05, 0.25), _static(0.5, 0.8, 0.25), _static(0.72, -0.1, 0.25)],
    # one obstacle crossing the path from the left, timed to meet the robot half-way
    "single-dynamic": [_crossing(0.5, 1.4, 0.5, 0.3)],
    # three crossing obstacles from alternating sides at different speeds
    "multi-dynamic": [_crossing(0.25, -1.0, 0.45, 0.25), _crossing(0.5, 1.5, 0.6, 0.25),
                      _crossing(0.75, -1.6, 0.45, 0.25)],
}


def scenario(name: str) -> Scenario:
    """One of the four deployment scenarios (deterministic): start (0, 0) at heading pi/4, goal (3, 3)."""
    if name not in SCENARIOS:
        raise DeployError(f"unknown deployment scenario {name!r}; choose from {', '.join(SCENARIOS)}")
    start = np.array([0.0, 0.0, math.pi / 4, 0.0, 0.0, 0.0])
    return Scenario(id=name, start=start, goal=np.array([3.0, 3.0, math.pi / 4]),
                    obstacles=np.array(SCENARIOS[name], dtype=float).reshape(-1, 5),
                    max_time_s=DEPLOY_MAX_TIME)


# ----------------------------------------------------------------------------------------
# latency models
# ----------------------------------------------------------------------------------------
class LatencyModel:
    """Planning latency in milliseconds for one decision (``live_ms`` = what it took here)."""

    kind = "model"

    def sample(self, rng, live_ms: float) -> float:
        raise NotImplementedError

    def describe(self) -> dict:
        return {"kind": self.kind}


class Live(LatencyModel):
    """The controller's measured compute time on this machine."""

    kind = "live"

    def sample(self, rng, live_ms: float) -> float:
        return float(live_ms)

    def describe(self) -> dict:
        return {"kind": "live", "source": "time.perf_counter() around controller.plan(view) on this machine"}


class Constant(LatencyModel):
    """A fixed latency (tests, notebooks)."""

    kind = "constant"

    def __init__(self, ms: float):
        self.ms = float(ms)

    def sample(self, rng, live_ms: float) -> float:
        return self.ms

    def describe(self) -> dict:
        return {"kind": "constant", "ms": self.ms}


class ShiftedLogNormal(LatencyModel):
    """``L = shift + exp(mu + sigma z)``, ``z ~ N(0, 1)``: a floor plus a right-skewed tail."""

    kind = "shifted-lognormal"

    def __init__(self, shift: float, mu: float, sigma: float, source: str = "", target=None):
        self.shift, self.mu, self.sigma, self.source = float(shift), float(mu), float(sigma), source
        self.target = target or {}

    @classmethod
    def fit(cls, mean: float, maximum: float, shift_frac: float, q: float = 0.99, source: str = ""):
        """Match the mean and put ``maximum`` at the ``q`` quantile, with the floor ``shift_frac * mean``.

        With ``a = ln(mean - s)`` and ``b = ln(max - s)``: ``mu + sigma^2 / 2 = a`` (the mean of a
        log-normal) and ``mu + z_q sigma = b`` (its quantile), so ``sigma = z_q - sqrt(z_q^2 -
        2 (b - a))`` (the smaller root).  If the tail is too long for that (no real root),
        ``sigma = z_q``, which makes ``max`` as likely as the model allows.
        """
        from statistics import NormalDist
        s = shift_frac * mean
        z = NormalDist().inv_cdf(q)
        a, b = math.log(mean - s), math.log(maximum - s)
        disc = z * z - 2.0 * (b - a)
        sigma = z - math.sqrt(disc) if disc >= 0 else z
        mu = a - sigma * sigma / 2.0
        return cls(s, mu, sigma, source=source,
                   target={"mean_ms": mean, "max_ms": maximum, "max_quantile": q, "shift_frac": shift_frac})

    def sample(self, rng, live_ms: float) -> float:
        return float(self.shift + math.exp(self.mu + self.sigma * rng.standard_normal()))

    def mean(self) -> float:
        return self.shift + math.exp(self.mu + self.sigma ** 2 / 2)

    def quantile(self, q: float) -> float:
        from statistics import NormalDist
        return self.shift + math.exp(self.mu + self.sigma * NormalDist().inv_cdf(q))

    def describe(self) -> dict:
        return {"kind": self.kind, "shift_ms": round(self.shift, 4), "mu": round(self.mu, 6),
                "sigma": round(self.sigma, 6), "fitted_to": self.target, "source": self.source,
                "p50_ms": round(self.quantile(0.5), 3), "p99_ms": round(self.quantile(0.99), 3)}


# Table III of the paper (mean, max latency in ms on the Jetson Orin Nano, per scenario)
EDGE_TABLE = {
    "pierflow": {"single-static": (5.32, 6.65), "multi-static": (5.33, 6.01),
                 "single-dynamic": (5.35, 6.46), "multi-dynamic": (5.36, 6.53)},
    "mpc": {"single-static": (69.22, 108.78), "multi-static": (80.98, 194.10),
            "single-dynamic": (74.45, 162.03), "multi-dynamic": (85.10, 454.53)},
    "cbf": {"single-static": (3.27, 3.75), "multi-static": (3.36, 3.82),
            "single-dynamic": (3.27, 3.94), "multi-dynamic": (3.39, 4.20)},
    "ddim": {"single-static": (692.10, 863.00), "multi-static": (691.51, 784.20),
             "single-dynamic": (693.00, 841.50), "multi-dynamic": (694.94, 846.50)},
}
# The floor of each distribution as a fraction of its mean (our choice; Table III gives no
# minimum): fixed-work network passes and the QP vary little, the NLP's iteration count a lot.
SHIFT_FRAC = {"pierflow": 0.8, "cbf": 0.8, "ddim": 0.9, "mpc": 0.5}
# Controllers the paper did not run on the robot: their Table II (RTX 3090) mean scaled by the
# edge/desktop ratio of the same network family (PIER-Flow 5.34 / 1.29 for the one-pass
# networks, DDIM 692.9 / 84.73 for the diffusion networks), tail as PIER-Flow's / DDIM's.
EXTRAPOLATED = {"pierflow-action-only": ("pierflow", 1.0), "pierflow-fp32": ("pierflow", 1.0), "bc": ("pierflow", 0.54 / 1.29),
                "ddpm": ("ddim", 1077.24 / 84.73)}


def edge_model(controller: str, scenario_name: str | None = None) -> ShiftedLogNormal:
    """The edge latency model of ``controller`` (a ``ShiftedLogNormal`` fitted to Table III).

    For one of the four scenarios the row of that scenario is used; otherwise the pooled
    profile (the mean of the four means, the largest maximum).
    """
    base, factor, note = controller, 1.0, "Table III (Jetson Orin Nano), PIER-Flow paper"
    if controller in EXTRAPOLATED:
        base, factor = EXTRAPOLATED[controller]
        note = (f"extrapolated: {base}'s Table III profile x {factor:.4g} "
                f"(Table II latency ratio {controller}/{base}); not measured on the robot")
    if base not in EDGE_TABLE:
        raise DeployError(f"no edge latency profile for controller {controller!r} (profiles: "
                          f"{', '.join(list(EDGE_TABLE) + list(EXTRAPOLATED))}); use --latency live")
    rows = EDGE_TABLE[base]
    if scenario_name in rows:
        mean, mx = rows[scenario_name]
        note += f", row {base} / {scenario_name}"
    else:
        mean, mx = float(np.mean([r[0] for r in rows.values()])), max(r[1] for r in rows.values())
        note += f", {base} pooled over the four scenarios"
    return ShiftedLogNormal.fit(mean * factor, mx * factor, SHIFT_FRAC[base], source=note)


def latency_model(spec, controller: str, scenario_name: str | None = None) -> LatencyModel:
    """``"live"``, ``"edge"`` or a ``LatencyModel``."""
    if isinstance(spec, LatencyModel):
        return spec
    if spec == "live":
        return Live()
    if spec == "edge":
        return edge_model(controller, scenario_name)
    raise DeployError(f"unknown latency source {spec!r}; use 'live' or 'edge'")


# ----------------------------------------------------------------------------------------
# faults
# ----------------------------------------------------------------------------------------
@dataclass
class Faults:
    """What to inject: frame loss probability, latency spikes (probability, extra ms), range noise."""

    lidar_drop: float = 0.0
    spike_p: float = 0.0
    spike_ms: float = 0.0
    noise: float | None = None      # LiDAR range noise sigma [m]; None: the default
    spec: str = ""

    def describe(self) -> dict:
        return {"spec": self.spec, "lidar_drop": self.lidar_drop, "latency_spike_p": self.spike_p,
                "latency_spike_ms": self.spike_ms, "noise_sigma_m": self.noise}


def _prob(key: str, text: str) -> float:
    try:
        p = float(text)
    except ValueError:
        raise DeployError(f"fault '{key}': probability must be a number in [0, 1], got {text!r}") from None
    if not (0.0 <= p <= 1.0):
        raise DeployError(f"fault '{key}': probability must be in [0, 1], got {p}")
    return p


def _nonneg(key: str, what: str, text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise DeployError(f"fault '{key}': {what} must be a number >= 0, got {text!r}") from None
    if not (math.isfinite(v) and v >= 0.0):
        raise DeployError(f"fault '{key}': {what} must be a finite number >= 0, got {text!r}")
    return v


def parse_faults(spec: str | None) -> Faults:
    """Parse ``"lidar-drop=P,latency-spike=P:MS,noise=SIGMA"`` (any subset, any order).

    Raises ``DeployError`` naming the bad part (unknown key, repeated key, bad number).
    """
    f = Faults(spec=spec or "")
    if not spec:
        return f
    seen = set()
    for part in spec.split(","):
        part = part.strip()
        if not part:
            continue
        if "=" not in part:
            raise DeployError(f"fault {part!r}: expected KEY=VALUE (lidar-drop=P, latency-spike=P:MS, noise=SIGMA)")
        key, val = (x.strip() for x in part.split("=", 1))
        if key in seen:
            raise DeployError(f"fault '{key}' given twice in {spec!r}")
        seen.add(key)
        if key == "lidar-drop":
            f.lidar_drop = _prob(key, val)
        elif key == "latency-spike":
            if ":" not in val:
                raise DeployError(f"fault 'latency-spike': expected P:MS (e.g. 0.1:300), got {val!r}")
            p, ms = val.split(":", 1)
            f.spike_p, f.spike_ms = _prob(key, p), _nonneg(key, "MS", ms)
        elif key == "noise":
            f.noise = _nonneg(key, "SIGMA", val)
        else:
            raise DeployError(f"unknown fault {key!r}; known: lidar-drop=P, latency-spike=P:MS, noise=SIGMA")
    return f


# ----------------------------------------------------------------------------------------
# the timestamped command buffer
# ----------------------------------------------------------------------------------------
class CommandBuffer:
    """Commands stamped with the tick they belong to; the newest plan replaces the rest."""

    def __init__(self):
        self.stamps = np.zeros(0)
        self.cmds = np.zeros((0, 3))
        self.plan_id = -1
        self.t_frame = 0.0
        self.first = 0          # index in the chunk of the first buffered command
        self.stale = 0          # commands dropped because their time had passed

    def __len__(self) -> int:
        return len(self.stamps)

    def replace(self, t_first: float, chunk, plan_id: int, t_frame: float, dt: float = DT) -> None:
        """Load ``chunk (H, 3)`` stamped ``t_first + h dt``, discarding whatever was buffered."""
        chunk = np.asarray(chunk, dtype=float).reshape(-1, 3)
        self.stamps = t_first + dt * np.arange(len(chunk))
        self.cmds = chunk.copy()
        self.plan_id, self.t_frame, self.first = plan_id, t_frame, 0

    def pop(self, t: float):
        """The command for tick ``t``: ``(u, plan_id, h)``, or ``(None, None, None)`` if there is none.

        Commands stamped before ``t`` are dropped (counted in ``stale``); a command stamped
        after ``t`` stays for its own tick.
        """
        n_old = int(np.sum(self.stamps < t - _EPS))
        if n_old:
            self.stale += n_old
            self.stamps, self.cmds, self.first = self.stamps[n_old:], self.cmds[n_old:], self.first + n_old
        if len(self.stamps) and abs(self.stamps[0] - t) <= _EPS:
            u, h = self.cmds[0], self.first
            self.stamps, self.cmds, self.first = self.stamps[1:], self.cmds[1:], self.first + 1
            return u, self.plan_id, h
        return None, None, None


# ----------------------------------------------------------------------------------------
# the deployment loop
# ----------------------------------------------------------------------------------------
@dataclass
class DeployResult:
    scenario: str
    controller: str
    outcome: str
    time_s: float
    path_m: float
    min_clearance_m: float | None
    frozen: bool
    latency_ms: list
    compute_ms: list
    perception_ms: list
    latency_model: dict
    faults: dict
    counts: dict
    perception: dict
    plans: list                     # per plan: t_frame, t_ready, latency, executed commands, ...
    trace: list                     # per control tick: t, pose, command, plan_age_s, plan, h
    frames: list                    # per LiDAR frame: t, status, estimate, truth, errors
    trajectory: np.ndarray          # (T, 7) [t, x, y, theta, vx, vy, omega], ticks and the end
    obstacles: np.ndarray           # (T, n, 5) true obstacles at the same instants
    seed: int = 0
    plan_details: list = field(default_factory=list)   # keep_plans: chunk, candidates, pose

    def to_json(self, trace: bool = True) -> dict:
        """The JSON document of DESIGN.md (``python -m pierflow deploy --out``)."""
        doc = {"version": 1, "scenario": self.scenario, "controller": self.controller,
               "outcome": self.outcome, "time_s": round(self.time_s, 4), "path_m": round(self.path_m, 4),
               "min_clearance_m": None if self.min_clearance_m is None else round(self.min_clearance_m, 4),
               "frozen": self.frozen, "latency_ms": summarize_ms(self.latency_ms),
               "compute_ms": summarize_ms(self.compute_ms), "perception_ms": summarize_ms(self.perception_ms),
               "latency_model": self.latency_model, "faults": self.faults, "seed": self.seed,
               "timing": {"f_plan_hz": F_PLAN, "f_ctrl_hz": F_CTRL, "E": E, "H": H, "dt": DT,
                          "frame_phase_s": PHASE},
               "counts": self.counts, "perception": self.perception,
               "latency_samples_ms": [round(x, 4) for x in self.latency_ms],
               "plans": self.plans}
        if trace:
            doc["trace"] = self.trace
        return doc

    def row(self) -> dict:
        lat = summarize_ms(self.latency_ms)
        return {"scenario": self.scenario, "controller": self.controller, "outcome": self.outcome,
                "time_s": round(self.time_s, 3), "path_m": round(self.path_m, 3),
                "min_clearance_m": None if self.min_clearance_m is None else round(self.min_clearance_m, 3),
                "mean_latency_ms": lat["mean"], "max_latency_ms": lat["max"],
                "brake_ticks": self.counts["brake_ticks"], "stale_dropped": self.counts["stale_dropped"],
                "perception_centre_err_mean_m": self.perception["pos_err_m"]["mean"],
                "perception_vel_err_mean_mps": self.perception["vel_err_mps"]["mean"]}


def _rng(seed: int, *names) -> np.random.Generator:
    return np.random.default_rng([int(seed)] + [zlib.crc32(str(n).encode()) for n in names])


def _summary(values) -> dict:
    v = np.asarray(values, dtype=float)
    if v.size == 0:
        return {"mean": None, "p95": None, "max": None, "n": 0}
    return {"mean": round(float(np.mean(v)), 4), "p95": round(float(np.percentile(v, 95)), 4),
            "max": round(float(np.max(np.abs(v))), 4), "n": int(v.size)}


def _interp(s0, s1, frac):
    """State inside a simulator step: the pose moves linearly, the velocity is the step's."""
    s = s1.copy()
    s[:3] = s0[:3] + frac * (s1[:3] - s0[:3])
    return s


def deploy(scen: Scenario | str, controller, latency="edge", faults=None, seed: int = 0,
           n_beams: int = N_BEAMS, noise: float = RANGE_NOISE, keep_plans: bool = False,
           phase: float = PHASE, controller_name: str | None = None, perceive: str = "lidar",
           tracker=None, progress=None) -> DeployResult:
    """Run one emulated deployment episode; see the module docstring for the event rules.

    ``scen`` a ``Scenario`` or one of ``SCENARIOS``; ``controller`` a ``Controller`` or a
    registry name; ``latency`` ``"edge"``, ``"live"`` or a ``LatencyModel``; ``faults`` a spec
    string or ``Faults``.  ``keep_plans`` keeps every plan's chunk and candidates (for the
    meshcat scene).  ``perceive="truth"`` hands the controller the true obstacles instead of
    the LiDAR pipeline's (with ``phase=0`` and zero latency this is ``sim.run_episode`` with
    E = 2, which the tests check); ``tracker`` replaces the default ``lidar.Tracker`` (it is
    reset first).  The random streams (LiDAR noise, latency draws, faults) derive from
    ``seed`` and the names only, so the same call gives the same result (live latency aside).
    """
    scen = scenario(scen) if isinstance(scen, str) else scen
    ctrl = load_controller(controller) if isinstance(controller, str) else controller
    name = controller_name or (controller if isinstance(controller, str) else ctrl.name)
    model = latency_model(latency, name, scen.id)
    fl = faults if isinstance(faults, Faults) else parse_faults(faults)
    sigma = noise if fl.noise is None else fl.noise
    rng_lidar, rng_lat, rng_fault = _rng(seed, scen.id, "lidar"), _rng(seed, scen.id, name, "latency"), \
        _rng(seed, scen.id, "faults")
    if tracker is not None:
        tracker.reset()
    perception = Perception(n_beams=n_beams, noise=sigma, rng=rng_lidar, tracker=tracker) \
        if perceive == "lidar" else None
    if perceive not in ("lidar", "truth"):
        raise DeployError(f"perception must be 'lidar' or 'truth', got {perceive!r}")

    sim = BatchSim([scen])
    ctrl.reset(scen)
    buf = CommandBuffer()
    inflight: list[dict] = []           # plans computed but not yet usable, by t_ready
    plans, trace, frames, details = [], [], [], []
    lat_ms, comp_ms, perc_ms = [], [], []
    traj, obst_hist = [np.r_[0.0, sim.state[0]]], [sim.obstacles[0][sim.mask[0]].copy()]
    errs = {"pos_err": [], "vel_err": [], "radius_err": [], "missed": 0, "false": 0, "visible": 0}
    injected = {"dropped_frames": [], "latency_spikes": [], "noise_sigma_m": sigma, "plan_errors": []}
    counts = {"ticks": 0, "frames": 0, "plans": 0, "busy_frames": 0, "dropped_frames": 0,
              "stale_dropped": 0, "brake_ticks": 0, "plan_errors": 0}
    next_frame = phase
    busy_until = -math.inf
    s_prev, q_prev = sim.state[0].copy(), sim.obstacles[0][sim.mask[0]].copy()
    q_prev[:, 0:2] -= q_prev[:, 2:4] * DT      # a virtual step before t = 0 (obstacles move on)

    while not sim.done[0]:
        t = float(sim.t[0])
        s_cur, q_cur = sim.state[0].copy(), sim.obstacles[0][sim.mask[0]].copy()
        # 1. LiDAR frames since the previous tick (t - dt, t]: perception, and a plan if free
        while next_frame <= t + _EPS:
            tf = next_frame
            next_frame = round(next_frame + FRAME_PERIOD, 9)
            frac = 1.0 - (t - tf) / DT         # position of the frame inside the last step
            state_f = _interp(s_prev, s_cur, frac)
            truth = q_prev.copy()
            truth[:, 0:2] += truth[:, 2:4] * frac * DT
            counts["frames"] += 1
            rec = {"t": round(tf, 6), "status": "", "n_detections": 0}
            if fl.lidar_drop and rng_fault.random() < fl.lidar_drop:
                if perception is not None:
                    perception.dropped(tf)
                rec["status"] = "dropped"
                counts["dropped_frames"] += 1
                injected["dropped_frames"].append(round(tf, 4))
                frames.append(rec)
                continue
            c0 = time.perf_counter()
            if perception is None:          # ground truth (tests, comparisons)
                est = truth.copy()
            else:
                est = perception.frame(tf, state_f[:3], truth)
            perc_ms.append((time.perf_counter() - c0) * 1e3)
            ev = evaluate_frame(state_f[:3], est, truth)
            for k in ("pos_err", "vel_err", "radius_err", "missed", "false", "visible"):
                errs[k] += ev[k]
            rec.update(n_detections=int(len(est)), estimate=est.round(4).tolist(),
                       truth=truth.round(4).tolist(), errors=ev)
            if tf < busy_until - _EPS:
                rec["status"] = "busy"
                counts["busy_frames"] += 1
                frames.append(rec)
                continue
            view = View.from_world(tf, state_f, scen.goal, est, u_prev=sim.u_prev[0].copy())
            pid = len(plans)
            c0 = time.perf_counter()
            try:
                plan = ctrl.plan(view)
                chunk = np.asarray(plan.chunk, dtype=float).reshape(-1, 3)
                info = plan.info or {}
                error = None
            except Exception as exc:   # a failing planner must not stop the robot's loop
                chunk, info, error = None, {}, f"{type(exc).__name__}: {exc}"
            live = (time.perf_counter() - c0) * 1e3
            ms = model.sample(rng_lat, live)
            spike = 0.0
            if fl.spike_p and rng_fault.random() < fl.spike_p:
                spike = fl.spike_ms
                injected["latency_spikes"].append([round(tf, 4), spike])
            ms_total = ms + spike
            lat_ms.append(ms_total)
            comp_ms.append(live)
            t_ready = tf + ms_total / 1e3
            busy_until = t_ready
            prec = {"id": pid, "t_frame": round(tf, 6), "t_ready": round(t_ready, 6),
                    "latency_ms": round(ms_total, 4), "compute_ms": round(live, 4), "spike_ms": spike,
                    "n_obstacles": int(len(est)), "executed": 0, "error": error}
            plans.append(prec)
            rec["status"] = "planned"
            rec["plan"] = pid
            frames.append(rec)
            counts["plans"] += 1
            if error is not None:
                counts["plan_errors"] += 1
                injected["plan_errors"].append([round(tf, 4), error])
                continue
            # chunk[0] is the command of the first tick at or after the frame: this one
            inflight.append({"id": pid, "t_ready": t_ready, "t_first": t, "chunk": chunk, "t_frame": tf})
            if keep_plans:
                cand = info.get("candidates")
                details.append({"id": pid, "t_frame": tf, "t_ready": t_ready, "pose": state_f[:3].copy(),
                                "chunk": chunk.copy(),
                                "candidates": None if cand is None else np.asarray(cand, float).copy(),
                                "chosen": info.get("chosen"), "estimate": est.copy()})
        # 2. plans usable by this tick, oldest first: the newest replaces the buffer
        for p in sorted([p for p in inflight if p["t_ready"] <= t + _EPS], key=lambda p: p["t_ready"]):
            buf.replace(p["t_first"], p["chunk"], p["id"], p["t_frame"])
            inflight.remove(p)
        # 3. the command for this tick (or brake), one simulator step
        u, pid, h = buf.pop(t)
        if u is None:
            u_exec, age = np.zeros(3), None
            counts["brake_ticks"] += 1
        else:
            u_exec, age = saturate(np.asarray(u, float)), round(t - buf.t_frame, 6)
            plans[pid]["executed"] += 1
        trace.append({"t": round(t, 6), "pose": [round(float(x), 5) for x in s_cur[:3]],
                      "command": [round(float(x), 5) for x in u_exec], "plan_age_s": age,
                      "plan": pid, "h": h})
        counts["ticks"] += 1
        sim.step(u_exec[None])
        s_prev, q_prev = s_cur, q_cur
        traj.append(np.r_[sim.t[0], sim.state[0]])
        obst_hist.append(sim.obstacles[0][sim.mask[0]].copy())
        if progress is not None:
            progress(1)

    counts["stale_dropped"] = buf.stale
    res = sim.result(0)
    pos = np.asarray(errs["pos_err"])
    perc = {"pos_err_m": _summary(errs["pos_err"]), "vel_err_mps": _summary(errs["vel_err"]),
            "radius_err_m": _summary(errs["radius_err"]), "missed": errs["missed"], "false": errs["false"],
            "visible": errs["visible"],
            "detection_rate": None if errs["visible"] == 0 else round(len(pos) / errs["visible"], 4),
            "n_beams": n_beams, "noise_sigma_m": sigma}
    fd = fl.describe()
    fd["injected"] = injected
    return DeployResult(scenario=scen.id, controller=name, outcome=res.outcome, time_s=res.time_s,
                        path_m=res.path_m, min_clearance_m=res.min_clearance_m, frozen=res.frozen,
                        latency_ms=lat_ms, compute_ms=comp_ms, perception_ms=perc_ms,
                        latency_model=model.describe(), faults=fd, counts=counts, perception=perc,
                        plans=plans, trace=trace, frames=frames, trajectory=np.array(traj),
                        obstacles=np.array(obst_hist), seed=seed, plan_details=details)


# ----------------------------------------------------------------------------------------
# the Table III analogue
# ----------------------------------------------------------------------------------------
def run_table(controllers=TABLE_CONTROLLERS, scenarios=tuple(SCENARIOS), latency="edge", seed: int = 0,
              log=print, keep_plans: bool = False, **kw) -> dict:
    """Every scenario x controller under one latency source; ``{"rows", "runs", "unavailable"}``.

    ``runs[(scenario, controller)]`` holds the ``DeployResult``.  A controller that cannot be
    loaded (e.g. its checkpoint is missing) is listed under ``unavailable`` with the reason.
    """
    rows, runs, unavailable = [], {}, {}
    for name in controllers:
        try:
            ctrl = load_controller(name) if isinstance(name, str) else name
        except Exception as exc:
            unavailable[name] = f"{type(exc).__name__}: {exc}"
            log(f"  {name}: unavailable ({unavailable[name]})")
            continue
        cname = name if isinstance(name, str) else ctrl.name
        for sname in scenarios:
            t0 = time.perf_counter()
            r = deploy(sname, ctrl, latency=latency, seed=seed, keep_plans=keep_plans,
                       controller_name=cname, **kw)
            runs[(sname, cname)] = r
            rows.append(r.row())
            log(f"  {sname:15s} {cname:9s} {r.outcome:9s} t={r.time_s:5.2f}s path={r.path_m:4.2f}m "
                f"latency mean={rows[-1]['mean_latency_ms']} max={rows[-1]['max_latency_ms']} ms "
                f"({time.perf_counter() - t0:.1f} s wall)")
    return {"rows": rows, "runs": runs, "unavailable": unavailable}


def table_markdown(rows, unavailable=None) -> str:
    """Table III analogue as markdown (outcome, time and path for successes, clearance, mean/max latency)."""
    lines = ["| Scenario | Method | Outcome | Time (s) | Path (m) | Min clearance (m) | Mean latency (ms) "
             "| Max latency (ms) |", "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        ok = r["outcome"] == "success"
        lat = (f"{r['mean_latency_ms']:.2f} | {r['max_latency_ms']:.2f}" if r["mean_latency_ms"] is not None
               else "- | -")
        clear = "-" if r["min_clearance_m"] is None else f"{r['min_clearance_m']:.3f}"
        lines.append(f"| {r['scenario']} | {r['controller']} | {r['outcome']} | {r['time_s'] if ok else '-'} | "
                     f"{r['path_m'] if ok else '-'} | {clear} | {lat} |")
    for name, why in (unavailable or {}).items():
        lines.append(f"| (all) | {name} | unavailable: {why} | - | - | - | - | - |")
    return "\n".join(lines) + "\n"


def write_table(result: dict, out, latency: str, seed: int, html=None, log=print) -> list[Path]:
    """Write the table JSON (with every run), its markdown, the latency CDF and trajectory figures."""
    from . import viz_deploy
    from .stats import machine_info
    out = Path(out)
    runs = result["runs"]
    doc = {"version": 1, "latency": latency, "seed": seed, "machine": machine_info(),
           "source": "python -m pierflow deploy --all", "rows": result["rows"],
           "unavailable": result["unavailable"],
           "latency_models": {f"{s}/{c}": r.latency_model for (s, c), r in runs.items()},
           "runs": [r.to_json() for r in runs.values()]}
    written = [atomic_write_json(out, doc, indent=None)]
    written.append(atomic_write_text(out.with_suffix(".md"), table_markdown(result["rows"], result["unavailable"])))
    written += viz_deploy.save_table_figures(runs, out.parent)
    if html is not None and runs:
        md = [k for k in runs if k[0] == "multi-dynamic"]
        key = ("multi-dynamic", "pierflow") if ("multi-dynamic", "pierflow") in runs else (md or list(runs))[0]
        written.append(_write_scene(key[0], key[1], latency, seed, html))
    for p in written:
        log(f"wrote {p}")
    return written


def _write_scene(sname, cname, latency, seed, html) -> Path:
    from . import scene
    r = deploy(sname, cname, latency=latency, seed=seed, keep_plans=True)
    return scene.write_html(r, scenario(sname), html)


# ----------------------------------------------------------------------------------------
# command line
# ----------------------------------------------------------------------------------------
def add_cli(sub) -> None:
    p = sub.add_parser("deploy", help="emulated edge deployment (LiDAR, latency, action chunking)",
                       description="Run one of the four deployment scenarios (or --all of them for several "
                                   "controllers: the Table III analogue) through LiDAR perception and planning "
                                   "under latency, and write the JSON (and optionally a meshcat scene).")
    p.add_argument("--scenario", choices=list(SCENARIOS), help="the deployment scenario")
    p.add_argument("--controller", help="controller name (pierflow, mpc, cbf, ddim, ...)")
    p.add_argument("--latency", choices=["live", "edge"], default="edge",
                   help="edge: Table III latency model of the Jetson Orin Nano (default); live: measured here")
    p.add_argument("--faults", default="", help="e.g. lidar-drop=0.2,latency-spike=0.1:300,noise=0.05")
    p.add_argument("--seed", type=int, default=0, help="seed of LiDAR noise, latency draws and faults")
    p.add_argument("--html", help="also write a meshcat scene (static HTML) of the run")
    p.add_argument("--checkpoint", help="weights for a learned controller (default: the reference file)")
    p.add_argument("--all", action="store_true",
                   help="run every scenario for --controllers and write the table, its markdown and figures")
    p.add_argument("--controllers", default=",".join(TABLE_CONTROLLERS), help="with --all (comma separated)")
    p.add_argument("--out", required=True, help="output JSON (with --all: the table JSON; .md/.png beside it)")
    p.set_defaults(func=_cli)


def _cli(args) -> int:
    from .controller import parse_names
    fl = parse_faults(args.faults)     # refuse a bad spec before any work
    if args.all:
        names = parse_names(args.controllers)   # refuses unknown names (a PierflowError)
        print(f"deploy --all: {len(SCENARIOS)} scenarios x {len(names)} controllers, latency {args.latency}")
        res = run_table(names, latency=args.latency, seed=args.seed, faults=fl)
        write_table(res, args.out, args.latency, args.seed, html=args.html)
        return 0
    if not args.scenario or not args.controller:
        raise DeployError("deploy needs --scenario and --controller (or --all)")
    kw = {"checkpoint": args.checkpoint} if args.checkpoint else {}
    try:
        ctrl = load_controller(args.controller, **kw)
    except ValueError as exc:
        raise DeployError(str(exc)) from None
    except (FileNotFoundError, OSError) as exc:
        raise DeployError(f"controller {args.controller!r} could not be loaded: {exc}") from None
    r = deploy(args.scenario, ctrl, latency=args.latency, faults=fl, seed=args.seed,
               keep_plans=bool(args.html), controller_name=args.controller)
    atomic_write_json(args.out, r.to_json(), indent=None)
    lat = summarize_ms(r.latency_ms)
    print(f"{r.scenario} / {r.controller}: {r.outcome} in {r.time_s:.2f} s, path {r.path_m:.2f} m, "
          f"latency mean {lat['mean']} ms max {lat['max']} ms ({args.latency}); "
          f"{r.counts['brake_ticks']} brake ticks, {r.counts['stale_dropped']} stale commands dropped")
    print(f"wrote {args.out}")
    if args.html:
        from . import scene
        path = scene.write_html(r, scenario(args.scenario), args.html)
        print(f"wrote {path} ({path.stat().st_size / 1e6:.2f} MB meshcat scene)")
    return 0

