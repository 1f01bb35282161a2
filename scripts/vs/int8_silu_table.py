"""Issue 39: int8 SiLU as ONNX Runtime fuses it (QLinearSigmoid + QLinearMul) against one 256-entry
table lookup (Cast + Gather), per map size, one thread, alternating.

    PYTHONPATH=<onnx + onnxruntime> python int8_silu_table.py   (docs/inference.md)
"""
import tempfile, time, numpy as np, onnx, onnxruntime as ort
from onnx import helper as h, numpy_helper as nh, TensorProto as TP
S, Z = np.float32(0.05), np.uint8(128); SS, SZ = np.float32(1/255), np.uint8(0); SO, ZO = np.float32(0.03), np.uint8(10)
def qdq(shape):
    x = h.make_tensor_value_info("x", TP.UINT8, shape); y = h.make_tensor_value_info("y", TP.UINT8, None)
    i = [nh.from_array(np.array(S), "s"), nh.from_array(np.array(Z), "z"), nh.from_array(np.array(SS), "ss"), nh.from_array(np.array(SZ), "sz"), nh.from_array(np.array(SO), "so"), nh.from_array(np.array(ZO), "zo")]
    n = [h.make_node("DequantizeLinear", ["x", "s", "z"], ["xf"]), h.make_node("Sigmoid", ["xf"], ["sg"]),
         h.make_node("QuantizeLinear", ["sg", "ss", "sz"], ["sq"]), h.make_node("DequantizeLinear", ["sq", "ss", "sz"], ["sf"]),
         h.make_node("DequantizeLinear", ["x", "s", "z"], ["xf2"]), h.make_node("Mul", ["xf2", "sf"], ["m"]),
         h.make_node("QuantizeLinear", ["m", "so", "zo"], ["y"])]
    return h.make_model(h.make_graph(n, "q", [x], [y], i), opset_imports=[h.make_opsetid("", 17)], ir_version=8)
def lut(shape):
    xs = (np.arange(256, dtype=np.float32) - Z) * S; t = np.clip(np.round(xs / (1 + np.exp(-xs)) / SO) + ZO, 0, 255).astype(np.uint8)
    x = h.make_tensor_value_info("x", TP.UINT8, shape); y = h.make_tensor_value_info("y", TP.UINT8, None)
    n = [h.make_node("Cast", ["x"], ["xi"], to=TP.INT32), h.make_node("Gather", ["t", "xi"], ["y"], axis=0)]
    return h.make_model(h.make_graph(n, "l", [x], [y], [nh.from_array(t, "t")]), opset_imports=[h.make_opsetid("", 17)], ir_version=8)
def sess(m):
    so = ort.SessionOptions(); so.intra_op_num_threads = 1; so.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    so.add_session_config_entry("session.intra_op.allow_spinning", "0"); opt = tempfile.NamedTemporaryFile(suffix=".onnx", delete=False).name; so.optimized_model_filepath = opt
    s = ort.InferenceSession(m.SerializeToString(), so, providers=["CPUExecutionProvider"])
    return s, [n.op_type for n in onnx.load(opt).graph.node]
for shape in ([1,16,160,160], [1,32,80,80], [1,64,40,40], [1,128,10,10]):
    X = np.random.default_rng(0).integers(0, 256, shape, dtype=np.uint8)
    (a, an), (b, bn) = sess(qdq(shape)), sess(lut(shape))
    ya, yb = a.run(None, {"x": X})[0], b.run(None, {"x": X})[0]
    ta, tb = [], []
    for r in range(200):
        for s, tt in ((a, ta), (b, tb)) if r % 2 else ((b, tb), (a, ta)):
            t0 = time.perf_counter(); s.run(None, {"x": X}); tt.append(time.perf_counter() - t0)
    print(shape, an, f"{np.median(ta)*1e6:.1f} us", bn, f"{np.median(tb)*1e6:.1f} us", "max diff", int(np.abs(ya.astype(int) - yb).max()))
