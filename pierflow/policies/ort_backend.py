"""ONNX Runtime backends of the learned controllers (``backend="onnx"`` / ``"onnx-int8"``).

Every learned controller (PIER-Flow and its action-only twin, BC-MLP, DDPM, DDIM) takes the same
``backend`` argument, resolved by ``resolve`` (the one place that knows the names):

* ``"torch"``: float32 torch, the reference;
* ``"onnx"``: the same network as one ONNX Runtime session, float32 (the same numbers to ~1e-5);
* ``"onnx-int8"``: that session with the large matrices dynamically quantised to int8;
* ``"auto"``: ``DEFAULT_BACKEND`` when onnxruntime and onnx import, else torch.

So the latency ladder compares algorithms on one backend, not backends.

**PIER-Flow** (``decision_graph``).  The graph is the folded network of ``PierFlowController``
(see ``pierflow.policies.pierflow_controller``) for a batch of N observations and the fixed bank
of M latents, with the k Euler steps of Sec. III-C unrolled:

    s      = S W_S'^T                                   (N, 1024)  the only S-dependent product
    pre_0  = s + (W_z z_0 + c(0))                       (N, M, 1024)
    v_i    = W_4 silu(W_3 silu(W_2 silu(pre_i) + b_2) + b_3) + b_4
    z_i+1  = z_i + v_i / k,   pre_i+1 = z_i+1 W_z^T + s + c(tau_i+1)

**BC-MLP and the diffusion denoiser** (``mlp_graph``, ``linear_layers``, ``mlp_session``).  A plain
SiLU MLP ``input (N, d_in) -> output (N, d_out)`` from the ``nn.Linear`` layers of the backbone.
BC's graph is its whole forward, raw S_t in, with the normaliser folded into the first layer
(``W_1' = W_1 / sigma``, ``b_1' = b_1 - W_1' mu``, as PIER-Flow's graph folds it).  The diffusion
controllers' graph is the denoiser MLP ``[x_t, phi(t), normalised S_t] -> output``, called once per
denoising step by the unchanged sampler loop (``DiffusionPolicy.denoise``; the DDPM / DDIM step
arithmetic stays in torch).

**int8** (``quantize_int8``).  The large matrices (for the paper's backbone the three 1024-wide
layers after the first: 2.16 M of the 2.31 M weights) are stored as int8 with one scale per
matrix and their inputs quantised per query (ONNX Runtime's dynamic quantisation:
``MatMulInteger`` with int32 accumulation); a batch of queries runs in one call of a graph that
quantises each query on its own range (``Int8Session``, ``quantize_per_query``), so a batched
benchmark makes, bit for bit, the decisions a robot makes one at a time.  Why: a one-query decision is a few matrix-vector
products per layer, so its time is the time to stream the weights from memory; the float32
weights (9.2 MB) do not fit this CPU's 8 MB L3 cache, the int8 ones (2.2 MB) do.  The small
products that see the raw observation, the latents or the concatenated denoiser input (the
first layer: ``obs_matmul``, ``latent_matmul*``, ``input_matmul``) stay float32.  The numerical
cost is measured, not assumed: ``tests/test_flow.py`` and ``tests/test_backends.py`` bound the
error, and ``python -m pierflow latency`` / ``bench`` record the backend of every learned row.

``python -m pierflow export`` (``pierflow.eval.export``) writes PIER-Flow's two graphs to files, with a
JSON contract for code outside pierflow (``controller_graph``, ``quantize_int8``).
"""
from __future__ import annotations

import logging
import os
import tempfile

import numpy as np

from ..errors import PierflowError

PRECISIONS = ("fp32", "int8")
BACKENDS = ("torch", "onnx", "onnx-int8", "auto")
DEFAULT_BACKEND = "onnx-int8"   # what "auto" picks when onnxruntime is installed (measured: data/results/README.md)
FLOAT_NODES = ("obs_matmul", "latent_matmul", "input_matmul")   # node-name prefixes kept float32 by int8


class BackendError(PierflowError, ValueError):
    """An unknown ``backend`` name; the message lists the valid ones."""


def available() -> bool:
    """True when onnxruntime and onnx import."""
    try:
        import onnx  # noqa: F401
        import onnxruntime  # noqa: F401
    except ImportError:
        return False
    return True


def resolve(backend: str, who: str = "controller") -> str:
    """The backend a learned controller runs for the requested name (``"auto"`` resolved).

    Refuses unknown names (``BackendError``, a ``ValueError``) and ONNX backends without
    onnxruntime (``ImportError``).  ``"auto"`` is ``DEFAULT_BACKEND`` with onnxruntime, else torch.
    """
    if backend not in BACKENDS:
        raise BackendError(f"{who}: backend must be one of {', '.join(BACKENDS)}, got {backend!r}")
    have_ort = available()
    if backend == "auto":
        return DEFAULT_BACKEND if have_ort else "torch"
    if backend != "torch" and not have_ort:
        raise ImportError(f"backend={backend!r} needs the onnxruntime and onnx packages")
    return backend


def decision_graph(WsT, bank_pre, bank, WzT, c, rest, k: int):
    """The ONNX ``ModelProto`` of ``obs (N, 24) -> z_1 (N, M, 60)`` (scaled endpoints) for k Euler steps.

    Arguments are the float32 arrays of the folded network: ``WsT (24, D)``, ``bank_pre (M, D)``
    (``W_z z_0 + c(0)``), ``bank (M, 60)``, ``WzT (60, D)``, ``c (k, D)``, and ``rest`` the
    ``(W, b)`` pairs of the layers after the first (torch layout: ``W`` is ``(out, in)``).
    """
    from onnx import TensorProto, helper, numpy_helper
    f32 = lambda a: np.ascontiguousarray(np.asarray(a, dtype=np.float32))  # noqa: E731
    M, X = bank.shape
    D = WsT.shape[1]
    inits = [numpy_helper.from_array(f32(WsT), "WsT"), numpy_helper.from_array(f32(bank_pre), "bank_pre"),
             numpy_helper.from_array(f32(bank), "bank"), numpy_helper.from_array(f32(WzT), "WzT"),
             numpy_helper.from_array(np.array([1], np.int64), "axis1"),
             numpy_helper.from_array(np.array([-1, D], np.int64), "rows"),
             numpy_helper.from_array(np.array([-1, M, X], np.int64), "nmx"),
             numpy_helper.from_array(np.array([1.0 / k], np.float32), "h")]
    for i, (W, b) in enumerate(rest):
        inits += [numpy_helper.from_array(f32(np.asarray(W).T), f"W{i}"), numpy_helper.from_array(f32(b), f"b{i}")]
    nodes = [helper.make_node("MatMul", ["obs", "WsT"], ["s"], name="obs_matmul"),
             helper.make_node("Unsqueeze", ["s", "axis1"], ["s3"])]

    def silu(x, out):
        nodes.extend([helper.make_node("Sigmoid", [x], [out + "_g"]), helper.make_node("Mul", [x, out + "_g"], [out])])
        return out

    def tail(pre3, tag):
        """Reshape (N, M, D) -> (N*M, D), the layers after the first, back to (N, M, 60)."""
        nodes.append(helper.make_node("Reshape", [pre3, "rows"], [f"{tag}_pre"]))
        h = silu(f"{tag}_pre", f"{tag}_h0")
        for i in range(len(rest)):
            nodes.append(helper.make_node("Gemm", [h, f"W{i}", f"b{i}"], [f"{tag}_y{i}"], name=f"{tag}_layer{i + 2}"))
            h = silu(f"{tag}_y{i}", f"{tag}_h{i + 1}") if i < len(rest) - 1 else f"{tag}_y{i}"
        nodes.append(helper.make_node("Reshape", [h, "nmx"], [f"{tag}_v"]))
        return f"{tag}_v"

    nodes.append(helper.make_node("Add", ["s3", "bank_pre"], ["pre0"]))
    z = "bank"
    for i in range(k):
        if i > 0:
            inits.append(numpy_helper.from_array(f32(c[i]), f"c{i}"))
            nodes += [helper.make_node("MatMul", [z, "WzT"], [f"zw{i}"], name=f"latent_matmul{i}"),
                      helper.make_node("Add", [f"zw{i}", "s3"], [f"zs{i}"]),
                      helper.make_node("Add", [f"zs{i}", f"c{i}"], [f"pre{i}"])]
        v = tail(f"pre{i}", f"step{i}")
        if k > 1:
            nodes.append(helper.make_node("Mul", [v, "h"], [f"hv{i}"]))
            v = f"hv{i}"
        out = "z1" if i == k - 1 else f"zstep{i + 1}"
        nodes.append(helper.make_node("Add", [z, v], [out]))
        z = out
    graph = helper.make_graph(nodes, "pierflow_decision",
                              [helper.make_tensor_value_info("obs", TensorProto.FLOAT, ["N", WsT.shape[0]])],
                              [helper.make_tensor_value_info("z1", TensorProto.FLOAT, ["N", M, X])], inits)
    return helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])


def controller_graph(ctrl):
    """``decision_graph`` of a ``PierFlowController``'s current folded weights (what its ONNX backends run)."""
    return decision_graph(ctrl._WsT.numpy(), ctrl._bank_pre.numpy(), ctrl.bank_np, ctrl._WzT.numpy(), ctrl._c.numpy(),
                          [(W.numpy(), b.numpy()) for W, b in ctrl._rest], ctrl.k)


def linear_layers(mlp, normalizer=None, offset: int = 0) -> list:
    """The float32 ``(W, b)`` pairs (torch layout) of the ``nn.Linear`` layers of a torch MLP.

    With ``normalizer`` (a ``Normalizer``: ``(S - mean) / std``), the normalisation of the input
    columns ``offset:`` is folded into the first layer: ``W' = W / std``, ``b' = b - W' mean``
    (computed in float64), so the graph takes the raw S_t there.
    """
    import torch
    lins = [m for m in mlp if isinstance(m, torch.nn.Linear)]
    layers = [(m.weight.detach().cpu().double().numpy(), m.bias.detach().cpu().double().numpy()) for m in lins]
    if normalizer is not None:
        W, b = layers[0]
        mu = normalizer.mean.detach().cpu().double().numpy()
        sd = normalizer.std.detach().cpu().double().numpy()
        W = W.copy()
        W[:, offset:] = W[:, offset:] / sd
        layers[0] = (W, b - W[:, offset:] @ mu)
    return [(W.astype(np.float32), b.astype(np.float32)) for W, b in layers]


def mlp_graph(layers, name: str = "mlp"):
    """The ONNX ``ModelProto`` of ``input (N, d_in) -> output (N, d_out)``: the SiLU MLP of ``layers``.

    ``layers`` are ``(W, b)`` pairs in torch layout (``W`` is ``(out, in)``), SiLU between them and
    none after the last.  The first product is named ``input_matmul`` (kept float32 by
    ``quantize_int8``), the others ``layer2``, ``layer3``, ... (quantised).
    """
    from onnx import TensorProto, helper, numpy_helper
    f32 = lambda a: np.ascontiguousarray(np.asarray(a, dtype=np.float32))  # noqa: E731
    inits, nodes = [], []
    h = "input"
    for i, (W, b) in enumerate(layers):
        inits += [numpy_helper.from_array(f32(np.asarray(W).T), f"W{i}"), numpy_helper.from_array(f32(b), f"b{i}")]
        if i == 0:
            nodes += [helper.make_node("MatMul", [h, "W0"], ["y0_mm"], name="input_matmul"),
                      helper.make_node("Add", ["y0_mm", "b0"], ["y0"], name="input_bias")]
        else:
            nodes.append(helper.make_node("Gemm", [h, f"W{i}", f"b{i}"], [f"y{i}"], name=f"layer{i + 1}"))
        if i < len(layers) - 1:
            nodes += [helper.make_node("Sigmoid", [f"y{i}"], [f"g{i}"]),
                      helper.make_node("Mul", [f"y{i}", f"g{i}"], [f"h{i}"])]
            h = f"h{i}"
    nodes.append(helper.make_node("Identity", [f"y{len(layers) - 1}"], ["output"]))
    d_in, d_out = np.asarray(layers[0][0]).shape[1], np.asarray(layers[-1][0]).shape[0]
    graph = helper.make_graph(nodes, name,
                              [helper.make_tensor_value_info("input", TensorProto.FLOAT, ["N", int(d_in)])],
                              [helper.make_tensor_value_info("output", TensorProto.FLOAT, ["N", int(d_out)])], inits)
    return helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])


def quantize_int8(model) -> bytes:
    """The serialised int8 model: the big layers of ``model`` (``decision_graph`` / ``mlp_graph``) quantised.

    The products that see the raw observation (``obs_matmul``), the latents (``latent_matmul*``)
    or a concatenated network input (``input_matmul``) stay float32; every other MatMul / Gemm
    gets int8 weights with one scale per matrix.
    """
    from onnxruntime.quantization import QuantType, quantize_dynamic
    keep = [n.name for n in model.graph.node if n.name.startswith(FLOAT_NODES)]
    with tempfile.TemporaryDirectory() as tmp:
        src, dst = os.path.join(tmp, "fp32.onnx"), os.path.join(tmp, "int8.onnx")
        with open(src, "wb") as f:
            f.write(model.SerializeToString())
        logging.disable(logging.WARNING)        # its advice to pre-process applies to conv nets, not here
        try:
            quantize_dynamic(src, dst, weight_type=QuantType.QInt8, per_channel=False, nodes_to_exclude=keep)
        finally:
            logging.disable(logging.NOTSET)
        with open(dst, "rb") as f:
            return f.read()


def session(model, precision: str = "fp32", threads: int = 1):
    """An ONNX Runtime CPU session of ``model``; ``precision="int8"`` quantises the big layers."""
    if precision not in PRECISIONS:
        raise ValueError(f"precision must be one of {', '.join(PRECISIONS)}, got {precision!r}")
    blob = quantize_int8(model) if precision == "int8" else model.SerializeToString()
    return _ort_session(blob, threads)


def _ort_session(blob: bytes, threads: int = 1):
    import onnxruntime as ort
    opts = ort.SessionOptions()
    opts.intra_op_num_threads = int(threads)
    opts.inter_op_num_threads = 1
    opts.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    opts.log_severity_level = 3
    return ort.InferenceSession(blob, opts, providers=["CPUExecutionProvider"])


def _query_quantised_layer(nodes: list, inits: list, name: str, h: str, W: np.ndarray, b: str, y: str, rows: int):
    """Nodes computing ``y = h W + b`` with ``W`` int8 and ``h`` quantised to uint8 with one scale and
    zero point per query of ``rows`` consecutive rows (ONNX Runtime's dynamic quantisation, per query).

    Per query: ``scale = (max(x_max, 0) - min(x_min, 0)) / 255``, ``zp = clip(round(-min(x_min, 0) /
    scale), 0, 255)``, ``q = clip(round(h / scale) + zp, 0, 255)``; then ``y = (q W_q - zp colsum(W_q))
    scale s_W + b`` with the integer product exact in int32.  These are the formulas of
    ``DynamicQuantizeLinear`` and ``MatMulInteger``, so a query gets the answer of a call of its own
    (``tests/test_backends.py``), whatever the batch."""
    from onnx import TensorProto, helper, numpy_helper
    ws = np.float32(np.abs(W).max() / 127.0) if np.abs(W).max() > 0 else np.float32(1.0)
    Wq = np.clip(np.round(W / ws), -127, 127).astype(np.int8)
    d_in, d_out = W.shape
    colsum = np.tile(Wq.astype(np.int32).sum(0).astype(np.int32), rows)[None, :]
    t = name
    inits += [numpy_helper.from_array(Wq, f"{t}_Wq"), numpy_helper.from_array(colsum, f"{t}_cs"),
              numpy_helper.from_array(np.array(ws, np.float32), f"{t}_ws"),
              numpy_helper.from_array(np.array([-1, rows * d_in], np.int64), f"{t}_qin"),
              numpy_helper.from_array(np.array([-1, d_in], np.int64), f"{t}_rin"),
              numpy_helper.from_array(np.array([-1, rows * d_out], np.int64), f"{t}_qout"),
              numpy_helper.from_array(np.array([-1, d_out], np.int64), f"{t}_rout")]

    def op(kind, ins, out, **kw):
        nodes.append(helper.make_node(kind, ins, [f"{t}_{out}"], **kw))
        return f"{t}_{out}"
    x = op("Reshape", [h, f"{t}_qin"], "x")                         # one query a row
    lo = op("Min", [op("ReduceMin", [x], "mn", axes=[1], keepdims=1), "q8_zero"], "lo")
    hi = op("Max", [op("ReduceMax", [x], "mx", axes=[1], keepdims=1), "q8_zero"], "hi")
    sc = op("Max", [op("Div", [op("Sub", [hi, lo], "rg"), "q8_255"], "sc0"), "q8_tiny"], "sc")
    zp = op("Clip", [op("Round", [op("Neg", [op("Div", [lo, sc], "d")], "nd")], "zr"), "q8_zero", "q8_255"], "zp")
    q = op("Clip", [op("Add", [op("Round", [op("Div", [x, sc], "xs")], "xr"), zp], "xz"), "q8_zero", "q8_255"], "xc")
    q = op("Reshape", [op("Cast", [q], "q", to=TensorProto.UINT8), f"{t}_rin"], "qr")
    acc = op("Reshape", [op("MatMulInteger", [q, f"{t}_Wq"], "acc"), f"{t}_qout"], "accq")
    acc = op("Sub", [acc, op("Mul", [op("Cast", [zp], "zpi", to=TensorProto.INT32), f"{t}_cs"], "corr")], "acc2")
    ys = op("Mul", [op("Cast", [acc], "accf", to=TensorProto.FLOAT), op("Mul", [sc, f"{t}_ws"], "s2")], "ys")
    nodes.append(helper.make_node("Add", [op("Reshape", [ys, f"{t}_rout"], "yr"), b], [y]))


def quantize_per_query(model, rows: int = 1):
    """``model`` with every large ``Gemm`` (not ``FLOAT_NODES``) in int8, its input quantised per query
    of ``rows`` rows (``_query_quantised_layer``): the int8 numbers of ``quantize_int8`` for each query,
    in one batched call."""
    from onnx import helper, numpy_helper
    g = model.graph
    weights = {i.name: numpy_helper.to_array(i) for i in g.initializer}
    inits = [numpy_helper.from_array(np.array(v, np.float32), n)
             for n, v in (("q8_zero", 0.0), ("q8_255", 255.0), ("q8_tiny", 1e-30))]
    nodes: list = []
    for n in g.node:
        if n.op_type == "Gemm" and not n.name.startswith(FLOAT_NODES) and n.input[1] in weights:
            _query_quantised_layer(nodes, inits, n.name, n.input[0], weights[n.input[1]].astype(np.float32),
                                   n.input[2], n.output[0], rows)
        else:
            nodes.append(n)
    used = {i for n in nodes for i in n.input}
    keep = [i for i in g.initializer if i.name in used]
    graph = helper.make_graph(nodes, g.name, list(g.input), list(g.output), keep + inits)
    return helper.make_model(graph, opset_imports=list(model.opset_import))


class Int8Session:
    """The int8 network for one query or a batch of them: a call of one query runs ONNX Runtime's
    dynamic quantisation (``quantize_int8``, the latency the robot sees); a batch runs
    ``quantize_per_query``, which gives each query that same answer, bit for bit, in one call.

    Dynamic quantisation picks one scale per call from the range of the whole input, so a plain
    batched call would let a query's answer depend on the queries beside it; this keeps every query
    of a batched benchmark the decision a robot makes one query at a time.  ``rows`` rows of the
    input are one query (PIER-Flow's M candidates).
    """

    def __init__(self, model, threads: int = 1, rows: int = 1):
        self.single = session(model, "int8", threads)
        self.model, self.threads, self.rows = model, int(threads), int(rows)
        self._batched = None        # built on the first batched call: single-query users never pay for it

    @property
    def batched(self):
        if self._batched is None:
            blob = quantize_per_query(self.model, self.rows).SerializeToString()
            self._batched = _ort_session(blob, self.threads)
        return self._batched

    def run(self, outputs, feeds: dict) -> list:
        (name, x), = feeds.items()
        return (self.single if len(x) <= 1 else self.batched).run(outputs, feeds)

    def __getattr__(self, attr):
        return getattr(self.single, attr)


def backend_session(model, backend: str, threads: int = 1, rows: int = 1):
    """The session of ``model`` for a resolved ONNX backend (``"onnx"``: float32, ``"onnx-int8"``: int8).

    The int8 one is an ``Int8Session``: each query of a batch is quantised on its own range (a query
    is ``rows`` rows of the input).
    """
    if backend not in ("onnx", "onnx-int8"):
        raise BackendError(f"backend_session: {backend!r} is not an ONNX backend (onnx, onnx-int8)")
    if backend == "onnx-int8":
        return Int8Session(model, threads, rows)
    return session(model, "fp32", threads)


def mlp_session(layers, backend: str, threads: int = 1, name: str = "mlp"):
    """An ONNX Runtime session of ``mlp_graph(layers)`` on a resolved ONNX backend; run with ``{"input": x}``."""
    return backend_session(mlp_graph(layers, name), backend, threads)
