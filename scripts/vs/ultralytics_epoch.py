"""One Ultralytics training epoch of yolov9-t from random weights (scripts/bench-vs-ultralytics).

Prints one JSON line: training images/s over the epoch's batches (from the epoch's start to its
last batch's end, timed by callbacks; first batches included, as gazegate's figure includes
them) and the process's peak resident memory. Arguments: data.yaml imgsz threads workdir.
"""

import json
import resource
import sys
import time

import torch

torch.set_num_threads(int(sys.argv[3]))
from ultralytics import YOLO  # noqa: E402  (after the thread count, which it reads)

data, imgsz = sys.argv[1], int(sys.argv[2])
stamps = []
model = YOLO("yolov9t.yaml")
model.add_callback("on_train_epoch_start", lambda trainer: stamps.append(time.perf_counter()))
model.add_callback("on_train_batch_end", lambda trainer: stamps.append(time.perf_counter()))
# Ultralytics forces workers=0 on the CPU; the rest is the trainer's own defaults but plots and
# AMP (CUDA only) off and the images cached in RAM, as `gazegate train --cache` does.
model.train(data=data, epochs=1, imgsz=imgsz, batch=8, workers=0, device="cpu", val=False,
            plots=False, amp=False, cache="ram", seed=0, project=sys.argv[4], name="run",
            exist_ok=True, verbose=False)
batches = len(stamps) - 1
print(json.dumps({
    "images_per_s": batches * 8 / (stamps[-1] - stamps[0]),
    "batches": batches,
    "peak_rss_mib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
}))
