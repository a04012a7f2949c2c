"""BC-MLP, DDPM and DDIM: schedule and steps against diffusers, losses, controllers' chunks."""
import math

import numpy as np
import pytest
import torch

import pierflow
from pierflow.config import CHUNK_DIM, GAMMA_SCALE, V_MAX, W_MAX, H
from pierflow.env.controller import View
from pierflow.policies import diffusion
from pierflow.policies.bc import BCController, BCPolicy
from pierflow.policies.diffusion import DiffusionController, DiffusionPolicy
from pierflow.policies.networks import CheckpointError, load_checkpoint, save_checkpoint

torch.set_num_threads(1)
diffusers = pytest.importorskip("diffusers")


def _ddpm_ref(prediction_type="epsilon", **kw):
    return diffusers.DDPMScheduler(num_train_timesteps=100, beta_schedule="squaredcos_cap_v2",
                                   clip_sample=True, clip_sample_range=10.0, prediction_type=prediction_type,
                                   variance_type="fixed_small", **kw)


def _ddim_ref(clip=10.0, prediction_type="epsilon"):
    return diffusers.DDIMScheduler(num_train_timesteps=100, beta_schedule="squaredcos_cap_v2",
                                   clip_sample=True, clip_sample_range=clip, prediction_type=prediction_type,
                                   set_alpha_to_one=True, steps_offset=0, timestep_spacing="leading")


# ----------------------------------------------------------------------------------------
# schedule and sampler steps against diffusers
# ----------------------------------------------------------------------------------------
def test_schedule_matches_diffusers():
    ours = diffusion.make_schedule(100)
    ref = _ddpm_ref()
    assert np.allclose(ours["betas"], ref.betas.numpy(), atol=1e-6)
    assert np.allclose(ours["alphas_cumprod"], ref.alphas_cumprod.numpy(), rtol=1e-5, atol=1e-7)
    # independent check of the cosine formula at one index, and the 0.999 cap at the end
    abar = lambda u: math.cos((u + 0.008) / 1.008 * math.pi / 2) ** 2  # noqa: E731
    assert ours["alphas_cumprod"][49] == pytest.approx(abar(0.5) / abar(0.0), rel=1e-9)
    assert ours["betas"][-1] == pytest.approx(0.999)


def test_timesteps_match_diffusers():
    ddpm, ddim = _ddpm_ref(), _ddim_ref()
    ddpm.set_timesteps(100)
    ddim.set_timesteps(8)
    assert diffusion.timesteps(100, 100).tolist() == ddpm.timesteps.tolist()
    assert diffusion.timesteps(100, 8).tolist() == ddim.timesteps.tolist() == list(range(84, -1, -12))


@pytest.mark.parametrize("pred", ["epsilon", "sample"])
@pytest.mark.parametrize("t,clip", [(84, 10.0), (36, 10.0), (0, 10.0), (84, 1.0), (12, 1.0)])
def test_one_ddim_step_matches_diffusers(t, clip, pred):
    ref = _ddim_ref(clip, pred)
    ref.set_timesteps(8)
    g = torch.Generator().manual_seed(t)
    x = 4.0 * torch.randn(5, CHUNK_DIM, generator=g)
    out = torch.randn(5, CHUNK_DIM, generator=g) * (0.7 * clip if pred == "sample" else 1.0)
    want = ref.step(out, t, x, eta=0.0).prev_sample
    c = diffusion.ddim_coefficients(diffusion.make_schedule(100)["alphas_cumprod"], t, t - 12)
    got, x0 = diffusion.ddim_step(x, out, c, clip=clip, prediction_type=pred)
    assert torch.allclose(got, want, atol=1e-4, rtol=1e-5)
    assert float(x0.abs().max()) <= clip


@pytest.mark.parametrize("pred", ["epsilon", "sample"])
@pytest.mark.parametrize("t", [99, 50, 1, 0])
def test_one_ddpm_step_matches_diffusers(t, pred):
    ref = _ddpm_ref(pred)
    ref.set_timesteps(100)
    g = torch.Generator().manual_seed(100 + t)
    x = 3.0 * torch.randn(4, CHUNK_DIM, generator=g)
    out = torch.randn(4, CHUNK_DIM, generator=g) * (5.0 if pred == "sample" else 1.0)
    want = ref.step(out, t, x, generator=torch.Generator().manual_seed(7)).prev_sample
    noise = torch.randn(4, CHUNK_DIM, generator=torch.Generator().manual_seed(7))   # what diffusers drew
    c = diffusion.ddpm_coefficients(diffusion.make_schedule(100)["alphas_cumprod"], t, t - 1)
    got, _ = diffusion.ddpm_step(x, out, c, clip=10.0, noise=noise, prediction_type=pred)
    assert torch.allclose(got, want, atol=1e-4, rtol=1e-5)


@pytest.mark.parametrize("method", ["ddpm", "ddim"])
def test_exact_epsilon_denoises_a_point_mass(method):
    """With the exact noise of a point-mass data set, both chains end on that point."""
    model = DiffusionPolicy(hidden=8)
    abar = model.alphas_cumprod
    mu = torch.linspace(-0.9, 0.9, CHUNK_DIM)[None] * model.clip
    x = torch.randn(3, CHUNK_DIM, generator=torch.Generator().manual_seed(0))
    g = torch.Generator().manual_seed(1)
    step = diffusion.ddpm_step if method == "ddpm" else diffusion.ddim_step
    for c in model.sampler(method):
        eps = (x - math.sqrt(abar[c["t"]]) * mu) / math.sqrt(1 - abar[c["t"]])   # the optimal eps
        args = (torch.randn(3, CHUNK_DIM, generator=g),) if method == "ddpm" else ()
        x, _ = step(x, eps, c, model.clip, *args)
    assert torch.allclose(x, mu.expand(3, -1), atol=1e-3)


@pytest.mark.parametrize("pred", ["sample", "epsilon"])
def test_fast_denoise_equals_the_plain_network_loop(pred):
    """``denoise`` (normalise once, precomputed phi) gives what net.forward + the steps give."""
    torch.manual_seed(0)
    model = DiffusionPolicy(prediction_type=pred)
    obs = torch.randn(3, 24)
    model.net.normalizer.fit(torch.randn(100, 24) * 2 + 1)
    bank = diffusion.noise_bank(8, seed=3)
    fast = model.denoise(obs, "ddim", noise=bank)
    x = bank[0].expand(3, -1).clone()
    for c in model.sampler("ddim"):
        with torch.no_grad():
            eps = model.net(obs, x, torch.full((3,), c["t"] / 100.0))
        x, _ = diffusion.ddim_step(x, eps, c, model.clip, prediction_type=pred)
    assert torch.allclose(fast, x, atol=1e-4)


# ----------------------------------------------------------------------------------------
# losses and a tiny fit
# ----------------------------------------------------------------------------------------
def _toy_data(n=64, seed=0):
    g = torch.Generator().manual_seed(seed)
    obs = torch.randn(n, 24, generator=g)
    w = torch.randn(24, CHUNK_DIM, generator=g) * 0.05
    actions = torch.tanh(obs @ w).reshape(n, H, 3) * 0.8
    return obs, actions


def test_bc_loss_is_mse_on_the_scaled_chunk_and_it_fits():
    torch.manual_seed(0)
    model = BCPolicy(hidden=128)
    obs, actions = _toy_data()
    model.net.normalizer.fit(obs)
    loss, terms = model.compute_loss(obs, actions)
    with torch.no_grad():
        want = torch.mean((model.net(obs) - GAMMA_SCALE * actions.reshape(64, -1)) ** 2)
    assert float(loss.detach()) == pytest.approx(float(want), rel=1e-5)
    assert terms["total"] == pytest.approx(float(loss.detach()))
    opt = torch.optim.Adam(model.parameters(), lr=1e-3)
    first = float(loss.detach())
    for _ in range(150):
        opt.zero_grad()
        loss, _ = model.compute_loss(obs, actions)
        loss.backward()
        opt.step()
    assert float(loss.detach()) < 0.1 * first
    assert model.sample(obs).shape == (64, H, 3)


def test_ddpm_loss_is_the_noise_regression_and_it_learns():
    torch.manual_seed(0)
    model = DiffusionPolicy(hidden=128, prediction_type="epsilon")
    obs, actions = _toy_data()
    model.net.normalizer.fit(obs)
    t = torch.randint(0, 100, (64,))
    noise = torch.randn(64, CHUNK_DIM)
    loss, terms = model.compute_loss(obs, actions, t=t, noise=noise)
    abar = torch.tensor(model.alphas_cumprod, dtype=torch.float32)[t, None]
    x_t = abar.sqrt() * model.gamma_scale * actions.reshape(64, -1) + (1 - abar).sqrt() * noise
    with torch.no_grad():
        want = torch.mean((model.net(obs, x_t, t / 100.0) - noise) ** 2)
    assert float(loss.detach()) == pytest.approx(float(want), rel=1e-5)
    opt = torch.optim.Adam(model.parameters(), lr=1e-3)
    losses = []
    for _ in range(200):
        opt.zero_grad()
        loss, terms = model.compute_loss(obs, actions)
        loss.backward()
        opt.step()
        losses.append(terms["total"])
    assert np.mean(losses[-20:]) < 0.7 * np.mean(losses[:20])   # noise regression has a floor


def test_x0_loss_is_the_sample_regression_and_x0_error_matches_it():
    torch.manual_seed(0)
    model = DiffusionPolicy(hidden=128)            # prediction_type "sample" by default
    assert model.prediction_type == "sample" and model.config()["prediction_type"] == "sample"
    obs, actions = _toy_data()
    model.net.normalizer.fit(obs)
    t = torch.full((64,), 84)
    noise = torch.randn(64, CHUNK_DIM)
    loss, terms = model.compute_loss(obs, actions, t=t, noise=noise)
    x0 = model.gamma_scale * actions.reshape(64, -1)
    abar = float(model.alphas_cumprod[84])
    x_t = math.sqrt(abar) * x0 + math.sqrt(1 - abar) * noise
    with torch.no_grad():
        out = model.net(obs, x_t, t / 100.0)
    assert "x0" in terms and float(loss.detach()) == pytest.approx(float(torch.mean((out - x0) ** 2)), rel=1e-5)
    # the one-step x0 error is the same regression with x0_hat clipped, in unscaled units
    err = model.x0_error(obs, actions, 84, noise=noise)
    assert err == pytest.approx(float(torch.mean((out.clamp(-model.clip, model.clip) - x0) ** 2)), rel=1e-4)


def test_old_checkpoints_without_prediction_type_load_as_epsilon(tmp_path):
    import json
    model = DiffusionPolicy(hidden=16, prediction_type="epsilon")
    save_checkpoint(tmp_path / "old", model)
    cfg = json.loads((tmp_path / "old.json").read_text())
    del cfg["model"]["prediction_type"]              # as written before x0-prediction existed
    (tmp_path / "old.json").write_text(json.dumps(cfg))
    loaded, _ = load_checkpoint(tmp_path / "old", expect_kind="ddpm")
    assert loaded.prediction_type == "epsilon"
    with pytest.raises(ValueError, match="prediction_type"):
        DiffusionPolicy(prediction_type="v_prediction")


# ----------------------------------------------------------------------------------------
# checkpoints and controllers
# ----------------------------------------------------------------------------------------
def _random_views(n=16, seed=0):
    from pierflow.env import scenarios
    rng = np.random.default_rng(seed)
    views = []
    for i in range(n):
        sc = scenarios.sample(i, "val")
        state = sc.start.copy()
        state[:2] += rng.uniform(0, 2.5, 2)
        state[3:6] = rng.uniform(-1, 1, 3)
        views.append(View.from_world(0.0, state, sc.goal, sc.obstacles_at(rng.uniform(0, 3)),
                                     u_prev=rng.uniform(-1, 1, 3)))
    return views


def _batched(views):
    return View(t=np.zeros(len(views)), state=np.stack([v.state for v in views]),
                goal=np.stack([v.goal for v in views]), obstacles=np.stack([v.obstacles for v in views]),
                mask=np.stack([v.mask for v in views]), u_prev=np.stack([v.u_prev for v in views]))


@pytest.fixture(scope="module")
def ckpts(tmp_path_factory):
    d = tmp_path_factory.mktemp("ckpt")
    torch.manual_seed(1)
    bc, dd = BCPolicy(), DiffusionPolicy()
    save_checkpoint(d / "bc", bc, {"note": "untrained"})
    save_checkpoint(d / "ddpm", dd, {"note": "untrained"})
    return d


def test_checkpoints_round_trip_and_refuse_the_wrong_kind(ckpts):
    m, cfg = load_checkpoint(ckpts / "ddpm", expect_kind="ddpm")
    assert isinstance(m, DiffusionPolicy) and cfg["model"]["num_train_steps"] == 100
    assert cfg["model"]["gamma_scale"] == diffusion.DIFFUSION_SCALE == 1.0   # Diffusion Policy's [-1, 1]
    assert cfg["model"]["clip_sample_range"] == diffusion.DIFFUSION_SCALE * V_MAX
    with pytest.raises(CheckpointError):
        pierflow.load_controller("bc", checkpoint=ckpts / "ddpm")


@pytest.mark.parametrize("name", ["bc", "ddpm", "ddim"])
def test_controllers_return_finite_in_limit_reproducible_chunks(name, ckpts):
    ck = ckpts / ("bc" if name == "bc" else "ddpm")
    kw = {} if name == "bc" else {"fresh_noise": False}      # the fixed bank: batched == one by one
    kw["backend"] = "torch"     # int8 quantises each call's inputs by its range: batches differ (test_backends.py)
    ctrl = pierflow.load_controller(name, checkpoint=ck, **kw)
    assert ctrl.name == name and ctrl.learned and ctrl.execute_steps == 2
    views = _random_views(6 if name == "ddpm" else 16)
    lim = np.array([V_MAX, V_MAX, W_MAX])
    singles = []
    for v in views:
        chunk = ctrl.plan(v).chunk
        assert chunk.shape == (H, 3) and np.all(np.isfinite(chunk)) and np.all(np.abs(chunk) <= lim + 1e-6)
        singles.append(chunk)
    batch = ctrl.plan_batch(_batched(views))
    assert batch.shape == (len(views), H, 3)
    assert np.allclose(batch, np.stack(singles), atol=1e-4)          # batched = one by one (fixed noise bank)
    assert np.allclose(ctrl.plan(views[0]).chunk, singles[0])         # same decision twice
    out = ctrl.network_forward(views[0])
    assert tuple(out.shape) == (1, CHUNK_DIM)
    if name != "bc":
        assert ctrl.steps == (100 if name == "ddpm" else 8)


def test_ddim_and_ddpm_controllers_share_weights(ckpts):
    a = pierflow.load_controller("ddpm", checkpoint=ckpts / "ddpm")
    b = pierflow.load_controller("ddim", checkpoint=ckpts / "ddpm")
    for pa, pb in zip(a.network.parameters(), b.network.parameters()):
        assert torch.equal(pa, pb)
    assert isinstance(a, DiffusionController) and isinstance(b, BCController) is False


def test_reference_checkpoints_load_when_shipped():
    from pierflow.config import DATA_DIR
    for name, file in [("bc", "bc"), ("ddim", "ddpm")]:
        if not (DATA_DIR / "checkpoints" / f"{file}.json").exists():
            pytest.skip(f"reference checkpoint data/checkpoints/{file} not made yet")
        ctrl = pierflow.load_controller(name)
        chunk = ctrl.plan(_random_views(1)[0]).chunk
        assert np.all(np.isfinite(chunk))


def test_the_epsilon_checkpoint_stays_selectable_for_chapter_07():
    from pierflow.config import DATA_DIR
    path = DATA_DIR / "checkpoints" / "ddpm-epsilon"
    if not path.with_suffix(".json").exists():
        pytest.skip("data/checkpoints/ddpm-epsilon not shipped")
    ctrl = pierflow.load_controller("ddim", checkpoint=path)
    assert ctrl.model.prediction_type == "epsilon"
    assert np.all(np.isfinite(ctrl.plan(_random_views(1)[0]).chunk))


def test_fresh_noise_option_is_seeded_and_differs_from_the_bank(ckpts):
    from pierflow.policies.diffusion import make_ddim
    a = make_ddim(checkpoint=ckpts / "ddpm")                # fresh noise is the default
    v = _random_views(1)[0]
    first, second = a.plan(v).chunk, a.plan(v).chunk
    a.reset()
    assert np.allclose(a.plan(v).chunk, first)        # the stream restarts on reset
    assert not np.allclose(first, second)             # and moves on between decisions
