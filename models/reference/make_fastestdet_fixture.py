"""Writes crate/spiketrack/tests/fixtures/fastestdet/ (tests/detect.rs):

* `<name>_input.png`: the cv2 preprocessing of an image (BGR, INTER_AREA to 352x352), stored as a
  lossless PNG (cv2.imwrite, so decoding it as RGB gives the BGR planes swapped back);
* `<name>_source.png`: the decoded source image itself (OTB_Man only: small), for the resize test;
* `outputs.safetensors`: `<name>` = onnxruntime's [85, 22, 22] map of the author's FastestDet.onnx
  on `<name>_input.png / 255` (sigmoid on channel 0, softmax over 5..84, 1..4 raw), and `resize.*`:
  small synthetic INTER_AREA cases (`resize.<i>.src` u8 HxWx3, `resize.<i>.dst` = cv2.resize of it,
  `resize.<i>.size` = [dst_w, dst_h]) covering area averaging (integer and fractional scales),
  enlarging, and one axis of each.

    /work/venv/bin/python models/reference/make_fastestdet_fixture.py [--weights ../shared/weights/fastestdet] [--data ../shared/data]

Also checks the PyTorch twin (fastestdet.py) against the ONNX (max abs error printed).
"""
import argparse
import os
import sys

import cv2
import numpy as np
import onnxruntime as ort
import torch
from safetensors.numpy import save_file

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import fastestdet as fd  # noqa: E402

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--weights", default=os.path.join(ROOT, "..", "shared", "weights", "fastestdet"))
    ap.add_argument("--data", default=os.environ.get("SPIKETRACK_DATA", os.path.join(ROOT, "..", "shared", "data")))
    ap.add_argument("--out", default=os.path.join(ROOT, "crate", "spiketrack", "tests", "fixtures", "fastestdet"))
    a = ap.parse_args()
    os.makedirs(a.out, exist_ok=True)
    sess = ort.InferenceSession(os.path.join(a.weights, "FastestDet.onnx"))
    twin = fd.load(os.path.join(a.weights, "fastestdet_coco_ap05_0.253.pth"))
    images = {
        "sample_3": os.path.join(a.weights, "sample_3.jpg"),
        "otb_man_0001": os.path.join(a.data, "sequences", "OTB_Man", "img", "0001.jpg"),
    }
    tensors = {}
    for name, path in images.items():
        img = cv2.imread(path, cv2.IMREAD_COLOR)
        u8, x = fd.preprocess(img)
        cv2.imwrite(os.path.join(a.out, f"{name}_input.png"), u8)
        if name == "otb_man_0001":
            cv2.imwrite(os.path.join(a.out, f"{name}_source.png"), img)
        out = sess.run(None, {sess.get_inputs()[0].name: x})[0][0]
        with torch.no_grad():
            t = twin(torch.from_numpy(x))[0].numpy()
        print(f"{name}: {img.shape[1]}x{img.shape[0]}, twin vs onnx max abs {np.abs(out - t).max():.2e}")
        for d in fd.decode(out, img.shape[1], img.shape[0]):
            print("   ", [round(float(v), 1) for v in d[:4]], round(d[4], 3), d[5])
        tensors[name] = out.astype(np.float32)
    rng = np.random.default_rng(15)
    cases = [((97, 61), (40, 30)), ((64, 48), (32, 24)), ((30, 20), (44, 52)), ((90, 20), (40, 35)),
             ((23, 70), (50, 31)), ((50, 50), (50, 50)), ((353, 5), (352, 3))]
    for i, ((sw, sh), (dw, dh)) in enumerate(cases):
        src = rng.integers(0, 256, (sh, sw, 3), dtype=np.uint8)
        src = cv2.GaussianBlur(src, (3, 3), 0) if i % 2 else src  # smooth and rough images
        tensors[f"resize.{i}.src"] = src
        tensors[f"resize.{i}.dst"] = cv2.resize(src, (dw, dh), interpolation=cv2.INTER_AREA)
        tensors[f"resize.{i}.size"] = np.array([dw, dh], dtype=np.int64)
    save_file(tensors, os.path.join(a.out, "outputs.safetensors"))
    print("cv2", cv2.__version__, "onnxruntime", ort.__version__)


if __name__ == "__main__":
    main()
