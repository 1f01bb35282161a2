"""Issue 39: does a Winograd F(2x2,3x3) / F(4x4,3x3) convolution written in standard ONNX ops beat
ONNX Runtime's direct NCHWc kernel? One conv + SiLU per yolov9t shape, one thread, alternating.

    PYTHONPATH=<onnx + onnxruntime> python winograd_conv.py [THREADS]   (docs/inference.md)
"""
import sys, time, numpy as np, onnx, onnxruntime as ort
from onnx import helper as h, numpy_helper as nh, TensorProto as TP

def mats(m):
    if m == 2:
        BT = np.array([[1,0,-1,0],[0,1,1,0],[0,-1,1,0],[0,1,0,-1]], np.float64)
        G = np.array([[1,0,0],[.5,.5,.5],[.5,-.5,.5],[0,0,1]], np.float64)
        AT = np.array([[1,1,1,0],[0,1,-1,-1]], np.float64)
    else:
        BT = np.array([[4,0,-5,0,1,0],[0,-4,-4,1,1,0],[0,4,-4,-1,1,0],[0,-2,-1,2,1,0],[0,2,-1,-2,1,0],[0,4,0,-5,0,1]], np.float64)
        G = np.array([[1/4,0,0],[-1/6,-1/6,-1/6],[-1/6,1/6,-1/6],[1/24,1/12,1/6],[1/24,-1/12,1/6],[0,0,1]], np.float64)
        AT = np.array([[1,1,1,1,1,0],[0,1,-1,2,-2,0],[0,1,1,4,4,0],[0,1,-1,8,-8,1]], np.float64)
    return BT, G, AT

def direct(C, K, H, W, w, b):
    x = h.make_tensor_value_info("x", TP.FLOAT, [1, C, H, W]); y = h.make_tensor_value_info("y", TP.FLOAT, None)
    n = [h.make_node("Conv", ["x", "w", "b"], ["z"], kernel_shape=[3,3], pads=[1,1,1,1]),
         h.make_node("Sigmoid", ["z"], ["s"]), h.make_node("Mul", ["z", "s"], ["y"])]
    g = h.make_graph(n, "d", [x], [y], [nh.from_array(w, "w"), nh.from_array(b, "b")])
    return h.make_model(g, opset_imports=[h.make_opsetid("", 17)], ir_version=8)

def wino(C, K, H, W, w, b, m):
    BT, G, AT = mats(m); t = m + 2; th, tw = H // m, W // m; T = th * tw
    Bw = np.stack([np.outer(BT[i], BT[j]) for i in range(t) for j in range(t)])[:, None].astype(np.float32)  # [t2,1,t,t]
    U = np.einsum("ia,kcab,jb->ijkc", G, w.astype(np.float64), G).reshape(t*t, K, C).astype(np.float32)
    Aw = np.stack([np.outer(AT[a], AT[c]).reshape(-1) for a in range(m) for c in range(m)]).astype(np.float32)  # [m2, t2]
    bias = np.repeat(b, T)[None].astype(np.float32)  # [1, K*T]
    x = h.make_tensor_value_info("x", TP.FLOAT, [1, C, H, W]); y = h.make_tensor_value_info("y", TP.FLOAT, None)
    c = lambda name, v: nh.from_array(np.array(v, np.int64), name)
    n = [h.make_node("Reshape", ["x", "s1"], ["x1"]),
         h.make_node("Conv", ["x1", "Bw"], ["v"], kernel_shape=[t,t], strides=[m,m], pads=[1,1,1,1]),
         h.make_node("Reshape", ["v", "s2"], ["v2"]),
         h.make_node("Transpose", ["v2"], ["v3"], perm=[1,0,2]),
         h.make_node("MatMul", ["U", "v3"], ["mm"]),
         h.make_node("Reshape", ["mm", "s3"], ["mm2"]),
         h.make_node("Gemm", ["Aw", "mm2", "bias"], ["o"]),
         h.make_node("Sigmoid", ["o"], ["so"]), h.make_node("Mul", ["o", "so"], ["o2"]),
         h.make_node("Reshape", ["o2", "s4"], ["o3"]),
         h.make_node("Transpose", ["o3"], ["o4"], perm=[2,3,0,4,1]),
         h.make_node("Reshape", ["o4", "s5"], ["y"])]
    inits = [nh.from_array(Bw, "Bw"), nh.from_array(U, "U"), nh.from_array(Aw, "Aw"), nh.from_array(bias, "bias"),
             c("s1", [C, 1, H, W]), c("s2", [C, t*t, T]), c("s3", [t*t, K*T]), c("s4", [m, m, K, th, tw]), c("s5", [1, K, H, W])]
    g = h.make_graph(n, "w", [x], [y], inits)
    return h.make_model(g, opset_imports=[h.make_opsetid("", 17)], ir_version=8)

def sess(model, threads):
    so = ort.SessionOptions(); so.intra_op_num_threads = threads; so.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    so.add_session_config_entry("session.intra_op.allow_spinning", "0")
    return ort.InferenceSession(model.SerializeToString(), so, providers=["CPUExecutionProvider"])

threads = int(sys.argv[1]) if len(sys.argv) > 1 else 1
rng = np.random.default_rng(0)
for C, K, H in [(16,16,160),(32,32,80),(64,64,40),(96,96,20),(128,128,10),(64,64,80),(128,128,20)]:
    w = (rng.standard_normal((K, C, 3, 3)) / np.sqrt(9*C)).astype(np.float32); b = rng.standard_normal(K).astype(np.float32)
    X = rng.standard_normal((1, C, H, H)).astype(np.float32)
    ss = {"direct": sess(direct(C, K, H, H, w, b), threads)}
    for m in (2, 4):
        if H % m == 0: ss[f"F{m}"] = sess(wino(C, K, H, H, w, b, m), threads)
    ref = ss["direct"].run(None, {"x": X})[0]
    times = {k: [] for k in ss}
    for r in range(30):
        for k in (list(ss) if r % 2 == 0 else list(ss)[::-1]):
            t0 = time.perf_counter(); out = ss[k].run(None, {"x": X})[0]; times[k].append(time.perf_counter() - t0)
    res = {k: np.median(v) * 1e3 for k, v in times.items()}
    errs = {k: float(np.abs(ss[k].run(None, {"x": X})[0] - ref).max()) for k in ss}
    print(f"C{C} K{K} {H}x{H}: " + "  ".join(f"{k} {res[k]:.3f} ms ({res[k]/res['direct']:.2f}x, err {errs[k]:.1e})" for k in ss), flush=True)
