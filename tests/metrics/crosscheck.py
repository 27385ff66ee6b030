"""Cross-check of `spiketrack eval` against PyPI got10k 0.1.3 (OTB) and vot-toolkit 0.9.0 (VOT).

The same trajectories are scored by our CLI (which reads them as existing result files) and by the two
toolkits' own functions, and every number must agree to 1e-6:
* OTB: per-sequence success curve (21 thresholds), precision curve (0..50 px), AUC, precision@20,
  and their means over sequences (got10k `ExperimentOTB._calc_metrics` / `_calc_curves`, built with
  `__new__` so nothing is downloaded);
* VOT: per-sequence accuracy (burn-in 10) and failures, length-weighted mean accuracy, the EAO curve
  and EAO over [100, 356] (`vot.analysis.supervised`: `compute_accuracy`, `count_failures`,
  `locate_failures_inits`, `compute_eao_curve`, fragments cut as `EAOCurve` does).

Trajectories: (1) noisy, drifting copies of the ground truth of every sequence (seeded), written as
OTB files and as VOT supervised runs (the protocol is simulated here with vot-toolkit's own overlap,
so failures and resets are those the toolkit would produce); (2) real runs of our tracker: the CLI
runs `eval` with the given model on a few short sequences, and its result files are scored again.

Usage: python tests/metrics/crosscheck.py --bin target/release/spiketrack --data ../shared/data/sequences
       [--runner "node --no-warnings --no-turbo-fast-api-calls tests/wasi/run.mjs"] [--model M]
Needs got10k, six and vot-toolkit (own venv on Python 3.11: pin attributee==0.1.9); see .ci/run.
"""
import argparse
import json
import math
import os
import re
import shlex
import subprocess
import sys
import tempfile

import numpy as np
from PIL import Image

from got10k.experiments.otb import ExperimentOTB
from vot.analysis.supervised import compute_accuracy, compute_eao_curve, count_failures, locate_failures_inits
from vot.region import Special
from vot.region.raster import calculate_overlap, calculate_overlaps
from vot.region.shapes import Polygon, Rectangle

TOL = 1e-6


def parse_gt(path):
    rows = []
    with open(path) as f:
        for line in f:
            line = line.strip()
            if line:
                rows.append([float(t) for t in re.split(r"[,\t ;]+", line) if t])
    return rows


def axis_aligned(v):
    """pysot's get_axis_aligned_bbox, as [x, y, w, h] with a top-left corner."""
    if len(v) == 4:
        return list(v)
    xs, ys = v[0::2], v[1::2]
    cx, cy = np.mean(xs), np.mean(ys)
    x1, x2, y1, y2 = min(xs), max(xs), min(ys), max(ys)
    a1 = np.linalg.norm(np.array(v[0:2]) - np.array(v[2:4])) * np.linalg.norm(np.array(v[2:4]) - np.array(v[4:6]))
    a2 = (x2 - x1) * (y2 - y1)
    s = np.sqrt(a1 / a2)
    w, h = s * (x2 - x1) + 1, s * (y2 - y1) + 1
    return [cx - (w - 1) / 2, cy - (h - 1) / 2, w, h]


def to_region(v):
    if len(v) == 4:
        return Rectangle(*v)
    return Polygon([(v[i], v[i + 1]) for i in range(0, len(v), 2)])


def sequences(data):
    out = []
    for name in sorted(os.listdir(data)):
        d = os.path.join(data, name)
        if os.path.isdir(os.path.join(d, "img")):
            gt = next(p for p in (os.path.join(d, "groundtruth_rect.txt"), os.path.join(d, "groundtruth.txt")) if os.path.isfile(p))
            frames = sorted(os.listdir(os.path.join(d, "img")))
            first = os.path.join(d, "img", frames[0])
        elif os.path.isfile(os.path.join(d, "groundtruth.txt")):
            gt = os.path.join(d, "groundtruth.txt")
            first = os.path.join(d, sorted(f for f in os.listdir(d) if f.endswith(".jpg"))[0])
        else:
            continue
        with Image.open(first) as im:
            size = im.size
        out.append({"name": name, "gt": parse_gt(gt), "size": size})
    return out


def noisy_otb(seq, rng):
    """Ground truth with growing jitter and a few jumps away (so every threshold is exercised)."""
    rows = []
    for t, v in enumerate(seq["gt"]):
        x, y, w, h = axis_aligned(v)
        if t == 0:
            rows.append([x, y, w, h])
            continue
        s = 0.02 + 0.3 * rng.random()
        jump = 4.0 if rng.random() < 0.05 else 0.0
        rows.append([x + rng.normal(0, s + jump) * w, y + rng.normal(0, s + jump) * h,
                     w * math.exp(rng.normal(0, s)), h * math.exp(rng.normal(0, s))])
    return rows


def noisy_vot(seq, rng):
    """A supervised run of a drifting tracker, failures judged by vot-toolkit's bounded overlap."""
    gt = seq["gt"]
    n = len(gt)
    out = [None] * n
    frame = 0
    while frame < n:
        out[frame] = "1"
        x, y, w, h = axis_aligned(gt[frame])
        drift = np.zeros(2)
        frame += 1
        while frame < n:
            gx, gy, gw, gh = axis_aligned(gt[frame])
            drift += rng.normal(0, 0.08, 2) * (1.0 if rng.random() < 0.9 else 6.0)
            box = [gx + drift[0] * gw, gy + drift[1] * gh, gw * math.exp(rng.normal(0, 0.1)), gh * math.exp(rng.normal(0, 0.1))]
            if calculate_overlap(Rectangle(*box), to_region(gt[frame]), seq["size"]) <= 0:
                out[frame] = "2"
                frame += 5
                break
            out[frame] = ",".join(repr(float(b)) for b in box)
            frame += 1
    return [o if o is not None else "0" for o in out]


def parse_vot_line(s):
    v = [float(t) for t in s.split(",")]
    return Special(int(v[0])) if len(v) == 1 else to_region(v)


def run_eval(cmd, data, protocol, trackers, report):
    args = cmd + ["eval", data, "--protocol", protocol, "--report", report]
    for t in trackers:
        args += ["--tracker", t]
    subprocess.run(args, check=True, stdout=subprocess.DEVNULL)
    with open(os.path.join(report, protocol, "summary.json")) as f:
        return json.load(f)


def close(a, b, what, errors):
    a, b = np.asarray(a, float), np.asarray(b, float)
    if a.shape != b.shape or not np.allclose(a, b, atol=TOL, rtol=0, equal_nan=True):
        diff = np.max(np.abs(a - b)) if a.shape == b.shape else f"shapes {a.shape} vs {b.shape}"
        errors.append(f"{what}: ours {a.ravel()[:6]} vs reference {b.ravel()[:6]} (max diff {diff})")
    return 1


def check_otb(summary, seqs, result_dirs, errors):
    exp = ExperimentOTB.__new__(ExperimentOTB)
    exp.nbins_iou, exp.nbins_ce = 21, 51
    checked = 0
    for tr in summary:
        d = result_dirs[tr["name"]]
        curves = []
        for s, seq in zip(tr["sequences"], seqs):
            assert s["sequence"] == seq["name"]
            boxes = np.loadtxt(os.path.join(d, seq["name"] + ".txt"), delimiter=",", ndmin=2)
            anno = np.array([axis_aligned(v) for v in seq["gt"]])
            ious, ces = exp._calc_metrics(boxes, anno)
            succ, prec = exp._calc_curves(ious, ces)
            curves.append((succ, prec))
            o = s["otb"]
            checked += close(o["success"], succ, f"{tr['name']}/{seq['name']} success", errors)
            checked += close(o["precision"], prec, f"{tr['name']}/{seq['name']} precision", errors)
            checked += close(o["auc"], np.mean(succ), f"{tr['name']}/{seq['name']} AUC", errors)
            checked += close(o["precision_20"], prec[20], f"{tr['name']}/{seq['name']} P@20", errors)
        succ = np.mean([c[0] for c in curves], axis=0)
        prec = np.mean([c[1] for c in curves], axis=0)
        m = tr["otb_mean"]
        checked += close(m["success"], succ, f"{tr['name']} mean success", errors)
        checked += close(m["precision"], prec, f"{tr['name']} mean precision", errors)
        checked += close(m["auc"], np.mean(succ), f"{tr['name']} mean AUC", errors)
    return checked


class Seq:
    """The two things vot-toolkit's analysis functions ask of a sequence."""

    def __init__(self, seq):
        self._gt = [to_region(v) for v in seq["gt"]]
        self.size = seq["size"]

    def groundtruth(self):
        return self._gt

    def __len__(self):
        return len(self._gt)


def check_vot(summary, seqs, result_dirs, errors):
    checked = 0
    for tr in summary:
        d = result_dirs[tr["name"]]
        overlaps_all, success_all, acc_w, fail_w, w_total = [], [], 0.0, 0.0, 0
        for s, seq in zip(tr["sequences"], seqs):
            with open(os.path.join(d, "baseline", seq["name"], seq["name"] + "_001.txt")) as f:
                traj = [parse_vot_line(l.strip()) for l in f if l.strip()]
            sq = Seq(seq)
            acc, _ = compute_accuracy(traj, sq, burnin=10, ignore_unknown=True, bounded=True)
            fails, _ = count_failures(traj)
            checked += close(s["vot"]["accuracy"], acc, f"{tr['name']}/{seq['name']} accuracy", errors)
            checked += close(s["vot"]["failures"], fails, f"{tr['name']}/{seq['name']} failures", errors)
            acc_w += acc * len(sq)
            fail_w += fails * len(sq)
            w_total += len(sq)
            overlaps = calculate_overlaps(traj, sq.groundtruth(), sq.size)
            fail_idx, init_idx = locate_failures_inits(traj)
            if fail_idx:
                for i in range(len(fail_idx)):
                    overlaps_all.append(overlaps[init_idx[i]:fail_idx[i]])
                    success_all.append(False)
                if len(init_idx) > len(fail_idx):
                    overlaps_all.append(overlaps[init_idx[-1]:])
                    success_all.append(True)
            else:
                overlaps_all.append(overlaps)
                success_all.append(True)
        checked += close(tr["vot_mean"]["accuracy"], acc_w / w_total, f"{tr['name']} mean accuracy", errors)
        curve = compute_eao_curve(overlaps_all, [1] * len(overlaps_all), success_all)
        checked += close(tr["eao_curve"], curve, f"{tr['name']} EAO curve", errors)
        ref = float(np.mean(curve[100:357])) if len(curve) > 100 else float("nan")
        checked += close(tr["eao"] if tr["eao"] is not None else float("nan"), ref, f"{tr['name']} EAO", errors)
    return checked


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--bin", required=True, help="the spiketrack binary (or .wasm with --runner)")
    ap.add_argument("--runner", default="", help="command that runs --bin (for WASI)")
    ap.add_argument("--data", required=True, help="folder of sequences")
    ap.add_argument("--model", help="model for the real-tracker trajectories (skipped without)")
    ap.add_argument("--ours", default="OTB_Dudek,VOT2015_ball1,otb_Crossing", help="sequences our tracker runs on")
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args()
    cmd = shlex.split(a.runner) + [os.path.abspath(a.bin)]
    data = os.path.abspath(a.data)
    rng = np.random.default_rng(a.seed)
    seqs = sequences(data)
    errors, checked = [], 0
    with tempfile.TemporaryDirectory() as tmp:
        otb_dir = os.path.join(tmp, "noisy_otb")
        vot_dir = os.path.join(tmp, "noisy_vot")
        for seq in seqs:
            os.makedirs(otb_dir, exist_ok=True)
            with open(os.path.join(otb_dir, seq["name"] + ".txt"), "w") as f:
                f.writelines(",".join(repr(float(v)) for v in r) + "\n" for r in noisy_otb(seq, rng))
            d = os.path.join(vot_dir, "baseline", seq["name"])
            os.makedirs(d, exist_ok=True)
            with open(os.path.join(d, seq["name"] + "_001.txt"), "w") as f:
                f.writelines(l + "\n" for l in noisy_vot(seq, rng))
        report = os.path.join(tmp, "report")
        s = run_eval(cmd, data, "otb", [f"noisy={otb_dir}"], report)
        checked += check_otb(s, seqs, {"noisy": otb_dir}, errors)
        s = run_eval(cmd, data, "vot", [f"noisy={vot_dir}"], report)
        checked += check_vot(s, seqs, {"noisy": vot_dir}, errors)
        if a.model:
            sub = os.path.join(tmp, "subset")
            os.makedirs(sub)
            names = a.ours.split(",")
            for n in names:
                os.symlink(os.path.join(data, n), os.path.join(sub, n))
            subseqs = [q for q in seqs if q["name"] in names]
            for proto, check in (("otb", check_otb), ("vot", check_vot)):
                rep = os.path.join(tmp, "ours")
                args = cmd + ["eval", sub, "--protocol", proto, "--report", rep, "--model", os.path.abspath(a.model), "--mode", "ann"]
                subprocess.run(args, check=True, stdout=subprocess.DEVNULL)
                with open(os.path.join(rep, proto, "summary.json")) as f:
                    s = json.load(f)
                checked += check(s, subseqs, {"spiketrack": os.path.join(rep, proto, "spiketrack")}, errors)
    print(f"{checked} comparisons (curves and scalars) with got10k / vot-toolkit over {len(seqs)} sequences, tolerance {TOL}")
    if errors:
        print("\n".join(errors[:40]))
        print(f"{len(errors)} disagreements")
        sys.exit(1)
    print("all agree")


if __name__ == "__main__":
    main()
