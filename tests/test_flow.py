"""PIER-Flow: losses (Eq. 5, 6, 8, 9), sampler, latent bank, selector (Eq. 10), controller, checkpoints."""
import math
from types import SimpleNamespace

import numpy as np
import pytest
import torch

from pierflow import load_controller
from pierflow.config import DT, GAMMA_SCALE, LAMBDA_PHYS, H
from pierflow.env.controller import View
from pierflow.env.scenarios import sample
from pierflow.env.sim import BatchSim, run_batch, run_episode
from pierflow.policies import ort_backend
from pierflow.policies.flow import FlowPolicy, flow_losses, latent_bank
from pierflow.policies.networks import CheckpointError, count_parameters, load_checkpoint, save_checkpoint
from pierflow.policies.pierflow_controller import DEFAULT_BACKEND, PierFlowController, make_controller
from pierflow.policies.selector import (
    W_LIMIT,
    W_OBS,
    choose,
    feasibility_cost,
    feasibility_cost_single,
    select,
)


def _model(kind="pierflow", seed=0):
    torch.manual_seed(seed)
    m = FlowPolicy(kind=kind)
    with torch.no_grad():
        m.net.normalizer.mean.normal_(0, 0.5)
        m.net.normalizer.std.uniform_(0.5, 2.0)
    return m.eval()


def test_architecture_matches_paper():
    m = FlowPolicy()
    assert count_parameters(m) == 2_313_276            # "approximately 2.32 M"
    lins = [l for l in m.net.mlp if isinstance(l, torch.nn.Linear)]
    assert [l.in_features for l in lins] == [60 + 64 + 24, 1024, 1024, 1024]
    assert lins[-1].out_features == 60
    assert m.config() == {"kind": "pierflow", "lambda_phys": LAMBDA_PHYS, "gamma_scale": GAMMA_SCALE,
                          "horizon": H, "dt": DT, "tau_zero_frac": 0.0}
    with pytest.raises(ValueError):
        FlowPolicy(kind="bc")
    with pytest.raises(ValueError):
        FlowPolicy(tau_zero_frac=1.0)


def test_tau_zero_frac_puts_that_share_of_the_batch_at_tau_zero():
    g = torch.Generator().manual_seed(0)
    uniform = FlowPolicy().sample_tau(20_000, g)
    assert float((uniform == 0).float().mean()) == 0.0 and abs(float(uniform.mean()) - 0.5) < 0.01
    mixed = FlowPolicy(tau_zero_frac=0.3).sample_tau(20_000, torch.Generator().manual_seed(0))
    assert abs(float((mixed == 0).float().mean()) - 0.3) < 0.01
    rest = mixed[mixed > 0]
    assert abs(float(rest.mean()) - 0.5) < 0.01


# ------------------------------------------------------------------------------ losses
def _tiny():
    """One sample, H = 2: expert commands (1, 0, 0) then (0, 1, 0); tau = 0.5, z0 = 0."""
    A = torch.tensor([[[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]])
    z1 = GAMMA_SCALE * A.reshape(1, 6)
    z0 = torch.zeros(1, 6)
    tau = torch.tensor([0.5])
    return A, z0, z1, tau


def test_flow_and_state_loss_hand_computed_translation():
    A, z0, z1, tau = _tiny()
    v = (z1 - z0).clone()                                # the exact target velocity
    l_flow, l_state = flow_losses(v, z0, z1, tau, A)
    assert float(l_flow) == pytest.approx(0.0, abs=1e-12)
    assert float(l_state) == pytest.approx(0.0, abs=1e-12)
    delta = 2.0
    v[0, 0] += delta                                     # error in v_x of step 0
    l_flow, l_state = flow_losses(v, z0, z1, tau, A)
    assert float(l_flow) == pytest.approx(delta ** 2 / 6)            # per-entry mean of Eq. (5)
    # Eq. (6): z1_hat = z_tau + (1 - tau) v -> A_hat v_x0 off by 0.5 delta / gamma = 0.1 m/s;
    # x is then off by 0.1 * dt at both steps, y and theta are exact.
    ex = 0.5 * delta / GAMMA_SCALE * DT
    assert float(l_state) == pytest.approx((ex ** 2 + ex ** 2) / 2, rel=1e-5)


def test_state_loss_hand_computed_rotation():
    A, z0, z1, tau = _tiny()
    v = (z1 - z0).clone()
    delta = 3.0
    v[0, 2] += delta                                     # error in omega of step 0
    l_flow, l_state = flow_losses(v, z0, z1, tau, A)
    eps = 0.5 * delta / GAMMA_SCALE                      # omega_0 of A_hat
    th1 = eps * DT
    # step 1: (0.05, 0, th1) vs (0.05, 0, 0); step 2 applies (0, 1, 0) at heading th1
    e1 = th1 ** 2
    e2 = (math.sin(th1) * DT) ** 2 + ((math.cos(th1) - 1) * DT) ** 2 + th1 ** 2
    assert float(l_flow) == pytest.approx(delta ** 2 / 6)
    assert float(l_state) == pytest.approx((e1 + e2) / 2, rel=1e-4)


def test_total_loss_and_action_only_variant():
    obs = torch.randn(8, 24)
    act = torch.rand(8, H, 3) * 2 - 1
    for kind in ("pierflow", "pierflow-action-only"):
        m = _model(kind)
        g = torch.Generator().manual_seed(3)
        loss, terms = m.compute_loss(obs, act, generator=g)
        assert set(terms) == {"flow", "state", "total"}
        if kind == "pierflow":
            assert terms["total"] == pytest.approx(terms["flow"] + LAMBDA_PHYS * terms["state"], rel=1e-5)
        else:
            assert terms["total"] == pytest.approx(terms["flow"], rel=1e-6)
        assert float(loss.detach()) == pytest.approx(terms["total"], rel=1e-6)
        assert terms["state"] > 0


def test_gradient_flows_through_state_loss():
    m = _model().train()
    obs, act = torch.randn(4, 24), torch.rand(4, H, 3)
    z1 = GAMMA_SCALE * act.reshape(4, -1)
    z0, tau = torch.randn(4, 60), torch.rand(4)
    z_tau = (1 - tau[:, None]) * z0 + tau[:, None] * z1
    v = m.net(obs, z_tau, tau)
    _, l_state = flow_losses(v, z0, z1, tau, act)
    l_state.backward()
    grads = [p.grad for p in m.parameters() if p.requires_grad]
    assert all(g is not None for g in grads)
    first = m.net.mlp[0].weight.grad
    assert float(first.abs().sum()) > 0                 # reaches the first layer through the rollout
    # and the two variants really optimise different objectives
    m2 = _model("pierflow-action-only").train()
    m2.load_state_dict(m.state_dict())
    for mm in (m, m2):
        mm.zero_grad()
        loss, _ = mm.compute_loss(obs, act, generator=torch.Generator().manual_seed(1))
        loss.backward()
    assert not torch.allclose(m.net.mlp[0].weight.grad, m2.net.mlp[0].weight.grad)


# ------------------------------------------------------------------------------ sampler
def test_euler_sampler_constant_field():
    m = _model()
    with torch.no_grad():
        last = m.net.mlp[-1]
        last.weight.zero_()
        last.bias.copy_(torch.arange(60, dtype=torch.float32) / 10)
    z0 = torch.randn(3, 60)
    for k in (1, 4):
        out = m.sample(torch.randn(3, 24), z0=z0, k=k)
        assert out.shape == (3, H, 3)
        expect = (z0 + last.bias) / GAMMA_SCALE            # constant velocity: exact for any k
        assert torch.allclose(out.reshape(3, 60), expect, atol=1e-5)
    z, path = m.integrate(torch.randn(3, 24), z0, k=4, return_path=True)
    assert path.shape == (5, 3, 60) and torch.allclose(path[0], z0) and torch.allclose(path[-1], z)


def test_latent_bank_fixed_and_consistent():
    b2, b8 = latent_bank(2), latent_bank(8)
    assert b2.shape == (2, 60) and b2.dtype == np.float32
    assert np.all(b2[0] == 0)                            # z_0^(1) = 0, the noise mean
    assert np.array_equal(b8[:2], b2)                    # rows never depend on M
    assert np.array_equal(latent_bank(4, seed=0), latent_bank(4, seed=0))
    assert not np.array_equal(latent_bank(4, seed=1)[1:], latent_bank(4, seed=0)[1:])
    assert abs(float(b8[1:].std()) - 1.0) < 0.15


def test_zero_noise_candidate_is_deterministic_and_matches_module():
    m = _model()
    scen = sample(3, "eval")
    view = BatchSim([scen]).view([0]).item(0)
    c1, c2 = PierFlowController(m, M=4), PierFlowController(m, M=4)
    p1, p2 = c1.plan(view), c2.plan(view)
    assert np.array_equal(p1.info["candidates"], p2.info["candidates"])
    assert np.array_equal(c1.plan(view).info["candidates"], p1.info["candidates"])
    obs = torch.tensor(np.repeat(view.obs[None], 4, 0), dtype=torch.float32)
    for k in (1, 3):
        c = PierFlowController(m, M=4, k=k)
        ref = m.sample(obs, z0=torch.from_numpy(c.bank_np), k=k).numpy()   # the plain module path
        got = c.plan(view).info["candidates"]
        assert np.allclose(got, ref, atol=1e-5)
    assert p1.chunk.shape == (H, 3) and len(p1.info["costs"]) == 4
    assert np.array_equal(p1.chunk, p1.info["candidates"][p1.info["chosen"]])
    z = c1.network_forward(view)
    assert tuple(z.shape) == (1, 4, 60)


def test_plan_batch_equals_plan_and_one_forward():
    m = _model()
    ctrl = PierFlowController(m, M=3)
    sim = BatchSim([sample(i, "eval") for i in range(4)])
    view = sim.view()
    batch = ctrl.plan_batch(view)
    single = np.stack([ctrl.plan(view.item(i)).chunk for i in range(4)])
    assert batch.shape == (4, H, 3)
    assert np.allclose(batch, single, atol=1e-5)
    orig = ctrl._mlp_tail                                # count the batched network calls
    rows = []
    ctrl._mlp_tail = lambda x: (rows.append(x.shape[0]), orig(x))[1]
    ctrl.plan_batch(view)
    assert rows == [4 * 3]                               # ONE batched forward over N * M rows


def _with_candidates(ctrl, cands):
    """``ctrl`` whose network returns the fixed candidate chunks ``cands (M, H, 3)`` for any
    observation, in plan (scaled, as ``_single``) and plan_batch (unscaled, as ``candidates``)."""
    ctrl._single = lambda obs: cands.reshape(len(cands), -1) * ctrl.network.gamma_scale
    ctrl.candidates = lambda obs: cands[None]
    return ctrl


def test_checked_scores_more_of_each_candidate_but_executes_E():
    """``checked`` sets how many commands Eq. (10) scores; the robot still runs E of the chunk."""
    m = _model()
    view = BatchSim([sample(3, "eval")]).view([0]).item(0)
    view.obs[3:5] = 0.0                                  # the robot at rest: threats move at v_rel
    view.threats[:] = [[0.6, 0.0, 0.0, 0.0, 0.25], [-5.2, 0, 0, 0, 0], [-5.2, 0, 0, 0, 0]]
    late = np.tile([-1.0, 0.0, 0.0], (H, 1))
    late[5:] = [3.0, 0.0, 0.0]                           # safe for 5 commands, then into the obstacle
    cands = np.stack([late, np.tile([-1.0, 0.0, 0.0], (H, 1))])
    batched = SimpleNamespace(obs=view.obs[None], threats=view.threats[None])   # what plan_batch reads
    picks = {}
    for checked in (None, 2, 20):
        ctrl = _with_candidates(PierFlowController(m, M=2, checked=checked), cands)
        chunk = ctrl.plan_batch(batched)[0]
        picks[checked] = (ctrl.plan(view).info["chosen"], [np.array_equal(chunk, c) for c in cands].index(True))
        assert ctrl.execute_steps == 2
    assert picks[None] == picks[2] == (0, 0)     # E = 2: both cost 0, the tie goes to index 0
    assert picks[20] == (1, 1)                   # the whole chunk: the late intrusion counts
    with pytest.raises(ValueError, match="checked"):
        PierFlowController(m, checked=0)


def test_latent_scale_widens_the_bank_but_keeps_the_noise_mean():
    m = _model()
    view = BatchSim([sample(3, "eval")]).view([0]).item(0)
    base, wide = PierFlowController(m, M=4), PierFlowController(m, M=4, latent_scale=2.0)
    assert np.array_equal(wide.bank_np, 2.0 * base.bank_np) and not wide.bank_np[0].any()
    cb, cw = base.plan(view).info["candidates"], wide.plan(view).info["candidates"]
    assert np.allclose(cb[0], cw[0], atol=1e-6)          # z = 0 is the same candidate
    assert not np.allclose(cb[1:], cw[1:], atol=1e-3)    # the others move with their latents
    assert np.allclose(PierFlowController(m, M=4, latent_scale=1.0).plan(view).chunk, base.plan(view).chunk)
    for bad in (0.0, -1.0, float("nan")):
        with pytest.raises(ValueError, match="latent_scale"):
            PierFlowController(m, latent_scale=bad)


# ------------------------------------------------------------------------------ selector
def test_selector_picks_the_safe_candidate():
    # an obstacle 0.6 m ahead (radius 0.25): inflated reach 0.2 + 0.2 + 0.25 = 0.65 m
    threats = np.array([[0.6, 0.0, 0.0, 0.0, 0.25], [-5.2, 0, 0, 0, 0], [-5.2, 0, 0, 0, 0]])
    fwd = np.tile([1.0, 0.0, 0.0], (H, 1))
    back = np.tile([-1.0, 0.0, 0.0], (H, 1))
    cands = np.stack([fwd, back])
    idx, costs = select(cands, threats, ego_v=np.zeros(2), E=2)
    assert idx == 1 and costs[0] > costs[1]
    # by hand: forward poses x = 0.05, 0.10 -> intrusions 0.65 - 0.55, 0.65 - 0.50
    assert costs[0] == pytest.approx(W_OBS * (0.10 ** 2 + 0.15 ** 2), rel=1e-6)
    # backing away: intrusions 0.65 - 0.65 = 0, 0.65 - 0.70 < 0 -> zero
    assert costs[1] == pytest.approx(0.0, abs=1e-9)
    # only the first E steps count: a violation later in the chunk is ignored
    late = back.copy()
    late[5:] = 3.0
    assert select(np.stack([fwd, late]), threats, np.zeros(2), E=2)[0] == 1
    # chassis limits: 1.5 m/s costs W_LIMIT * 0.5^2 per step
    fast = np.tile([-1.5, 0.0, 0.0], (H, 1))
    c = feasibility_cost(np.stack([back, fast]), threats, np.zeros(2), E=2, detail=True)
    assert c["c_vel"][1] == pytest.approx(W_LIMIT * 0.25 * 2) and c["c_vel"][0] == 0
    spin = np.tile([0.0, 0.0, 2.0], (H, 1))
    assert feasibility_cost(spin[None], threats, np.zeros(2), E=2, detail=True)["c_yaw"][0] == \
        pytest.approx(W_LIMIT * 1.0 * 2)
    # ties go to the noise-mean candidate (index 0)
    assert select(np.stack([back, back]), threats, np.zeros(2))[0] == 0


def test_perceive_all_scores_an_obstacle_beyond_the_K_threats():
    """With ``perceive="all"`` Eq. (10) sees a fourth obstacle that the K = 3 threats leave out."""
    m = _model()
    view = BatchSim([sample(3, "eval")]).view([0]).item(0)
    view.state[:] = [0, 0, 0, 0, 0, 0]
    view.obs[3:5] = 0.0
    far = [[0.0, y, 0.0, 0.0, 0.2] for y in (2.0, 2.5, 3.0)]      # three still ones, 2-3 m to the left
    view.obstacles = np.array(far + [[0.5, 0.0, 2.0, 0.0, 0.2]])  # a fourth, ahead and moving away fast
    view.mask = np.ones(4, bool)
    view.threats[:] = [[f[0], f[1], 0, 0, f[4]] for f in far]     # what K = 3 keeps (the fast one gets away)
    fwd, back = np.tile([1.0, 0.0, 0.0], (H, 1)), np.tile([-1.0, 0.0, 0.0], (H, 1))
    cands = np.stack([fwd, back])
    picks = {}
    for perceive in ("threats", "all"):
        ctrl = _with_candidates(PierFlowController(m, M=2, perceive=perceive), cands)
        batched = SimpleNamespace(obs=view.obs[None], threats=view.threats[None], state=view.state[None],
                                  obstacles=view.obstacles[None], mask=view.mask[None])
        chunk = ctrl.plan_batch(batched)[0]
        picks[perceive] = (ctrl.plan(view).info["chosen"], int(np.array_equal(chunk, back)))
    assert picks["threats"] == (0, 0)                    # blind to it: the tie goes to index 0
    assert picks["all"] == (1, 1)                        # it scores the fourth: forward intrudes
    with pytest.raises(ValueError, match="perceive"):
        PierFlowController(m, perceive="some")


def _assert_batch_matches_single(model, tie):
    """plan_batch chooses, for each robot, the chunk plan chooses for it alone, with this tie rule."""
    sim = BatchSim([sample(i, "eval") for i in range(4)])
    ctrl = PierFlowController(model, M=6, latent_scale=3.0, tie=tie)
    view = sim.view()
    single = np.stack([ctrl.plan(view.item(i)).chunk for i in range(4)])
    assert np.allclose(ctrl.plan_batch(view), single, atol=1e-5)


def test_choose_breaks_a_tie_by_index_or_nearest_the_noise_mean():
    mean = np.tile([1.0, 0.0, 0.0], (H, 1))
    far, near = mean + 0.5, mean + 0.1
    cands = np.stack([mean, far, near])
    assert choose([1.0, 0.0, 0.0], cands) == 1                  # the paper's argmin: the lowest index
    assert choose([1.0, 0.0, 0.0], cands, "nearest") == 2       # the tied chunk nearest candidate 0
    assert choose([0.0, 0.0, 0.0], cands, "nearest") == 0       # candidate 0 itself when it ties
    assert choose([1.0, 0.5, 0.7], cands, "nearest") == 1       # no tie: the argmin either way
    batch = np.stack([cands, cands[[0, 2, 1]]])
    assert choose(np.array([[1.0, 0, 0], [1.0, 0, 0]]), batch, "nearest").tolist() == [2, 1]
    with pytest.raises(ValueError, match="tie"):
        choose([0.0], cands[:1], "random")
    m = _model()
    _assert_batch_matches_single(m, "nearest")
    with pytest.raises(ValueError, match="tie"):
        PierFlowController(m, tie="first")


def test_choose_goal_gives_a_tie_to_the_chunk_that_ends_nearest_the_goal():
    ahead, left, back = (np.tile(u, (H, 1)) for u in ([1.0, 0, 0], [0, 1.0, 0], [-1.0, 0, 0]))
    cands = np.stack([back, ahead, left])
    goal_ahead, goal_left = [2.0, 1.0, 0.0], [2.0, 0.0, 1.0]     # s_goal = [d_g, cos a_g, sin a_g]
    assert choose([0.0, 0.0, 0.0], cands, "goal", goal_ahead) == 1
    assert choose([0.0, 0.0, 0.0], cands, "goal", goal_left) == 2
    assert choose([0.0, 1.0, 0.0], cands, "goal", goal_ahead) == 2    # only the tied chunks compete
    batch = np.stack([cands, cands])
    assert choose(np.zeros((2, 3)), batch, "goal", np.array([goal_ahead, goal_left])).tolist() == [1, 2]
    with pytest.raises(ValueError, match="goal"):
        choose([0.0, 0.0, 0.0], cands, "goal")
    _assert_batch_matches_single(_model(), "goal")


def test_selector_predicts_obstacles_at_their_own_velocity():
    # a world-static obstacle seen from a robot moving forward at 1 m/s has v_rel = -1 m/s
    chunk = np.tile([1.0, 0.0, 0.0], (H, 1))[None]
    static = np.array([[0.6, 0.1, 0.0, 0.0, 0.25]])
    moving_rel = np.array([[0.6, 0.1, -1.0, 0.0, 0.25]])
    a = feasibility_cost(chunk, static, None, E=2)
    b = feasibility_cost(chunk, moving_rel, np.array([1.0, 0.0]), E=2)
    assert np.allclose(a, b) and a[0] > 0


def test_selector_single_query_path_agrees_with_numpy():
    rng = np.random.default_rng(0)
    for _ in range(50):
        M = int(rng.integers(1, 6))
        cands = rng.normal(0, 0.9, (M, H, 3))
        thr = np.c_[rng.normal(0, 0.5, (3, 2)), rng.normal(0, 1, (3, 2)), rng.uniform(0, 0.3, 3)]
        ego = rng.normal(0, 0.5, 2)
        for E_ in (1, 2, 4):
            assert np.allclose(feasibility_cost(cands, thr, ego, E=E_), feasibility_cost_single(cands, thr, ego, E=E_))
    batch = rng.normal(0, 0.9, (5, 2, H, 3))
    thr = rng.normal(0, 0.5, (5, 3, 5))
    thr[..., 4] = 0.25
    ego = rng.normal(0, 0.5, (5, 2))
    full = feasibility_cost(batch, thr, ego)
    assert full.shape == (5, 2)
    assert np.allclose(full, [feasibility_cost(batch[i], thr[i], ego[i]) for i in range(5)])


# ------------------------------------------------------------------------------ controller
def test_controller_interface_and_closed_loop():
    m = _model()
    ctrl = PierFlowController(m, M=2, k=1, E=2)
    assert ctrl.name == "pierflow" and ctrl.learned and ctrl.execute_steps == 2
    assert ctrl.network is m
    scen = sample(0, "eval")
    scen.max_time_s = 1.0
    res = run_episode(scen, ctrl)
    assert res.outcome in ("success", "collision", "timeout") and len(res.latency_ms) > 0
    res_b = run_batch([scen], ctrl)[0]
    assert res_b.outcome == res.outcome and res_b.time_s == pytest.approx(res.time_s)
    off = PierFlowController(m, M=2, use_selector=False)
    view = View.from_world(0.0, scen.start, scen.goal, scen.obstacles)
    assert off.plan(view).info["chosen"] == 0


def test_checkpoint_round_trip_and_refusals(tmp_path):
    m = _model("pierflow-action-only")
    path = tmp_path / "flow"
    save_checkpoint(path, m, extra={"note": "test"})
    m2, cfg = load_checkpoint(path, expect_kind="pierflow-action-only")
    assert cfg["model"]["kind"] == "pierflow-action-only" and cfg["note"] == "test"
    assert isinstance(m2, FlowPolicy) and m2.kind == "pierflow-action-only" and not m2.physics
    obs, z0 = torch.randn(2, 24), torch.randn(2, 60)
    assert torch.allclose(m.sample(obs, z0=z0), m2.sample(obs, z0=z0))
    assert torch.equal(m.net.normalizer.std, m2.net.normalizer.std)     # normalisation travels along
    ctrl = load_controller("pierflow-action-only", checkpoint=path, M=3, k=2)
    assert ctrl.name == "pierflow-action-only" and ctrl.M == 3 and ctrl.k == 2
    with pytest.raises(CheckpointError, match="expected 'pierflow'"):
        load_checkpoint(path, expect_kind="pierflow")
    wpath = tmp_path / "flow.safetensors"
    data = wpath.read_bytes()
    wpath.write_bytes(data[: len(data) // 2])             # truncated
    with pytest.raises(CheckpointError, match="SHA-256"):
        make_controller(checkpoint=path)
    corrupt = bytearray(data)
    corrupt[len(data) // 2] ^= 0xFF                       # one flipped byte
    wpath.write_bytes(bytes(corrupt))
    with pytest.raises(CheckpointError, match="truncated or corrupted"):
        load_checkpoint(path)
    (tmp_path / "flow.json").write_text("{not json")
    with pytest.raises(CheckpointError, match="not valid JSON"):
        load_checkpoint(path)


def test_reference_policy_loads_in_one_call():
    from pierflow.policies.pierflow_controller import CHECKPOINTS
    ref = CHECKPOINTS["pierflow"].with_suffix(".json")
    if not ref.exists():
        with pytest.raises(CheckpointError, match="python -m pierflow train"):
            load_controller("pierflow")
        return
    ctrl = load_controller("pierflow", M=4)
    assert ctrl.M == 4 and ctrl.network.kind == "pierflow"
    assert ctrl.checkpoint_config["training"]["epochs_done"] >= 1
    scen = sample(0, "eval")
    plan = ctrl.plan(View.from_world(0.0, scen.start, scen.goal, scen.obstacles))
    assert plan.info["candidates"].shape == (4, H, 3) and np.all(np.isfinite(plan.chunk))



def test_onnx_backends_match_torch():
    """fp32 ONNX equals torch (single, batched, k > 1); int8 stays within a small, stated error."""
    m = _model()
    with pytest.raises(ValueError, match="backend must be one of"):
        PierFlowController(m, backend="tensorflow")
    if not ort_backend.available():
        assert PierFlowController(m, M=3, backend="auto").backend == "torch"
        with pytest.raises(ImportError):
            PierFlowController(m, backend="onnx")
        return
    assert PierFlowController(m, M=3, backend="auto").backend == DEFAULT_BACKEND
    view = BatchSim([sample(1, "eval")]).view([0]).item(0)
    obs = np.random.default_rng(0).standard_normal((4, 24)).astype(np.float32)
    for k in (1, 3):
        ref = PierFlowController(m, M=3, k=k, backend="torch")
        fp = PierFlowController(m, M=3, k=k, backend="onnx")
        assert fp.backend == "onnx"
        assert np.allclose(fp.plan(view).info["candidates"], ref.plan(view).info["candidates"], atol=1e-5)
        assert np.allclose(fp.candidates(obs), ref.candidates(obs), atol=1e-5)
    ref, q = PierFlowController(m, M=3, backend="torch"), PierFlowController(m, M=3, backend="onnx-int8")
    err = np.abs(q.candidates(obs) - ref.candidates(obs))
    assert 0 < err.max() < 0.05, err.max()        # int8 is not float32, but close (chassis limits are 1)
    assert np.allclose(q.plan(view).info["candidates"], q.candidates(view.obs[None])[0], atol=1e-6)
    # int8 quantises each query on its own range: a row of a batch is that query alone, bit for bit
    alone = np.concatenate([q.candidates(o[None]) for o in obs])
    assert np.array_equal(q.candidates(obs), alone)
    bare = q._ort.single.run(None, {"obs": obs})[0] * q._inv_gamma       # one dynamic-quantised call for all
    assert not np.array_equal(bare.reshape(alone.shape), alone)          # would not be


@pytest.mark.skipif(not ort_backend.available(), reason="onnxruntime is not installed")
def test_int8_benchmark_episodes_replay_one_by_one():
    """The lockstep benchmark of the int8 default makes the decisions of single queries, so an episode
    replayed alone (chapter 08) has the outcome, time and clearance the benchmark recorded."""
    ctrl = PierFlowController(_model(), backend="onnx-int8")
    scen = [sample(i, "eval") for i in range(6)]
    lock = [r.row("pierflow") for r in run_batch(scen, ctrl)]
    alone = [run_episode(s, ctrl).row("pierflow") for s in scen]
    assert lock == alone
