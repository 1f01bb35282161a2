"""Ultralytics' own ONNX export of a gazegate checkpoint's weights (scripts/export-vs-ultralytics).

A gazegate checkpoint holds the Ultralytics state dict under Ultralytics' key names (tests/fixtures/
yolov9t: `model.0.conv.weight` ... `model.22.dfl.conv.weight`), so the same weights load into
Ultralytics' own `DetectionModel` built from its `yolov9t.yaml`, strictly: every key must map, none
may be left over (only the BatchNorm `num_batches_tracked` counters, which gazegate does not keep).
The model is saved as an Ultralytics checkpoint (`{"model": DetectionModel}`, as released `.pt`
files are) and exported the way a user would: `YOLO(pt).export(format="onnx", imgsz=S)` with every
other argument at its default (static batch 1, opset from torch, onnxslim on).

With --int8 CALIB_DIR it also writes ONNX Runtime's `quantize_static` of that export, calibrated
on --calib-images (64) images of CALIB_DIR picked as `gazegate export --int8` picks them (spread
evenly over the sorted files: file int(i * max(n_files / n, 1))), letterboxed as Ultralytics'
predictor does, twice: with quantize_static's defaults (QDQ, per-tensor, every op it knows) and
as Ultralytics' own `export(quantize=8)` calls it (only Conv / Gemm / MatMul nodes, the decode
tail float). --names a,b sets the class names (default class0, class1, ...).

    python ultralytics_export.py WEIGHTS.safetensors IMGSZ OUT.onnx [--names A,B] [--int8 CALIB_DIR [--calib-images N]]
"""

import json
import os
import struct
import sys
import tempfile

import numpy as np
import torch
from safetensors.torch import load_file


def checkpoint_config(path):
    """The model configuration gazegate writes into the safetensors metadata."""
    with open(path, "rb") as f:
        (n,) = struct.unpack("<Q", f.read(8))
        header = json.loads(f.read(n))
    return json.loads(header.get("__metadata__", {}).get("gazegate.model_config", "{}"))


def ultralytics_model(weights, names=None):
    from ultralytics.nn.tasks import DetectionModel

    config = checkpoint_config(weights)
    variant, nc = config.get("variant", "t"), int(config.get("nc", 80))
    if config.get("head", "detect") != "detect":
        sys.exit(f"{weights}: head {config['head']}; Ultralytics' yolov9 has the Detect head only")
    model = DetectionModel(f"yolov9{variant}.yaml", nc=nc, verbose=False)
    state = {k: v.float() for k, v in load_file(weights).items()}
    own = model.state_dict()
    missing = [k for k in own if k not in state and not k.endswith("num_batches_tracked")]
    unused = [k for k in state if k not in own]
    shapes = [k for k in state if k in own and own[k].shape != state[k].shape]
    if missing or unused or shapes:
        sys.exit(f"{weights} does not map onto Ultralytics' yolov9{variant} (nc {nc}): "
                 f"missing {missing[:5]}, unused {unused[:5]}, shape mismatches {shapes[:5]}")
    model.load_state_dict(state, strict=False)
    names = names or [f"class{i}" for i in range(nc)]
    if len(names) != nc:
        sys.exit(f"{len(names)} names for a model of {nc} classes")
    model.names = dict(enumerate(names))
    return model, len(state)


def letterbox(path, imgsz):
    """An image as Ultralytics' predictor feeds it: long side to imgsz, centred on grey 114, RGB /255."""
    import cv2

    im = cv2.imread(path)
    h, w = im.shape[:2]
    r = min(imgsz / h, imgsz / w)
    nh, nw = round(h * r), round(w * r)
    im = cv2.resize(im, (nw, nh), interpolation=cv2.INTER_LINEAR)
    top, left = (imgsz - nh) // 2, (imgsz - nw) // 2
    canvas = np.full((imgsz, imgsz, 3), 114, np.uint8)
    canvas[top:top + nh, left:left + nw] = im
    return (canvas[:, :, ::-1].transpose(2, 0, 1)[None].astype(np.float32) / 255.0).copy()


def quantize(onnx_file, calib_dir, n, imgsz, out_default, out_ultralytics):
    import onnx
    from onnxruntime.quantization import CalibrationDataReader, quantize_static

    every = sorted(os.path.join(d, f) for d, _, fs in os.walk(calib_dir) for f in fs
                   if f.lower().endswith((".jpg", ".jpeg", ".png")))
    if not every:
        sys.exit(f"{calib_dir}: no calibration images")
    step = max(len(every) / n, 1.0)
    files = [every[int(i * step)] for i in range(min(n, len(every)))]

    class Reader(CalibrationDataReader):
        def __init__(self):
            self.it = iter(files)

        def get_next(self):
            f = next(self.it, None)
            return None if f is None else {"images": letterbox(f, imgsz)}

        def rewind(self):
            self.it = iter(files)

    quantize_static(onnx_file, out_default, Reader())
    graph = onnx.load(onnx_file).graph
    exclude = [n.name for n in graph.node if n.op_type not in {"Conv", "Gemm", "MatMul"}]
    quantize_static(onnx_file, out_ultralytics, Reader(), nodes_to_exclude=exclude)
    return len(files)


def main():
    args = sys.argv[1:]

    def option(name, default=None):
        if name not in args:
            return default
        i = args.index(name)
        value = args[i + 1]
        del args[i:i + 2]
        return value

    int8, calib = option("--int8"), int(option("--calib-images", "64"))
    names = option("--names")
    weights, imgsz, out = args[0], int(args[1]), args[2]
    torch.set_num_threads(max(1, int(os.environ.get("THREADS", "2"))))
    from ultralytics import YOLO
    import ultralytics

    model, tensors = ultralytics_model(weights, names.split(",") if names else None)
    with tempfile.TemporaryDirectory() as tmp:
        pt = os.path.join(tmp, "peer.pt")
        torch.save({"model": model, "train_args": {}}, pt)
        exported = YOLO(pt).export(format="onnx", imgsz=imgsz)
        os.replace(exported, out + ".partial")
        os.replace(out + ".partial", out)
    info = {"weights": weights, "tensors": tensors, "imgsz": imgsz, "onnx": out,
            "ultralytics": ultralytics.__version__, "torch": torch.__version__}
    if int8:
        stem = out[:-5] if out.endswith(".onnx") else out
        default, ultra = f"{stem}-qs-default.onnx", f"{stem}-qs-ultralytics.onnx"
        info["calibration_images"] = quantize(out, int8, calib, imgsz, default, ultra)
        info["int8"] = {"quantize_static_defaults": default, "ultralytics_quantize8": ultra}
    print(json.dumps(info))


if __name__ == "__main__":
    main()
