"""Peer trackers for `tests/bench/run.py`: OpenCV NanoTrack v2, CSRT and KCF (opencv-contrib-python-headless)
on the same frames as `spiketrack bench`, one thread, warm-up then medians of the per-frame update time.
Prints one JSON row per tracker. Usage: python peers.py SEQUENCE_DIR WEIGHTS_DIR FRAMES WARMUP REPS [x,y,w,h]
(the initial box; default: the sequence's first ground-truth line)."""
import json
import os
import re
import statistics
import sys
import time

import cv2


def trackers(weights):
    """[(name, constructor)] of the peers: NanoTrack v2 (its ONNX backbone and head), CSRT, and KCF
    with detect_thresh 0 (metrics.md's settings)."""
    def nano():
        p = cv2.TrackerNano_Params()
        p.backbone = os.path.join(weights, "nanotrack", "nanotrackv2", "nanotrack_backbone_sim.onnx")
        p.neckhead = os.path.join(weights, "nanotrack", "nanotrackv2", "nanotrack_head_sim.onnx")
        return cv2.TrackerNano_create(p)

    def kcf():
        p = cv2.TrackerKCF_Params()
        p.detect_thresh = 0.0
        return cv2.TrackerKCF_create(p)
    return [("OpenCV NanoTrack v2", nano), ("OpenCV CSRT", cv2.TrackerCSRT_create), ("OpenCV KCF", kcf)]


def main():
    seq, weights, n, warmup, reps = sys.argv[1], sys.argv[2], int(sys.argv[3]), int(sys.argv[4]), int(sys.argv[5])
    cv2.setNumThreads(1)
    img = os.path.join(seq, "img")
    files = sorted(f for f in os.listdir(img) if f.lower().endswith((".jpg", ".png")))[:n]
    frames = [cv2.imread(os.path.join(img, f)) for f in files]
    if len(sys.argv) > 6:
        x, y, w, h = [float(t) for t in sys.argv[6].split(",")]
    else:
        with open(os.path.join(seq, "groundtruth_rect.txt")) as f:
            x, y, w, h = [float(t) for t in re.split(r"[,\t ]+", f.readline().strip())]
    init = (int(round(x)), int(round(y)), int(round(w)), int(round(h)))

    for name, make in trackers(weights):
        times, inits = [], []
        t = make()
        t.init(frames[0], init)
        for k in range(warmup):
            t.update(frames[1 + k % (len(frames) - 1)])
        for _ in range(reps):
            t = make()
            c = time.perf_counter()
            t.init(frames[0], init)
            inits.append((time.perf_counter() - c) * 1e3)
            for fr in frames[1:]:
                c = time.perf_counter()
                t.update(fr)
                times.append((time.perf_counter() - c) * 1e3)
        med = statistics.median(times)
        print(json.dumps({"runtime": "native (OpenCV %s, 1 thread)" % cv2.__version__, "model": name, "mode": "-",
                          "template_ms": statistics.median(inits), "total_ms": med, "fps": 1e3 / med, "samples": len(times)}))


if __name__ == "__main__":
    main()
