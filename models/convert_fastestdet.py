"""FastestDet (dog-qiuqiu/FastestDet, commit 50473cd, BSD-3-Clause) -> models/detector/fastestdet.*

1. the author's PyTorch state dict -> `fastestdet.safetensors` (float32, the author's keys, BN kept
   as it is: the engine folds it at load like every model's `conv_bn`; `num_batches_tracked`
   dropped);
2. `fastestdet.json`: input size, score threshold, NMS IoU, class names (coco.names), energy model,
   SNN settings;
3. SNN thresholds: `spiketrack detect FRAMES --calibrate --percentile 100` (the engine's own
   calibration, the same `Calibration` the tracker uses: each channel's largest ANN activation on
   a few frames of ../shared/data/train_extra, never the evaluation sequences), written into the
   safetensors as `snn.threshold.<site>`. No bias calibration: burst neurons end each pass at the
   counts of the ANN quantised to `burst_levels` levels, which a bias would move away from;
4. the sites' own burst levels (`snn.site_levels`, from `SITE_LEVELS` by name prefix).

Run from the repository root on a fresh machine (needs torch, safetensors; cargo builds the CLI):

    python3 models/convert_fastestdet.py [--weights ../shared/weights/fastestdet] [--data ../shared/data]
"""
import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile

import numpy as np
import torch
from safetensors.numpy import save_file

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.join(ROOT, "models", "reference"))
import site_levels  # noqa: E402
OUT = os.path.join(ROOT, "models", "detector")

# frames for calibration: person sequences of train_extra (source-disjoint from the 23 evaluation
# sequences), 3 frames each spread over the sequence
CALIBRATION = ["OTB_Basketball", "OTB_BlurBody", "OTB_Singer1", "VOT2014_bolt", "OTB_Skating2",
               "VOT2013_bicycle"]
FRAMES_PER_SEQUENCE = 3
PERCENTILE = 100.0
HEADROOM = 1.0

# burst neurons of 64 levels on T = 4 steps (models/detector/MODEL_CARD.md: with the thresholds at
# the maxima, the smallest of 64 and 96 levels within 0.02 of the ANN's person recall on the tuning
# frames), and 24 levels at the firing sites whose names start with these prefixes (stage 3 and 4,
# the SPP with the stride-8 features' pooling, the head: within 0.02 of the ANN on the tuning frames
# at 0.56x the energy; the stem and stage 2 keep 64, which lost recall at 16)
SITE_LEVELS = {"backbone.stage3": 24, "backbone.stage4": 24, "avg_pool": 24, "SPP": 24, "detect_head": 24}
SNN = {
    "timesteps": 4,
    "schedule": "time_stepped",
    "neuron": "burst",
    "burst_levels": 64,
    "v_init": 0.5,
    "normalisation": {"method": "percentile", "p": PERCENTILE, "channel_wise": True},
    "readout_from": 0,
}


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--weights", default=os.path.join(ROOT, "..", "shared", "weights", "fastestdet"))
    ap.add_argument("--data", default=os.environ.get("SPIKETRACK_DATA", os.path.join(ROOT, "..", "shared", "data")))
    ap.add_argument("--bin", default=None, help="a built spiketrack binary (default: cargo run --release)")
    ap.add_argument("--percentile", type=float, default=PERCENTILE)
    ap.add_argument("--headroom", type=float, default=HEADROOM)
    a = ap.parse_args()
    os.makedirs(OUT, exist_ok=True)
    sd = torch.load(os.path.join(a.weights, "fastestdet_coco_ap05_0.253.pth"), map_location="cpu")
    tensors = {k: v.float().numpy().astype(np.float32) for k, v in sd.items() if not k.endswith("num_batches_tracked")}
    st = os.path.join(OUT, "fastestdet.safetensors")
    save_file(tensors, st)
    names = [l.strip() for l in open(os.path.join(a.weights, "coco.names")) if l.strip()]
    frames = []
    for seq in CALIBRATION:
        d = os.path.join(a.data, "train_extra", "sequences", seq, "img")
        imgs = sorted(f for f in os.listdir(d) if f.lower().endswith((".jpg", ".png")))
        step = max(1, len(imgs) // FRAMES_PER_SEQUENCE)
        frames += [os.path.join(d, f) for f in imgs[::step][:FRAMES_PER_SEQUENCE]]
    snn = dict(SNN)
    snn["normalisation"] = {"method": "percentile", "p": a.percentile, "channel_wise": True}
    cfg = {
        "name": "fastestdet",
        "input_size": 352,
        "score_threshold": 0.65,
        "nms_iou": 0.45,
        "class_names": names,
        "energy": {"mac_pj": 4.6, "ac_pj": 0.9},
        "snn": snn,
        "linear_dw": "on_off",
        "calibration": {
            "method": f"spiketrack detect --calibrate --percentile {a.percentile:g}"
                      + (f" --headroom {a.headroom:g}" if a.headroom != 1 else "")
                      + f" (ANN activations, the {a.percentile:g}th percentile per channel"
                      + (f" times {a.headroom:g})" if a.headroom != 1 else ")"),
            "frames": [os.path.relpath(f, a.data) for f in frames],
            "data": "../shared/data/train_extra (not the evaluation sequences)",
        },
        "provenance": {
            "source": "dog-qiuqiu/FastestDet commit 50473cd, weights/weight_AP05:0.253207_280-epoch.pth "
                      "(shared as fastestdet_coco_ap05_0.253.pth), BSD-3-Clause",
            "script": "models/convert_fastestdet.py",
            "map_coco_val2017": {"ap50": 0.253, "ap50_95": 0.130, "by": "the author, at 352x352"},
        },
    }
    js = os.path.join(OUT, "fastestdet.json")
    with open(js, "w") as f:
        json.dump(cfg, f, indent=1)
        f.write("\n")
    # calibrate with the engine (the same frames copied into one folder for the CLI)
    with tempfile.TemporaryDirectory() as tmp:
        for i, f in enumerate(frames):
            shutil.copy(f, os.path.join(tmp, f"{i:03d}{os.path.splitext(f)[1]}"))
        calibrated = os.path.join(tmp, "calibrated.safetensors")
        cmd = ([a.bin] if a.bin else ["cargo", "run", "--release", "-q", "-p", "spiketrack-cli", "--"])
        cmd += ["detect", tmp, "--model", st, "--calibrate", calibrated, "--percentile", str(a.percentile),
                "--headroom", str(a.headroom)]
        print(" ".join(cmd), file=sys.stderr)
        subprocess.run(cmd, check=True, cwd=ROOT)
        shutil.copy(calibrated, st)
    # the sites' own levels, by name prefix over the calibrated file's firing sites
    try:
        snn["site_levels"] = site_levels.by_prefix(site_levels.firing_sites(st), SITE_LEVELS)
    except ValueError as e:
        sys.exit(f"SITE_LEVELS: {e}")
    with open(js, "w") as f:
        json.dump(cfg, f, indent=1)
        f.write("\n")
    print(f"wrote {st} ({os.path.getsize(st)} bytes) and {js}")


if __name__ == "__main__":
    main()
