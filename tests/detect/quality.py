"""Person recall and precision of the spiking detector (`spiketrack detect --json`, ANN and SNN) and
of the author's network under onnxruntime, against the ground truth of the person sequences.

Frames: the first of each sequence and every `--every`-th after it (frame indices 0, 10, 20, ...).
The ground truth labels only the tracked person, other people in the frame are unlabelled, so:
* **recall** = frames where some person detection has IoU >= 0.5 with the ground-truth box / frames;
* **precision** (top-1) = frames whose best-scoring person detection has IoU >= 0.5 with the
  ground-truth box / frames with at least one person detection (a second, unlabelled person found
  with a higher score counts as a miss, so this is a lower bound of the true precision).
Detections: score > 0.65 after NMS 0.45 (the shipped config), class person. Energy: mean per frame.

    python3 tests/detect/quality.py --bin target/release/spiketrack [--timesteps 8,16,32] [--layerwise 16]
        [--every 10] [--set snn.neuron=if ...] [--data ../shared/data] [--out report.md]

`--set KEY=VALUE` (repeatable) edits the model JSON for every spiking row (a copy; e.g.
`snn.neuron=if`, `linear_dw=on_off`, `snn.v_init=0.5`); `--site-levels PREFIX=L` (repeatable) gives
every firing site whose name starts with PREFIX (the weights' `snn.threshold.*` sites) its own burst
levels `L` in `snn.site_levels` (e.g. `--site-levels SPP=16 --site-levels backbone.stage3=16`); `--weights` points at other weights (e.g.
calibrated at another percentile); `--split train_extra` measures on the person sequences of
../shared/data/train_extra instead (it shares frames with the 18 calibration frames), `--split tune`
on the tuning split of tests/detect/sweep.py (source repositories the calibration frames do not come from).
"""
import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
sys.path.insert(0, os.path.join(ROOT, "models", "reference"))
import site_levels  # noqa: E402

# sequences whose ground truth is a whole person (sequences.json's challenges; faces excluded, and
# OTB_DragonBaby, whose box is the child's head)
EVAL = ["OTB_Skating1", "OTB_Skiing", "OTB_Woman", "otb_Crossing",
        "otb_Human3_first199", "uav123_10fps_person11"]
# train_extra's person sequences (the calibration frames come from the first six: --split train_extra
# shares frames with them, frame 0 of each sequence at least)
TRAIN = ["OTB_Basketball", "OTB_BlurBody", "OTB_Singer1", "VOT2014_bolt", "OTB_Skating2",
         "VOT2013_bicycle", "DTB70_MountainBike6"]
# the tuning split (tests/detect/sweep.py): train_extra's person sequences from source repositories
# none of the calibration frames come from (train_extra/sequences.json's source_repo: all
# vision4robotics/*; the calibration frames' repositories are aarentai, zemplenyib, WilliamLiPro,
# lenartrupnik and NIPC-Project), whole-body boxes (OTB_Girl and OTB_Surfer are faces); group1_4 and
# group3_2 left out: the ANN finds their person on none of their frames (every 5th), so they cannot
# tell SNN settings apart
TUNE = ["DTB70_MountainBike6", "UAV123_10fps_group1_1", "UAV123_10fps_group2_2", "UAV123_10fps_bike1",
        "UAV123_10fps_wakeboard3", "UAV123_10fps_wakeboard4", "UAV123_10fps_wakeboard5"]
SPLITS = {"eval": EVAL, "train_extra": TRAIN, "tune": TUNE}


def read_gt(path):
    boxes = []
    for line in open(path):
        line = line.strip().replace("\t", ",").replace(" ", ",")
        vals = [v for v in line.split(",") if v]
        try:
            b = [float(v) for v in vals[:4]]
        except ValueError:
            b = None
        boxes.append(b if b and len(b) == 4 and b[2] > 0 and b[3] > 0 else None)
    return boxes


def frames(data, split, names, every, limit):
    base = os.path.join(data, "sequences") if split == "eval" else os.path.join(data, "train_extra", "sequences")
    out = []
    for name in names:
        d = os.path.join(base, name)
        img = os.path.join(d, "img")
        files = sorted(f for f in os.listdir(img) if f.lower().endswith((".jpg", ".png")))
        gt = read_gt(os.path.join(d, "groundtruth_rect.txt"))
        for i in range(0, min(len(files), len(gt)), every):
            if gt[i] is not None:
                out.append((f"{name}__{files[i]}", os.path.join(img, files[i]), gt[i]))
    return out[:limit] if limit else out


def iou(a, b):
    iw = min(a[0] + a[2], b[0] + b[2]) - max(a[0], b[0])
    ih = min(a[1] + a[3], b[1] + b[3]) - max(a[1], b[1])
    if iw <= 0 or ih <= 0:
        return 0.0
    i = iw * ih
    return i / (a[2] * a[3] + b[2] * b[3] - i)


def score(rows, gts):
    """rows: {key: [(box, score), ...] person detections}; returns (recall, precision, n, with_det)."""
    hit = top = with_det = 0
    for key, gt in gts.items():
        dets = sorted(rows.get(key, []), key=lambda d: -d[1])
        if any(iou(b, gt) >= 0.5 for b, _ in dets):
            hit += 1
        if dets:
            with_det += 1
            top += iou(dets[0][0], gt) >= 0.5
    n = len(gts)
    return hit / max(n, 1), top / max(with_det, 1), n, with_det


def run_cli(bin_, folder, model, mode, t=None, schedule=None):
    cmd = [bin_, "detect", folder, "--model", model, "--mode", mode, "--class", "person", "--json"]
    if t:
        cmd += ["--timesteps", str(t)]
    if schedule:
        cmd += ["--schedule", schedule]
    t0 = time.time()
    out = subprocess.run(cmd, check=True, capture_output=True, text=True).stdout
    lines = [json.loads(l) for l in out.splitlines() if l.strip()]
    rows = {os.path.basename(l["image"]): [(d["box"], d["score"]) for d in l["detections"]] for l in lines}
    n = max(len(lines), 1)
    mean = lambda k: sum(l[k] for l in lines) / n
    cost = {k: mean(k) for k in ("energy_j", "macs", "acs", "membrane_updates", "spikes", "ms")}
    cost["wall_s"] = time.time() - t0
    return rows, cost


def reference(items, weights):
    import cv2
    import onnxruntime as ort
    import fastestdet as fd
    sess = ort.InferenceSession(os.path.join(weights, "FastestDet.onnx"))
    rows = {}
    for key, path, _ in items:
        img = cv2.imread(path, cv2.IMREAD_COLOR)
        _, x = fd.preprocess(img)
        out = sess.run(None, {sess.get_inputs()[0].name: x})[0][0]
        rows[key] = [((d[0], d[1], d[2], d[3]), d[4]) for d in fd.decode(out, img.shape[1], img.shape[0]) if d[5] == 0]
    return rows


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--bin", default=os.path.join(ROOT, "target", "release", "spiketrack"))
    ap.add_argument("--model", default=os.path.join(ROOT, "models", "detector", "fastestdet.json"))
    ap.add_argument("--weights", default=None, help="other weights for the model JSON")
    ap.add_argument("--data", default=os.environ.get("SPIKETRACK_DATA", os.path.join(ROOT, "..", "shared", "data")))
    ap.add_argument("--fastestdet", default=os.path.join(ROOT, "..", "shared", "weights", "fastestdet"))
    ap.add_argument("--split", default="eval", choices=sorted(SPLITS))
    ap.add_argument("--every", type=int, default=10)
    ap.add_argument("--limit", type=int, default=0, help="at most this many frames (smoke test)")
    ap.add_argument("--timesteps", default="8,16,32")
    ap.add_argument("--layerwise", default="16")
    ap.add_argument("--set", action="append", default=[])
    ap.add_argument("--site-levels", action="append", default=[], metavar="PREFIX=L")
    ap.add_argument("--no-reference", action="store_true")
    ap.add_argument("--out", default=None)
    ap.add_argument("--json-out", default=None)
    a = ap.parse_args()
    items = frames(a.data, a.split, SPLITS[a.split], a.every, a.limit)
    gts = {k: g for k, _, g in items}
    tmp = tempfile.mkdtemp(prefix="detect_quality_")
    try:
        folder = os.path.join(tmp, "frames")
        os.makedirs(folder)
        for key, path, _ in items:
            os.symlink(os.path.abspath(path), os.path.join(folder, key))
        cfg = json.load(open(a.model))
        for kv in a.set:
            k, v = kv.split("=", 1)
            node = cfg
            *path, last = k.split(".")
            for p in path:
                node = node[p]
            try:
                node[last] = json.loads(v)
            except json.JSONDecodeError:
                node[last] = v
        src = a.weights or os.path.splitext(a.model)[0] + ".safetensors"
        if a.site_levels:
            wanted = {kv.split("=", 1)[0]: int(kv.split("=", 1)[1]) for kv in a.site_levels}
            try:
                cfg["snn"].setdefault("site_levels", {}).update(site_levels.by_prefix(site_levels.firing_sites(src), wanted))
            except ValueError as e:
                sys.exit(f"--site-levels: {e}")
        model = os.path.join(tmp, "model.json")
        json.dump(cfg, open(model, "w"))
        os.symlink(os.path.abspath(src), os.path.join(tmp, "model.safetensors"))
        results = []
        if not a.no_reference:
            r = score(reference(items, a.fastestdet), gts)
            results.append(("onnxruntime (author's ONNX + decoding)", r, None))
        rows, cost = run_cli(a.bin, folder, model, "ann")
        results.append(("spiketrack ANN", score(rows, gts), cost))
        for t in [int(x) for x in a.timesteps.split(",") if x]:
            rows, cost = run_cli(a.bin, folder, model, "snn", t, "time_stepped")
            results.append((f"spiketrack SNN, time-stepped, T = {t}", score(rows, gts), cost))
        for t in [int(x) for x in a.layerwise.split(",") if x]:
            rows, cost = run_cli(a.bin, folder, model, "snn", t, "layerwise")
            results.append((f"spiketrack SNN, layerwise, T = {t}", score(rows, gts), cost))
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    n = len(items)
    lines = [f"{a.split}: {n} frames of {len(set(k.split('__')[0] for k in gts))} person sequences, every {a.every}th; "
             f"SNN settings: {cfg['snn']['neuron']} neurons, linear_dw {cfg.get('linear_dw', 'composed')}"
             + (f", {' '.join(a.set)}" if a.set else "")
             + (f", site levels {' '.join(a.site_levels)}" if a.site_levels else ""),
             "",
             "| detector | person recall | precision (top-1) | frames with a person | energy per frame (mJ) | MACs / ACs / membrane updates per frame | ms per frame |",
             "|---|---|---|---|---|---|---|"]
    for name, (rec, prec, nf, wd), cost in results:
        if cost:
            e = f"{cost['energy_j'] * 1e3:.3f}"
            ops = f"{cost['macs'] / 1e6:.1f} M / {cost['acs'] / 1e6:.1f} M / {cost['membrane_updates'] / 1e6:.1f} M"
            ms = f"{cost['ms']:.0f}"
        else:
            e, ops, ms = "-", "-", "-"
        lines.append(f"| {name} | {rec:.3f} | {prec:.3f} | {wd} / {nf} | {e} | {ops} | {ms} |")
    text = "\n".join(lines)
    print(text)
    if a.out:
        open(a.out, "w").write(text + "\n")
    if a.json_out:
        json.dump([{"name": n_, "recall": r[0], "precision": r[1], "frames": r[2], "with_detection": r[3], "cost": c}
                   for n_, r, c in results], open(a.json_out, "w"), indent=1)


if __name__ == "__main__":
    main()
