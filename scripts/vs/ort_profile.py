"""Where ONNX Runtime's time goes in each of several ONNX files: per operator type, the sum over
its nodes of each node's median kernel time (ONNX Runtime's own profiler), so that a run
preempted on a shared machine moves no figure much. The operator types are those of the graph
ONNX Runtime really runs, after its optimisations (QuickGelu for Sigmoid + Mul, NCHWc Conv,
Reorder nodes); OPTIMIZED=DIR also writes each optimised graph there.

    PYTHONPATH=<onnxruntime> python ort_profile.py A.onnx B.onnx ...   (THREADS=1 RUNS=40)
"""

import collections
import json
import os
import statistics
import sys
import tempfile

import numpy as np
import onnxruntime as ort

threads, runs = int(os.environ.get("THREADS", "1")), int(os.environ.get("RUNS", "40"))


def profile(path, workdir):
    so = ort.SessionOptions()
    so.log_severity_level = 3
    so.intra_op_num_threads, so.inter_op_num_threads = threads, 1
    so.add_session_config_entry("session.intra_op.allow_spinning", "0")
    so.enable_profiling = True
    so.profile_file_prefix = os.path.join(workdir, os.path.basename(path))
    if os.environ.get("OPTIMIZED"):
        so.optimized_model_filepath = os.path.join(os.environ["OPTIMIZED"], os.path.basename(path))
    s = ort.InferenceSession(path, so, providers=["CPUExecutionProvider"])
    i = s.get_inputs()[0]
    x = np.random.RandomState(0).rand(*[d if isinstance(d, int) else 1 for d in i.shape]).astype(np.float32)
    for _ in range(runs):
        s.run(None, {i.name: x})
    per, op = collections.defaultdict(list), {}
    for e in json.load(open(s.end_profiling())):
        if e.get("cat") == "Node" and e["name"].endswith("_kernel_time"):
            per[e["name"]].append(e["dur"])
            op[e["name"]] = e["args"]["op_name"]
    total, count = collections.Counter(), collections.Counter()
    for name, durations in per.items():
        total[op[name]] += statistics.median(durations[3:] or durations)  # skip the warm-up
        count[op[name]] += 1
    return total, count


with tempfile.TemporaryDirectory() as work:
    res = {p: profile(p, work) for p in sys.argv[1:]}
ops = sorted({o for t, _ in res.values() for o in t}, key=lambda o: -max(t[o] for t, _ in res.values()))
print(f"{'op':18s}" + "".join(f"{os.path.basename(p)[:26]:>28s}" for p in res))
for o in ops:
    print(f"{o:18s}" + "".join(f"{t[o] / 1e3:12.3f} ms ({c[o]:3d} nodes)" for t, c in res.values()))
print(f"{'total':18s}" + "".join(f"{sum(t.values()) / 1e3:12.3f} ms ({sum(c.values()):3d} nodes)" for t, c in res.values()))
print(f"threads {threads}, {runs} runs each, onnxruntime {ort.__version__}, load {open('/proc/loadavg').read().split()[:3]}")
