"""ONNX Runtime backends of the PIER-Flow decision network (``backend="onnx"`` / ``"onnx-int8"``).

The graph is the folded network of ``PierFlowController`` (see ``pierflow.policy``) for a batch
of N observations and the fixed bank of M latents, with the k Euler steps of Sec. III-C unrolled:

    s      = S W_S'^T                                   (N, 1024)  the only S-dependent product
    pre_0  = s + (W_z z_0 + c(0))                       (N, M, 1024)
    v_i    = W_4 silu(W_3 silu(W_2 silu(pre_i) + b_2) + b_3) + b_4
    z_i+1  = z_i + v_i / k,   pre_i+1 = z_i+1 W_z^T + s + c(tau_i+1)

``"onnx"`` runs it in float32 (the same numbers as torch to ~1e-5).  ``"onnx-int8"`` stores the
three large matrices (W_2, W_3, W_4: 2.16 M of the 2.31 M weights) as int8 with one scale per
matrix and quantises their inputs per call (ONNX Runtime's dynamic quantisation: ``MatMulInteger``
with int32 accumulation).  Why: a one-query decision with M = 2 is two matrix-vector products per
layer, so its time is the time to stream the weights from memory; the float32 weights (9.2 MB)
do not fit this CPU's 8 MB L3 cache, the int8 ones (2.2 MB) do.  The small products that see the
raw observation and the latents stay float32.  The numerical cost is measured, not assumed:
``tests/test_flow.py`` bounds the candidate error and ``python -m pierflow latency`` /
``bench`` report both precisions side by side (data/results/README.md).

``python -m pierflow export`` (``pierflow.export``) writes these same two graphs to files, with a
JSON contract for code outside pierflow (``controller_graph``, ``quantize_int8``).
"""
from __future__ import annotations

import logging
import os
import tempfile

import numpy as np

PRECISIONS = ("fp32", "int8")


def available() -> bool:
    """True when onnxruntime and onnx import."""
    try:
        import onnx  # noqa: F401
        import onnxruntime  # noqa: F401
    except ImportError:
        return False
    return True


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


def quantize_int8(model) -> bytes:
    """The serialised int8 model: the big layers of ``model`` (a ``decision_graph``) dynamically quantised.

    The products that see the raw observation (``obs_matmul``) and the latents (``latent_matmul*``)
    stay float32; every other MatMul / Gemm gets int8 weights with one scale per matrix.
    """
    from onnxruntime.quantization import QuantType, quantize_dynamic
    keep = [n.name for n in model.graph.node if n.name == "obs_matmul" or n.name.startswith("latent_matmul")]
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
    """An ONNX Runtime CPU session of ``decision_graph``'s model; ``precision="int8"`` quantises the big layers."""
    import onnxruntime as ort
    if precision not in PRECISIONS:
        raise ValueError(f"precision must be one of {', '.join(PRECISIONS)}, got {precision!r}")
    blob = quantize_int8(model) if precision == "int8" else model.SerializeToString()
    opts = ort.SessionOptions()
    opts.intra_op_num_threads = int(threads)
    opts.inter_op_num_threads = 1
    opts.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    opts.log_severity_level = 3
    return ort.InferenceSession(blob, opts, providers=["CPUExecutionProvider"])
