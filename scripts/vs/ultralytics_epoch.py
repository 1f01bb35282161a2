"""One Ultralytics training epoch of yolov9-t from random weights (scripts/bench-vs-ultralytics).

Prints one JSON line: training images/s over the epoch's batches (from the epoch's start to its
last batch's end, timed by callbacks; first batches included, as gazegate's figure includes
them), the steady rate after the first two batches (the images of the batches counted), the
thread counts PyTorch ran with (read inside every batch), the process's peak resident memory, and where the time went in the phases
`gazegate train --profile` reports (wall-clock spans around the trainer's own calls, exclusive
of the spans nested in them; what no span covers is the loader, the batch preprocessing and the
trainer's bookkeeping). Arguments: data.yaml imgsz threads workdir [ops]; the environment's BATCH (8)
and DEVICE (cpu; cuda or wgpu: PyTorch on GPU 0, with its peak GPU memory) as compare.py sets them.

With `ops`, batches OPS_FROM .. OPS_FROM + OPS_BATCHES (default 8 .. 12) also run under
torch.profiler and its per-operator table (self CPU time) is added to the JSON; the phase spans
leave those batches out, so the profiler's overhead does not reach them.
"""

import json
import os
import resource
import sys
import time

import torch

from ultralytics import YOLO  # noqa: E402
from ultralytics.engine.trainer import BaseTrainer  # noqa: E402
from ultralytics.nn.tasks import BaseModel  # noqa: E402
from ultralytics.utils.torch_utils import ModelEMA  # noqa: E402

# Ultralytics' trainer resets PyTorch's thread count when it picks the device (select_device sets
# NUM_THREADS = min(8, cpu_count - 1), one thread on 2 cores), so a count set before the trainer
# exists does not hold: `on_train_start` sets it again, after that reset, and every batch reads
# it back (the JSON records what PyTorch really ran with).
threads = int(sys.argv[3])

data, imgsz = sys.argv[1], int(sys.argv[2])
batch = int(os.environ.get("BATCH", "8"))
# DEVICE as compare.py passes it: cpu, or a GPU backend of ours (cuda, wgpu) = PyTorch on GPU 0.
device = "cpu" if os.environ.get("DEVICE", "cpu") == "cpu" else "0"
want_ops = len(sys.argv) > 5 and sys.argv[5] == "ops"
ops_from = int(os.environ.get("OPS_FROM", "8"))
ops_batches = int(os.environ.get("OPS_BATCHES", "4"))


class Phases:
    """Exclusive wall-clock time per phase: a nested span's time is taken from its parent's."""

    def __init__(self):
        self.seconds = {}
        self.stack = []
        # Off outside the epoch's batches (model set-up, the final validation) and under the profiler.
        self.paused = True

    def wrap(self, owner, attr, phase):
        inner = getattr(owner, attr)

        def timed(*args, **kwargs):
            with torch.profiler.record_function(phase):
                start = time.perf_counter()
                self.stack.append(0.0)
                try:
                    return inner(*args, **kwargs)
                finally:
                    took = time.perf_counter() - start
                    nested = self.stack.pop()
                    if self.stack:
                        self.stack[-1] += took
                    if not self.paused:
                        self.seconds[phase] = self.seconds.get(phase, 0.0) + took - nested

        setattr(owner, attr, timed)


phases = Phases()
phases.wrap(BaseModel, "predict", "forward")
phases.wrap(BaseModel, "loss", "assignment + loss")
phases.wrap(torch.autograd, "backward", "backward")
phases.wrap(BaseTrainer, "optimizer_step", "optimizer")
phases.wrap(ModelEMA, "update", "EMA")

stamps = []
# Images per batch, as the loader handed them (the last batch may be short).
batch_images = []
threads_seen = set()
state = {"batch": 0, "paused_s": 0.0}
profiler = torch.profiler.profile(activities=[torch.profiler.ProfilerActivity.CPU]
                                  + ([torch.profiler.ProfilerActivity.CUDA] if device != "cpu" else []))


def train_start(trainer):
    torch.set_num_threads(threads)


def epoch_start(trainer):
    stamps.append(time.perf_counter())
    phases.paused = False


def batch_start(trainer):
    if want_ops and state["batch"] == ops_from:
        phases.paused = True
        profiler.start()


def batch_end(trainer):
    if device != "cpu":
        torch.cuda.synchronize()  # a batch ends when the GPU is done with it
    stamps.append(time.perf_counter())
    threads_seen.add(torch.get_num_threads())
    # The trainer keeps its batch in a local; the loader's batches are full but for the last.
    n, size = len(trainer.train_loader.dataset), trainer.batch_size
    batch_images.append(max(0, min(size, n - state["batch"] * size)))
    state["batch"] += 1
    if want_ops and ops_from < state["batch"] <= ops_from + ops_batches:
        # The whole interval since the last batch ended, its loading included.
        state["paused_s"] += stamps[-1] - stamps[-2]
        if state["batch"] == ops_from + ops_batches:
            profiler.stop()
            phases.paused = False
    if state["batch"] == len(trainer.train_loader):
        phases.paused = True


model = YOLO("yolov9t.yaml")
model.add_callback("on_train_start", train_start)
model.add_callback("on_train_epoch_start", epoch_start)
model.add_callback("on_train_batch_start", batch_start)
model.add_callback("on_train_batch_end", batch_end)
# Ultralytics forces workers=0 on the CPU (on a GPU: its default 8); the rest is the trainer's
# own defaults but plots and AMP off and the images cached in RAM, as `gazegate train --cache`
# does. On a GPU the phase spans time the launches, not the kernels (only batch ends synchronise).
model.train(data=data, epochs=1, imgsz=imgsz, batch=batch, workers=0 if device == "cpu" else 8,
            device=device, val=False,
            plots=False, amp=False, cache="ram", seed=0, project=sys.argv[4], name="run",
            exist_ok=True, verbose=False)
batches = len(stamps) - 1
train_s = stamps[-1] - stamps[0]

spans = train_s - state["paused_s"]
result = {
    "images_per_s": sum(batch_images) / train_s,
    # After the first two batches, as gazegate's `steady` line: the images of batches 2.. over the
    # time from the end of batch 1 (stamps[k] is batch k-1's end, stamps[0] the epoch's start).
    "steady_images_per_s": sum(batch_images[2:]) / (stamps[-1] - stamps[2]),
    "batches": batches,
    "images": sum(batch_images),
    "threads": {"torch_intra_op": sorted(threads_seen), "torch_inter_op": torch.get_num_interop_threads(),
                "requested": threads},
    "peak_rss_mib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
    "phases_s": {**phases.seconds, "loader + rest": spans - sum(phases.seconds.values())},
    "phase_batches": batches - (ops_batches if want_ops else 0),
}
if device != "cpu":
    result["peak_gpu_mib"] = torch.cuda.max_memory_allocated() / 2**20
if want_ops:
    rows = sorted(profiler.key_averages(), key=lambda e: e.self_cpu_time_total, reverse=True)
    total = sum(e.self_cpu_time_total for e in rows)
    result["ops"] = {
        "batches": ops_batches,
        "self_cpu_ms_total": total / 1000,
        "top": [{"op": e.key, "calls": e.count, "self_cpu_ms": e.self_cpu_time_total / 1000,
                 "share": e.self_cpu_time_total / total} for e in rows[:25]],
    }
print(json.dumps(result))
