"""Alternate Ultralytics and gazegate training epochs on one dataset (scripts/bench-vs-ultralytics).

Each run is its own process; rounds alternate which side goes first. Both figures are one
epoch's training images over its training time, by one rule on both sides: the epoch rate counts
every batch (gazegate's time from the phases `train --profile` reports, all but validation;
Ultralytics' from the epoch's start to its last batch's end, by callbacks), the steady rate the
images of the batches after the first two over their time. Peak RSS is each process's own
(getrusage of the child). Each side also reports where its epoch's time went, in the same phases,
and the thread counts it really ran with, read back during the run: PyTorch's from inside every
batch (Ultralytics resets the count when its trainer picks the device), gazegate's from `train
--profile` (rayon's pool, on which Burn's backend and our ops run). A round whose counts differ
gets no ratio, and the script fails: a ratio of two threads against one says nothing. With OPS=1
one more Ultralytics epoch runs under torch.profiler, and its per-operator table goes into the JSON.
"""

import json
import os
import platform
import re
import statistics
import subprocess
import sys
import tempfile

gazegate, data, imgsz, threads, rounds, out = sys.argv[1:7]
# DEVICE: cpu, or cuda / wgpu for ours against Ultralytics on the first GPU (device 0).
batch, device = os.environ.get("BATCH", "8"), os.environ.get("DEVICE", "cpu")
here = os.path.dirname(os.path.abspath(__file__))


def ultralytics(workdir, *extra):
    proc = subprocess.run(
        [sys.executable, os.path.join(here, "ultralytics_epoch.py"), data, imgsz, threads, workdir, *extra],
        check=True, capture_output=True, text=True)
    line = [l for l in proc.stdout.splitlines() if l.startswith("{")][-1]
    return json.loads(line)


def ours(workdir):
    env = dict(os.environ, RAYON_NUM_THREADS=threads)
    # --from-scratch: random weights like Ultralytics' yolov9t.yaml (train fine-tunes by default).
    cmd = [gazegate, "train", data, "--from-scratch", "--epochs", "1", "--imgsz", imgsz, "--batch",
           batch, "--cache", "--seed", "0", "--project", workdir, "--name", "run", "--profile",
           "--device", device]
    wrapped = [sys.executable, "-c",
               "import resource, subprocess, sys; subprocess.run(sys.argv[1:], check=True); "
               "print('peak_rss_kib', resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss)"] + cmd
    proc = subprocess.run(wrapped, check=True, capture_output=True, text=True, env=env)
    text = proc.stdout
    total = float(re.search(r"^all\s+([\d.]+)", text, re.M).group(1))
    val = float(re.search(r"^validation\s+([\d.]+)", text, re.M).group(1))
    batches = int(re.search(r"\((\d+) batches", text).group(1))
    rss = int(re.search(r"peak_rss_kib (\d+)", text).group(1))
    phases = {m.group(1): float(m.group(2)) for m in
              re.finditer(r"^(\w[\w +]*?)\s+([\d.]+)\s+[\d.]+\s+[\d.]+%$", text, re.M)}
    images = int(re.search(r"\(\d+ batches, (\d+) images\)", text).group(1))
    steady = float(re.search(r"^steady ([\d.]+) images/s", text, re.M).group(1))
    compute, loader = map(int, re.search(r"^threads (\d+) compute .*?, (\d+) loader", text, re.M).groups())
    return {"images_per_s": images / (total - val), "steady_images_per_s": steady,
            "batches": batches, "images": images,
            "threads": {"rayon_pool": compute, "burn_flex": compute, "loader_workers": loader,
                        "requested": int(threads)},
            "peak_rss_mib": rss / 1024, "phases_s": phases, "phase_batches": batches}


def compute_threads(side, got):
    """The thread counts one side's compute ran with during the epoch (a set)."""
    t = got["threads"]
    return set(t["torch_intra_op"]) if side == "ultralytics" else {t["rayon_pool"]}


rows = []
for r in range(int(rounds)):
    order = ["ultralytics", "gazegate"] if r % 2 == 0 else ["gazegate", "ultralytics"]
    got = {}
    for side in order:
        with tempfile.TemporaryDirectory() as work:
            got[side] = (ultralytics if side == "ultralytics" else ours)(work)
        print(side, got[side], file=sys.stderr)
    counts = {side: compute_threads(side, got[side]) for side in got}
    row = {"round": r, "first": order[0], **{k: v for k, v in got.items()},
           "compute_threads": {side: sorted(c) for side, c in counts.items()}}
    if len(counts["ultralytics"]) == 1 and counts["ultralytics"] == counts["gazegate"]:
        row["ratio"] = got["gazegate"]["images_per_s"] / got["ultralytics"]["images_per_s"]
        row["steady_ratio"] = got["gazegate"]["steady_images_per_s"] / got["ultralytics"]["steady_images_per_s"]
    else:
        row["refused"] = f"the sides ran on different thread counts: {row['compute_threads']}"
        print(f"round {r}: {row['refused']}; no ratio", file=sys.stderr)
    rows.append(row)
ops = None
if os.environ.get("OPS") == "1":
    with tempfile.TemporaryDirectory() as work:
        ops = ultralytics(work, "ops")["ops"]
cpu = next((l.split(":", 1)[1].strip() for l in open("/proc/cpuinfo") if l.startswith("model name")),
           platform.processor())
result = {
    "machine": {"cpu": cpu, "cores": os.cpu_count()},
    "settings": {"imgsz": int(imgsz), "batch": int(batch), "device": device, "threads": int(threads), "model": "yolov9-t from random weights",
                 "data": os.environ.get("GAZEGATE_VS_DATA", data), "ultralytics": "workers=0 (forced on CPU), cache=ram, amp off, torch.set_num_threads(threads) in on_train_start (after the trainer's own reset)",
                 "gazegate": "train --cache, its loader threads"},
    "rounds": rows,
}
compared = [r for r in rows if "ratio" in r]
if len(compared) == len(rows):
    result["median_ratio"] = statistics.median(r["ratio"] for r in rows)
    result["median_steady_ratio"] = statistics.median(r["steady_ratio"] for r in rows)
if ops:
    result["ultralytics_ops"] = ops
# Written beside its place and renamed, so an interrupted run leaves the old figures whole.
with open(out + ".partial", "w") as f:
    json.dump(result, f, indent=2)
    f.write("\n")
os.replace(out + ".partial", out)
if len(compared) != len(rows):
    sys.exit(f"{len(rows) - len(compared)} of {len(rows)} rounds ran on different thread counts: "
             f"no ratio reported (the rounds are in {out})")
print(json.dumps({"median_ratio": result["median_ratio"], "ratios": [r["ratio"] for r in rows],
                  "median_steady_ratio": result["median_steady_ratio"],
                  "compute_threads": rows[0]["compute_threads"]}))
