"""One backend for every learned row: BC, DDPM and DDIM on torch / ONNX float32 / ONNX int8.

The models are untrained (built here, random normaliser statistics so that the folding of the
normaliser into BC's first layer is exercised), saved and loaded through ``load_controller`` so
that the registry factories pass ``backend`` through.

Tolerances (measured on these untrained models, 50 random views, this machine's onnxruntime 1.23):
* float32 ONNX against torch: chunks agree to 3e-8, the raw network output to 4e-8 (asserted: 1e-4);
* int8 ONNX against torch, largest error over the 50 views: chunks 3.2e-4 batched / 7.0e-4 one by
  one (BC), 2.3e-3 / 5.7e-3 (DDIM 8 steps), 2.4e-3 / 5.8e-3 (DDPM 10 steps); raw network output
  7.0e-3 (BC, scaled chunk) and 7.2e-3 (denoiser) (asserted: 1e-2; the chassis limits are 1).
  On the shipped, trained checkpoints the same comparison gives larger numbers (their outputs are
  30 to 300 times larger): BC chunks 5.4e-2, DDIM / DDPM on ddpm-epsilon 8.4e-2 / 7.9e-2.
"""
import json

import numpy as np
import pytest
import torch
from test_bc_diffusion import _batched, _random_views  # the same scattered validation views

from pierflow import cli, load_controller
from pierflow.config import CHUNK_DIM
from pierflow.errors import PierflowError
from pierflow.eval import latency
from pierflow.policies import ort_backend
from pierflow.policies.bc import LIMITS, BCController, BCPolicy
from pierflow.policies.diffusion import DiffusionController, DiffusionPolicy
from pierflow.policies.networks import save_checkpoint

torch.set_num_threads(1)
pytest.importorskip("onnxruntime")
pytest.importorskip("onnx")

FP32_TOL = 1e-4          # float32 ONNX vs torch, chunks
INT8_TOL = 1e-2          # int8 ONNX vs torch, chunks and raw network output (measured <= 6e-3)
N_VIEWS = 50


def _randomise_normalizer(model):
    with torch.no_grad():
        model.net.normalizer.mean.normal_(0, 0.5)
        model.net.normalizer.std.uniform_(0.5, 2.0)
    return model


@pytest.fixture(scope="module")
def ckpts(tmp_path_factory):
    d = tmp_path_factory.mktemp("backend_ckpt")
    torch.manual_seed(1)
    save_checkpoint(d / "bc", _randomise_normalizer(BCPolicy()), {"note": "untrained"})
    save_checkpoint(d / "ddpm", _randomise_normalizer(DiffusionPolicy()), {"note": "untrained"})
    return d


@pytest.fixture(scope="module")
def views():
    v = _random_views(N_VIEWS)
    return v, _batched(v)


# (registry name, checkpoint file, extra keywords): DDPM with a few steps keeps the test short
CASES = [("bc", "bc", {}), ("ddim", "ddpm", {"fresh_noise": False}),
         ("ddpm", "ddpm", {"fresh_noise": False, "steps": 10})]


def _load(name, ckpts, backend, **kw):
    case = next(c for c in CASES if c[0] == name)
    return load_controller(name, checkpoint=ckpts / case[1], backend=backend, **{**case[2], **kw})


def _raw(out) -> np.ndarray:
    return out.numpy() if isinstance(out, torch.Tensor) else np.asarray(out)


# ----------------------------------------------------------------------------------------
# names and resolution
# ----------------------------------------------------------------------------------------
def test_unknown_backend_is_refused_naming_the_valid_ones(ckpts):
    for make in (lambda: BCController(BCPolicy(hidden=8), backend="tensorflow"),
                 lambda: DiffusionController(DiffusionPolicy(hidden=8), "ddim", backend="tensorflow"),
                 lambda: load_controller("bc", checkpoint=ckpts / "bc", backend="tensorflow"),
                 lambda: load_controller("ddim", checkpoint=ckpts / "ddpm", backend="tensorflow")):
        with pytest.raises(PierflowError, match="backend must be one of torch, onnx, onnx-int8, auto") as exc:
            make()
        assert isinstance(exc.value, ValueError)
    with pytest.raises(PierflowError, match="--backend must be one of"):
        latency.with_backend({}, ["bc"], "tensorflow")


def test_every_learned_controller_resolves_auto_the_same_way(ckpts):
    want = ort_backend.resolve("auto")
    assert want == ort_backend.DEFAULT_BACKEND == "onnx-int8"           # onnxruntime is installed here
    for name, _, _ in CASES:                                              # the factories' default is auto
        ctrl = _load(name, ckpts, "auto")
        assert ctrl.backend == want and ctrl.requested_backend == "auto"
        assert load_controller(name, checkpoint=ckpts / ("bc" if name == "bc" else "ddpm")).backend == want
    # the constructors' own default stays torch, as PierFlowController's
    assert BCController(BCPolicy(hidden=8)).backend == "torch"
    assert DiffusionController(DiffusionPolicy(hidden=8), "ddim").backend == "torch"


# ----------------------------------------------------------------------------------------
# torch is the old behaviour; ONNX float32 and int8 against it
# ----------------------------------------------------------------------------------------
def test_torch_backend_is_exactly_the_old_arithmetic(ckpts, views):
    """``backend="torch"``: bit-for-bit the torch computation the controllers ran before backends."""
    singles, batch = views
    obs = torch.from_numpy(batch.obs.astype(np.float32))
    bc = _load("bc", ckpts, "torch")
    assert bc.backend == "torch" and bc._ort is None
    with torch.inference_mode():
        want = np.clip(bc.network(obs).numpy().reshape(-1, 20, 3) * (1.0 / bc.model.gamma_scale), -LIMITS, LIMITS)
    assert np.array_equal(bc.plan_batch(batch), want)
    assert isinstance(bc.network_forward(singles[0]), torch.Tensor)
    for name in ("ddim", "ddpm"):
        ctrl = _load(name, ckpts, "torch")
        assert ctrl.backend == "torch" and ctrl._mlp is ctrl.network.mlp
        x = ctrl.model.denoise(obs, ctrl.method, noise=ctrl.noise, plan=ctrl.steps_plan, phi=ctrl.phi)
        want = np.clip(x.numpy().reshape(-1, 20, 3) * (1.0 / ctrl.model.gamma_scale), -LIMITS, LIMITS)
        assert np.array_equal(ctrl.plan_batch(batch), want)


@pytest.mark.parametrize("backend", ["onnx", "onnx-int8"])
def test_the_numpy_sampler_loop_is_the_torch_loop_on_the_session(backend, ckpts, views):
    """On an ONNX backend the diffusion controllers step in numpy: bit for bit the torch sampler loop
    ``DiffusionPolicy.denoise`` driving the same session, with a fixed bank and with fresh noise."""
    _, batch = views
    obs = torch.from_numpy(batch.obs.astype(np.float32))
    for name in ("ddim", "ddpm"):
        ctrl = _load(name, ckpts, backend)
        noise = torch.randn(ctrl.steps + 1, obs.shape[0], 60, generator=torch.Generator().manual_seed(3))
        for bank in (ctrl.noise, noise):
            want = ctrl.model.denoise(obs, ctrl.method, noise=bank, plan=ctrl.steps_plan, phi=ctrl.phi,
                                      mlp=ctrl._ort_mlp).numpy()
            assert np.array_equal(ctrl._denoise_ort(obs, bank), want), (name, backend)


@pytest.mark.parametrize("backend,tol", [("onnx", FP32_TOL), ("onnx-int8", INT8_TOL)])
@pytest.mark.parametrize("name", [c[0] for c in CASES])
def test_onnx_backends_match_torch_chunks(name, backend, tol, ckpts, views):
    singles, batch = views
    ref, ctrl = _load(name, ckpts, "torch"), _load(name, ckpts, backend)
    assert ctrl.backend == backend and ctrl._ort is not None
    want, got = ref.plan_batch(batch), ctrl.plan_batch(batch)
    assert got.shape == want.shape == (N_VIEWS, 20, 3)
    err = float(np.abs(got - want).max())
    assert err < tol, (name, backend, err)
    # one-by-one decisions run the same backend: equal to a batch of one, and to the rows of the big
    # batch (int8 quantises each query of a batch on its own range: ort_backend.Int8Session)
    one = np.stack([ctrl.plan(v).chunk for v in singles[:10]])
    assert np.allclose(one, np.concatenate([ctrl.plan_batch(_batched([v])) for v in singles[:10]]), atol=1e-6)
    assert np.allclose(one, got[:10], atol=1e-5 if backend == "onnx" else 1e-6)
    # network_forward (what the latency protocol times) goes through the backend too
    raw_ref, raw = _raw(ref.network_forward(singles[0])), _raw(ctrl.network_forward(singles[0]))
    assert raw.shape == raw_ref.shape == (1, CHUNK_DIM)
    raw_err = float(np.abs(raw - raw_ref).max())
    assert raw_err < tol, (name, backend, raw_err)
    if backend == "onnx-int8":
        assert err > 0 and raw_err > 0          # really int8, not a float32 path in disguise


def test_bc_session_is_the_whole_forward_with_the_normaliser_folded(ckpts, views):
    _, batch = views
    ctrl = _load("bc", ckpts, "onnx")
    obs = np.ascontiguousarray(batch.obs, dtype=np.float32)
    out = ctrl._ort.run(None, {"input": obs})[0]                        # raw S_t in, scaled chunk out
    with torch.inference_mode():
        want = ctrl.network(torch.from_numpy(obs)).numpy()
    assert np.allclose(out, want, atol=1e-5)
    assert float(ctrl.network.normalizer.std.min()) < 0.99              # the folding was exercised


def test_int8_quantises_the_big_layers_only(ckpts):
    import onnx
    ctrl = _load("ddim", ckpts, "torch")
    graph = ort_backend.mlp_graph(ort_backend.linear_layers(ctrl.network.mlp))
    q = onnx.load_from_string(ort_backend.quantize_int8(graph))
    ops = {n.name: n.op_type for n in q.graph.node}
    assert ops["input_matmul"] == "MatMul"                               # [x_t, phi, S_t] stays float32
    assert sum(op == "MatMulInteger" for op in ops.values()) == 3        # the 1024-wide layers


# ----------------------------------------------------------------------------------------
# the command line
# ----------------------------------------------------------------------------------------
def test_backend_keyword_reaches_only_learned_controllers():
    kw = latency.with_backend({"bc": {"checkpoint": "x"}}, ["bc", "mpc", "cbf", "goal", "ddim"], "torch")
    assert kw == {"bc": {"checkpoint": "x", "backend": "torch"}, "ddim": {"backend": "torch"}}
    assert latency.with_backend({"bc": {"checkpoint": "x"}}, ["bc", "mpc"], None) == {"bc": {"checkpoint": "x"}}


@pytest.mark.parametrize("backend", ["torch", "onnx"])
def test_latency_cli_records_the_backend_of_every_learned_controller(backend, ckpts, tmp_path):
    out = tmp_path / "lat.json"
    argv = ["latency", "--controllers", "goal,bc,ddim", "--queries", "5", "--backend", backend,
            "--checkpoint", f"bc={ckpts / 'bc'}", "--checkpoint", f"ddim={ckpts / 'ddpm'}", "--out", str(out)]
    assert cli.main(argv) == 0                      # GoToGoal would refuse a backend keyword
    doc = json.loads(out.read_text())
    assert doc["controllers"]["bc"]["backend"] == backend
    assert doc["controllers"]["ddim"]["backend"] == backend
    assert "backend" not in doc["controllers"]["goal"]
    assert doc["controllers"]["bc"]["network_ms"]["n"] == 5


def test_fresh_noise_diffusion_rows_draw_one_stream_per_episode(ckpts):
    """With fresh noise each row of a lockstep batch draws from its own episode's stream, in the order
    a lone episode draws from the controller's, so the benchmark runs DDPM / DDIM in lockstep and an
    episode replayed alone repeats its recorded outcome."""
    from pierflow.env.scenarios import sample
    from pierflow.env.sim import run_episode
    from pierflow.eval import bench
    ctrl = load_controller("ddim", checkpoint=ckpts / "ddpm", backend="torch")
    assert ctrl.fresh_noise and ctrl.lockstep_exact
    scen = [sample(i, "eval") for i in range(3)]
    kw = {"checkpoint": str(ckpts / "ddpm"), "backend": "onnx-int8"}
    rows, info = bench.evaluate("ddim", scen, workers=1, controller_kwargs=kw, progress=False)
    assert info["mode"] == "lockstep"
    alone = load_controller("ddim", **kw)
    assert rows == [run_episode(s, alone).row("ddim") for s in scen]             # each replays alone


def test_int8_batches_give_each_query_its_own_answer(ckpts, views):
    """A batched int8 call (``quantize_per_query``) equals, bit for bit, one call per query (ONNX
    Runtime's dynamic quantisation), for the PIER-Flow decision graph's M rows a query and a plain MLP."""
    from pierflow.policies.flow import latent_bank
    rng = np.random.default_rng(0)
    layers = [(rng.standard_normal((64, 30)).astype(np.float32), rng.standard_normal(64).astype(np.float32)),
              (rng.standard_normal((64, 64)).astype(np.float32) * 0.1, rng.standard_normal(64).astype(np.float32)),
              (rng.standard_normal((8, 64)).astype(np.float32), rng.standard_normal(8).astype(np.float32))]
    mlp = ort_backend.Int8Session(ort_backend.mlp_graph(layers), rows=1)
    X = (rng.standard_normal((300, 30)) * rng.uniform(0.1, 5, (300, 1))).astype(np.float32)
    batch = mlp.run(None, {"input": X})[0]
    single = np.concatenate([mlp.run(None, {"input": X[i:i + 1]})[0] for i in range(len(X))])
    assert np.array_equal(batch, single)
    assert not np.array_equal(batch, ort_backend.session(ort_backend.mlp_graph(layers), "fp32").run(
        None, {"input": X})[0])                                                  # really int8
    M, D = 4, 64
    graph = ort_backend.decision_graph(rng.standard_normal((24, D)).astype(np.float32),
                                       rng.standard_normal((M, D)).astype(np.float32), latent_bank(M, 0, 60),
                                       rng.standard_normal((60, D)).astype(np.float32) * 0.1,
                                       rng.standard_normal((2, D)).astype(np.float32),
                                       [(W[:, :D] if W.shape[1] != D else W, b) for W, b in
                                        [(rng.standard_normal((D, D)).astype(np.float32) * 0.1, layers[1][1]),
                                         (rng.standard_normal((60, D)).astype(np.float32), np.zeros(60, np.float32))]],
                                       2)
    dec = ort_backend.Int8Session(graph, rows=M)
    obs = rng.standard_normal((200, 24)).astype(np.float32)
    b = dec.run(None, {"obs": obs})[0]
    assert np.array_equal(b, np.concatenate([dec.run(None, {"obs": obs[i:i + 1]})[0] for i in range(len(obs))]))
