"""Scores `spiketrack listen` on the set tests/audio/generate.py wrote, beside pyroomacoustics' own
SRP-PHAT and NormMUSIC on the same recordings, and writes a markdown report.

For each speech recording: our listener runs on the whole file (the CLI with --json --wakes-only);
a wake whose event overlaps the utterance (its ground-truth interval at the array, widened by 0.2 s
before and 0.5 s after) counts as the utterance waking; the azimuth error is that of the first such
wake; the latency is the `decided_s` of the wake that closes the utterance (the first overlapping
wake whose event ends no earlier than 0.3 s before the end of speech) minus the end of speech;
wakes per utterance counts the wakes overlapping it (the goal: exactly one). With a directional
noise (generate.py's dir-* kinds) a first wake within 15 degrees of the noise source counts as
"at the noise".
pyroomacoustics' SRP and NormMUSIC (`pra.doa.algorithms`, 1-degree grid, 300-3500 Hz, nfft 512)
get the STFT frames of the ground-truth utterance interval: they are told when the speech is, we
are not. Linear arrays (stereo) are scored on the half-plane they can hear: the true azimuth is
mirrored into [0, 180]. Noise-only recordings give false wakes per minute; wakes outside the
utterances of speech recordings are counted as false too.

  python tests/audio/report.py --data target/audio-eval --bin target/release/spiketrack --out docs/audio_eval.md
"""
import argparse
import json
import os
import subprocess
import sys
import time

import numpy as np
import scipy.io.wavfile as wavfile

sys.path.insert(0, os.path.dirname(__file__))
from generate import arrays, peer_doa  # noqa: E402


def listen(cmd, path, array, extra=()):
    t = time.perf_counter()
    p = subprocess.run(cmd + ["listen", path, "--array", array, "--json", "--wakes-only", *extra],
                       capture_output=True, text=True)
    dt = time.perf_counter() - t
    if p.returncode != 0:
        raise SystemExit(f"listen failed on {path}: {p.stderr}")
    return [json.loads(l) for l in p.stdout.splitlines() if l.startswith("{")], dt


def fold(az, linear):
    """The azimuth a linear array on the x axis reports for a source at `az`: its mirror in [0, 180]."""
    return abs(az) if linear else az


def err(a, b):
    return abs((a - b + 180) % 360 - 180)


NOISES = ["white", "babble", "fan", "dir-band", "dir-tones", "dir-babble"]


def pct(v, q):
    return float(np.percentile(v, q)) if len(v) else float("nan")


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", default="target/audio-eval")
    ap.add_argument("--bin", default="target/release/spiketrack", help="the CLI (a path, or a command line)")
    ap.add_argument("--out", default=None, help="write the markdown report here")
    ap.add_argument("--json-out", default=None)
    ap.add_argument("--no-peers", action="store_true")
    ap.add_argument("--config", default=None, help="listener settings JSON passed to `listen --config`")
    args = ap.parse_args()
    cmd = args.bin.split()
    extra = ["--config", args.config] if args.config else []
    meta = json.load(open(os.path.join(args.data, "meta.json")))
    geo = arrays()
    rows, false_wakes, cpu = [], [], [0.0, 0.0]
    for c in meta["cases"]:
        path = os.path.join(args.data, c["file"])
        wakes, dt = listen(cmd, path, c["array"], extra)
        cpu[0] += dt
        cpu[1] += c["seconds"]
        linear = c["array"] == "stereo"
        truth = fold(c["azimuth_deg"], linear)
        s0, s1 = c["speech_s"]
        hit = [w for w in wakes if w["end_s"] >= s0 - 0.2 and w["start_s"] <= s1 + 0.5]
        false_wakes.append(("speech", c["array"], c["noise"], len(wakes) - len(hit), c["seconds"] - (s1 - s0)))
        closing = [w for w in hit if w["end_s"] >= s1 - 0.3]
        r = {"id": c["id"], "array": c["array"], "rt60": c["rt60"], "snr_db": c["snr_db"], "noise": c["noise"],
             "dir_snr_db": c.get("dir_snr_db"), "woke": bool(hit), "wakes": len(hit),
             "at_noise": bool(hit) and c.get("noise_azimuth_deg") is not None
             and err(hit[0]["azimuth_deg"], fold(c["noise_azimuth_deg"], linear)) <= 15,
             "error": err(hit[0]["azimuth_deg"], truth) if hit else None,
             "latency": closing[0]["decided_s"] - s1 if closing else None}
        if not args.no_peers:
            fs, x = wavfile.read(path)
            x = x.T.astype(np.float64) / 32768.0
            iv = (int(s0 * fs), int(s1 * fs))
            for algo in ["SRP", "NormMUSIC"]:
                r[algo] = err(fold(peer_doa(algo, x, fs, geo[c["array"]], iv), linear), truth)
        rows.append(r)
    for n in meta["noise_only"]:
        wakes, dt = listen(cmd, os.path.join(args.data, n["file"]), n["array"], extra)
        cpu[0] += dt
        cpu[1] += n["seconds"]
        false_wakes.append(("noise", n["array"], n["noise"], len(wakes), n["seconds"]))
    if args.json_out:
        json.dump({"rows": rows, "false_wakes": false_wakes}, open(args.json_out, "w"), indent=1)

    out = []
    p = out.append
    shown = f" --bin {args.bin}" if args.bin != "target/release/spiketrack" else ""
    shown += f" --out {args.out}" if args.out else ""
    p(f"Generated by `python tests/audio/report.py --data {args.data}{shown}` on the set of `{meta['generator']}` "
      f"(args {json.dumps(meta.get('args', {}))}, pyroomacoustics {meta['pyroomacoustics']}).")
    p("")
    p(f"Our listener: `{args.bin} listen FILE --array A --json --wakes-only`, {cpu[1]:.0f} s of audio in "
      f"{cpu[0]:.1f} s wall ({100 * cpu[0] / cpu[1]:.2f} % of real time, process start-up included).")
    p("")
    p("Azimuth error in degrees (median / 90th percentile; ours over the utterances that woke); wake: share of "
      "utterances with a wake overlapping them; latency: end of speech to the closing wake, ms (median / 90th).")
    p("")
    hdr = ("| array | RT60 s | SNR dB | noise | noise below speech dB | n | wakes / utt. | one wake % | wake % | "
           "first wake err med / p90 / <= 15 deg % | at the noise | latency ms med / p90 |")
    sep = "|---|---|---|---|---|---|---|---|---|---|---|---|"
    if not args.no_peers:
        hdr += " pra SRP-PHAT med / p90 / <= 15 % | pra NormMUSIC med / p90 / <= 15 % |"
        sep += "---|---|"
    p(hdr)
    p(sep)

    def line(sel, label):
        e = [r["error"] for r in sel if r["error"] is not None]
        lat = [1000 * r["latency"] for r in sel if r["latency"] is not None]
        within = 100 * np.mean([r["error"] is not None and r["error"] <= 15 for r in sel])
        s = (f"| {label} | {len(sel)} | {np.mean([r['wakes'] for r in sel]):.2f} | "
             f"{100 * np.mean([r['wakes'] == 1 for r in sel]):.0f} | {100 * np.mean([r['woke'] for r in sel]):.0f} | "
             f"{pct(e, 50):.1f} / {pct(e, 90):.1f} / {within:.0f} | {sum(r.get('at_noise', False) for r in sel)} | "
             f"{pct(lat, 50):.0f} / {pct(lat, 90):.0f} |")
        if not args.no_peers:
            for algo in ["SRP", "NormMUSIC"]:
                v = [r[algo] for r in sel]
                s += f" {pct(v, 50):.1f} / {pct(v, 90):.1f} / {100 * np.mean([x <= 15 for x in v]):.0f} |"
        return s

    for a in sorted({r["array"] for r in rows}, key=["respeaker4", "respeaker6", "stereo"].index):
        for rt in sorted({r["rt60"] for r in rows}):
            for snr in sorted({r["snr_db"] for r in rows}):
                sel = [r for r in rows if (r["array"], r["rt60"], r["snr_db"]) == (a, rt, snr)]
                for nz in NOISES:
                    for d in sorted({r["dir_snr_db"] for r in sel if r["noise"] == nz}, key=lambda v: v or 0):
                        s2 = [r for r in sel if r["noise"] == nz and r["dir_snr_db"] == d]
                        if s2:
                            p(line(s2, f"{a} | {rt:.1f} | {snr:g} | {nz} | {'-' if d is None else f'{d:g}'}"))
                if len({r["noise"] for r in sel}) > 1:
                    p(line(sel, f"{a} | {rt:.1f} | {snr:g} | **all** | "))
    for group, label in [("dir-", "directional (all)"), ("", "all")]:
        sel = [r for r in rows if r["noise"].startswith(group)]
        if sel and len({r["noise"] for r in rows}) > 1:
            p(line(sel, f"**{label}** | | | | "))
    p("")
    p("False wakes (wakes on noise alone, and wakes outside the utterance in the speech recordings):")
    p("")
    p("| array | noise | noise-only minutes | false wakes | per min | per 10 min | + outside utterances (minutes of noise) |")
    p("|---|---|---|---|---|---|---|")
    for a in sorted({f[1] for f in false_wakes}, key=["respeaker4", "respeaker6", "stereo"].index):
        for nz in NOISES:
            if not any(x[1] == a and x[2] == nz for x in false_wakes):
                continue
            f = [x for x in false_wakes if x[1] == a and x[2] == nz and x[0] == "noise"]
            g = [x for x in false_wakes if x[1] == a and x[2] == nz and x[0] == "speech"]
            mins = sum(x[4] for x in f) / 60
            n = sum(x[3] for x in f)
            gm = sum(x[4] for x in g) / 60
            gn = sum(x[3] for x in g)
            per = n / mins if mins else float("nan")
            p(f"| {a} | {nz} | {mins:.1f} | {n} | {per:.3f} | {10 * per:.2f} | {gn} ({gm:.1f}) |")
    text = "\n".join(out) + "\n"
    print(text)
    if args.out:
        os.makedirs(os.path.dirname(args.out) or ".", exist_ok=True)
        open(args.out, "w").write(text)


if __name__ == "__main__":
    main()
