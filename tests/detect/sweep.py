"""The detector's SNN settings sweep on the tuning split (models/detector/sweep_train_extra.csv).

Tuning split: `quality.py`'s TUNE, train_extra person sequences from source repositories that none of
the 18 calibration frames (the model JSON's `calibration.frames`) come from; every `--every`-th
frame from frame 0. The script checks that no tuning frame is a calibration frame. Thresholds at
another percentile are written by the CLI itself on the same 18 calibration frames:

    spiketrack detect FRAMES --calibrate OUT.safetensors --percentile P

Each `--run` is one configuration, `key=value` pairs separated by spaces (defaults: the shipped
JSON's): `T=16 schedule=time_stepped neuron=memory linear_dw=composed pct=99.9 v_init=0.5
readout_from=0 recal=0 score=0.65` (`score`: the detection threshold, a diagnostic, not an SNN
setting), or `ann` for the ANN; `recal=1` recalibrates even at the shipped percentile
(the shipped thresholds are used otherwise). Each run appends one CSV row (recall, precision, energy, op
counts, ms per frame), so an interrupted sweep keeps what it measured:

    python3 tests/detect/sweep.py --bin target/release/spiketrack --csv models/detector/sweep_train_extra.csv \\
        --run ann --run "T=16 neuron=if linear_dw=composed" ...

`models/detector/sweep.sh` lists the runs of the committed CSV, in their order.
"""
import argparse
import csv
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)
import quality as q  # noqa: E402

FIELDS = ["split", "frames", "sequences", "mode", "T", "schedule", "neuron", "linear_dw", "percentile",
          "v_init", "readout_from", "score_threshold", "recall", "precision", "with_detection", "energy_mj", "macs_m", "acs_m",
          "membrane_updates_m", "spikes_m", "ms_per_frame", "wall_s"]


def parse_run(text, cfg):
    snn = cfg["snn"]
    r = {"T": snn["timesteps"], "schedule": snn.get("schedule", "time_stepped"), "neuron": snn.get("neuron", "if"),
         "linear_dw": cfg.get("linear_dw", "composed"), "pct": snn["normalisation"].get("p", 100.0),
         "v_init": snn.get("v_init", 0.5), "readout_from": snn.get("readout_from", 0), "mode": "snn", "recal": 0,
         "score": cfg["score_threshold"]}
    for tok in text.split():
        if tok == "ann":
            r["mode"] = "ann"
            continue
        k, v = tok.split("=", 1)
        if k not in r:
            raise SystemExit(f"--run {text!r}: unknown key {k}")
        r[k] = type(r[k])(v) if not isinstance(r[k], float) else float(v)
    return r


def calibrate(bin_, model, data, cfg, pct, tmp):
    """Thresholds at percentile `pct` on the JSON's calibration frames, written by the CLI."""
    out = os.path.join(tmp, f"cal_{pct:g}")
    if os.path.isdir(out):
        return os.path.join(out, "model.safetensors")
    folder = os.path.join(tmp, f"calframes_{pct:g}")
    os.makedirs(folder)
    for f in cfg["calibration"]["frames"]:
        src = os.path.join(data, f)
        os.symlink(os.path.abspath(src), os.path.join(folder, f.replace("/", "__")))
    os.makedirs(out)
    w = os.path.join(out, "model.safetensors")
    subprocess.run([bin_, "detect", folder, "--model", model, "--calibrate", w, "--percentile", f"{pct:g}"],
                   check=True)
    return w


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--bin", default=os.path.join(q.ROOT, "target", "release", "spiketrack"))
    ap.add_argument("--model", default=os.path.join(q.ROOT, "models", "detector", "fastestdet.json"))
    ap.add_argument("--data", default=os.environ.get("SPIKETRACK_DATA", os.path.join(q.ROOT, "..", "shared", "data")))
    ap.add_argument("--split", default="tune", choices=sorted(q.SPLITS))
    ap.add_argument("--every", type=int, default=10)
    ap.add_argument("--csv", required=True)
    ap.add_argument("--run", action="append", default=[])
    ap.add_argument("--keep", default=None, help="keep calibrated weights in this folder (reused)")
    a = ap.parse_args()
    cfg0 = json.load(open(a.model))
    items = q.frames(a.data, a.split, q.SPLITS[a.split], a.every, 0)
    cal = {os.path.normpath(os.path.join(a.data, f)) for f in cfg0["calibration"]["frames"]}
    overlap = [p for _, p, _ in items if os.path.normpath(p) in cal]
    if overlap:
        raise SystemExit(f"tuning frames that are calibration frames: {overlap}")
    gts = {k: g for k, _, g in items}
    nseq = len(set(k.split("__")[0] for k in gts))
    print(f"{a.split}: {len(items)} frames of {nseq} sequences, every {a.every}th", flush=True)
    tmp = tempfile.mkdtemp(prefix="detect_sweep_")
    caldir = a.keep or tmp
    os.makedirs(caldir, exist_ok=True)
    new = not os.path.exists(a.csv)
    try:
        folder = os.path.join(tmp, "frames")
        os.makedirs(folder)
        for key, path, _ in items:
            os.symlink(os.path.abspath(path), os.path.join(folder, key))
        shipped_w = os.path.splitext(a.model)[0] + ".safetensors"
        shipped_p = cfg0["snn"]["normalisation"].get("p", 100.0)
        for text in a.run:
            r = parse_run(text, cfg0)
            cfg = json.loads(json.dumps(cfg0))
            cfg["snn"].update(neuron=r["neuron"], v_init=r["v_init"], readout_from=r["readout_from"],
                              timesteps=r["T"], schedule=r["schedule"])
            cfg["snn"]["normalisation"] = {"method": "percentile", "p": r["pct"], "channel_wise": True}
            cfg["linear_dw"] = r["linear_dw"]
            cfg["score_threshold"] = r["score"]
            d = tempfile.mkdtemp(dir=tmp)
            model = os.path.join(d, "model.json")
            json.dump(cfg, open(model, "w"))
            w = shipped_w if r["pct"] == shipped_p and not r["recal"] else calibrate(a.bin, a.model, a.data, cfg0, r["pct"], caldir)
            os.symlink(os.path.abspath(w), os.path.join(d, "model.safetensors"))
            t0 = time.time()
            if r["mode"] == "ann":
                rows, cost = q.run_cli(a.bin, folder, model, "ann")
            else:
                rows, cost = q.run_cli(a.bin, folder, model, "snn", r["T"], r["schedule"])
            rec, prec, n, wd = q.score(rows, gts)
            ann = r["mode"] == "ann"
            row = {"split": a.split, "frames": n, "sequences": nseq, "mode": r["mode"],
                   "T": "" if ann else r["T"], "schedule": "" if ann else r["schedule"],
                   "neuron": "" if ann else r["neuron"], "linear_dw": "" if ann else r["linear_dw"],
                   "percentile": "" if ann else (f"{r['pct']:g}" + (" (recalibrated)" if r["recal"] or r["pct"] != shipped_p else " (shipped)")), "v_init": "" if ann else r["v_init"],
                   "readout_from": "" if ann else r["readout_from"], "score_threshold": r["score"],
                   "recall": f"{rec:.4f}", "precision": f"{prec:.4f}", "with_detection": wd,
                   "energy_mj": f"{cost['energy_j'] * 1e3:.4f}", "macs_m": f"{cost['macs'] / 1e6:.2f}",
                   "acs_m": f"{cost['acs'] / 1e6:.2f}", "membrane_updates_m": f"{cost['membrane_updates'] / 1e6:.2f}",
                   "spikes_m": f"{cost['spikes'] / 1e6:.3f}", "ms_per_frame": f"{cost['ms']:.0f}",
                   "wall_s": f"{time.time() - t0:.0f}"}
            with open(a.csv, "a", newline="") as f:
                wr = csv.DictWriter(f, FIELDS)
                if new:
                    wr.writeheader()
                    new = False
                wr.writerow(row)
            print(" ".join(f"{k}={row[k]}" for k in FIELDS[3:]), flush=True)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
