"""The tracker benchmark in one run: `spiketrack bench` natively, under Node (node:wasi) and under
wasmtime (wasm32-wasip1, simd128), then the OpenCV peers (tests/bench/peers.py) on the same frames,
one thread each, and natively again with each further count of --threads (the kernels split across
a thread pool: the same boxes). Writes a markdown table with ratios to the native one-thread ANN and
to NanoTrack v2, and the synaptic ACs per second and the frame time per membrane update.

Usage: python3 tests/bench/run.py [--model M] [--fusion-model F] [--sequence DIR] [--frames 20]
       [--reps 3] [--timesteps 4,8] [--threads 1,2] [--out docs/benchmark.md] [--section fixtures]
       [--video FILE --size WxH --init x,y,w,h]
With --video the frames are the video's first ones resized to WxH (cv2.INTER_AREA, written as PNG
under target/bench/), started from --init: the edge box's camera resolution, e.g. 640x480.
The table replaces the --section NAME part of --out (between `<!-- bench:NAME -->` and
`<!-- /bench:NAME -->`; docs/benchmark.md has `default` and `fixtures`); a file without markers is
written whole.
The fusion model (default: the alex_fusion fixture, alex_tiny with the RGB-DVS fusion module) runs
natively and under Node, so the table shows what Algorithm 1 + fusion add per frame.
Peers run in a venv with opencv-contrib-python-headless (made here at target/venv-bench if absent).
"""
import argparse
import json
import os
import shlex
import subprocess
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def into_section(doc, table, name):
    """`doc` with the part between its `<!-- bench:NAME -->` and `<!-- /bench:NAME -->` lines
    replaced by `table`; `table` alone when `doc` has no bench markers at all (a scratch file)."""
    start, end = f"<!-- bench:{name} -->\n", f"<!-- /bench:{name} -->"
    if "<!-- bench:" not in doc:
        return table
    if start not in doc or end not in doc:
        sys.exit(f"run.py: the output has bench sections but none named {name!r} (--section)")
    head, rest = doc.split(start, 1)
    return head + start + table + rest[rest.index(end):]


def sh(cmd, **kw):
    return subprocess.run(cmd, check=True, cwd=ROOT, text=True, **kw)


def rows(cmd):
    out = sh(cmd, stdout=subprocess.PIPE).stdout
    return [json.loads(l) for l in out.splitlines() if l.startswith("{")]


def video_frames(video, size, n):
    """The first `n` frames of `video` resized to `size` (WxH) as PNGs in target/bench/NAME_WxH/img;
    returns that folder (an image sequence without ground truth)."""
    import cv2
    w, h = (int(v) for v in size.lower().split("x"))
    out = os.path.join(ROOT, "target", "bench", f"{os.path.splitext(os.path.basename(video))[0]}_{w}x{h}")
    img = os.path.join(out, "img")
    os.makedirs(img, exist_ok=True)
    cap = cv2.VideoCapture(video)
    k = 0
    while k < n:
        ok, f = cap.read()
        if not ok:
            break
        k += 1
        cv2.imwrite(os.path.join(img, f"{k:04d}.png"), cv2.resize(f, (w, h), interpolation=cv2.INTER_AREA))
    if k < 2:
        sys.exit(f"{video}: fewer than 2 frames")
    return out


def main():
    data = os.path.realpath(os.environ.get("SPIKETRACK_DATA", os.path.join(ROOT, "..", "shared", "data")))
    ap = argparse.ArgumentParser()
    ap.add_argument("--model", default=os.path.join(ROOT, "crate/spiketrack/tests/fixtures/alex_tiny/model.safetensors"))
    ap.add_argument("--fusion-model", default=os.path.join(ROOT, "crate/spiketrack/tests/fixtures/alex_fusion/model.safetensors"))
    ap.add_argument("--sequence", default=os.path.join(data, "sequences", "OTB_Man"))
    ap.add_argument("--weights", default=os.path.realpath(os.path.join(data, "..", "weights")))
    ap.add_argument("--frames", type=int, default=20)
    ap.add_argument("--warmup", type=int, default=5)
    ap.add_argument("--reps", type=int, default=3)
    ap.add_argument("--timesteps", default="4,8")
    ap.add_argument("--threads", default="1,2", help="native thread counts, comma-separated (the first is the baseline)")
    ap.add_argument("--schedule", default=None,
                    help="SNN schedules to measure, comma-separated: time_stepped, layerwise (default: the model's)")
    ap.add_argument("--out", default=os.path.join(ROOT, "docs", "benchmark.md"))
    ap.add_argument("--section", default="fixtures",
                    help="the part of --out the table replaces (its <!-- bench:NAME --> markers)")
    ap.add_argument("--video", help="benchmark on this video's frames instead of --sequence")
    ap.add_argument("--size", default="640x480", help="frame size for --video, WxH")
    ap.add_argument("--init", help="initial box x,y,w,h (required with --video)")
    a = ap.parse_args()
    init = []
    if a.video:
        if not a.init:
            ap.error("--video needs --init")
        a.sequence = video_frames(a.video, a.size, a.frames + a.warmup)
    if a.init:
        init = ["--init", a.init]
    env_flags = "source tests/wasm/env.sh && "
    sh(["bash", "-c", env_flags + "cargo build -q --release -p spiketrack-cli && cargo build -q --release --target wasm32-wasip1 -p spiketrack-cli"])
    args = ["bench", os.path.abspath(a.sequence), "--model", os.path.abspath(a.model), "--frames", str(a.frames),
            "--warmup", str(a.warmup), "--reps", str(a.reps), "--timesteps", a.timesteps, "--json"] + init \
        + (["--schedule", a.schedule] if a.schedule else [])
    wasm = "target/wasm32-wasip1/release/spiketrack.wasm"
    node_v = sh(["node", "--version"], stdout=subprocess.PIPE).stdout.strip()
    fargs = list(args)
    fargs[fargs.index("--model") + 1] = os.path.abspath(a.fusion_model) if a.fusion_model else ""
    native = ["target/release/spiketrack"]
    node = ["node", "--no-warnings", "--no-turbo-fast-api-calls", "--no-liftoff", "tests/wasi/run.mjs", wasm]
    # Each model with fusion right after its RGB twin in the same runtime, so the pair shares the
    # machine's state (this VM drifts by tens of percent over a run).
    counts = [int(n) for n in a.threads.split(",")]
    results = rows(native + ["--threads", str(counts[0])] + args + ["--runtime", "native"])
    if a.fusion_model:
        results += rows(native + ["--threads", str(counts[0])] + fargs + ["--runtime", "native"])
    for n in counts[1:]:
        results += rows(native + ["--threads", str(n)] + args + ["--runtime", "native"])
    results += rows(node + args + ["--runtime", f"wasm32-wasip1, Node {node_v}"])
    if a.fusion_model:
        results += rows(node + fargs + ["--runtime", f"wasm32-wasip1, Node {node_v}"])
    results += rows([sys.executable, "tests/wasi/run_wasmtime.py", wasm] + args + ["--runtime", "wasm32-wasip1, wasmtime (PyPI)"])
    py = os.path.join(ROOT, "target/venv-bench/bin/python")
    if not os.path.exists(py):
        sh([sys.executable, "-m", "venv", "target/venv-bench"])
        sh([py, "-m", "pip", "install", "--quiet", "opencv-contrib-python-headless==5.1.0.95"])
    if subprocess.run([py, "-c", "import onnxruntime"], cwd=ROOT).returncode != 0:
        sh([py, "-m", "pip", "install", "--quiet", "onnxruntime==1.32.0"])
    peers = rows([py, "tests/bench/peers.py", os.path.abspath(a.sequence), a.weights, str(a.frames), str(a.warmup), str(a.reps)]
                 + ([a.init] if a.init else []))
    # onnxruntime on the same network as our ANN: the benchmarked model's per-frame graph
    # (models/reference/export_onnx.py: tests/bench/default_search.onnx for the shipped model,
    # tests/bench/alex_tiny_search.onnx for the alex_tiny fixture) on its fixture's search crop
    if os.path.basename(a.model).startswith("default"):
        onnx, fx = "tests/bench/default_search.onnx", "crate/spiketrack/tests/fixtures/default_model/relu/stages.safetensors"
    else:
        onnx, fx = "tests/bench/alex_tiny_search.onnx", "crate/spiketrack/tests/fixtures/alex_tiny/stages.safetensors"
    peers += rows([py, "tests/bench/onnx_peer.py", os.path.join(ROOT, onnx), os.path.join(ROOT, fx),
                   str(a.frames * a.reps), str(a.warmup)])
    ann = next(r for r in results if r["runtime"] == "native" and r["mode"] == "ann")  # the first count's
    nano = next((p for p in peers if "NanoTrack" in p["model"]), None)
    lines = [
        (f"Video {os.path.basename(a.video)} resized to " if a.video else "Sequence ")
        + f"{os.path.basename(a.sequence)} ({results[0]['frame_size'][0]}x{results[0]['frame_size'][1]}), "
        + (f"from box {a.init}, " if a.init else "")
        + 
        f"{a.frames} frames x {a.reps} reps after {a.warmup} warm-up frames; medians per search frame; "
        f"threads as the column says (the peers and wasm: one).",
        "",
        "| runtime | threads | tracker | mode | template ms | crop ms | MFE ms | fusion ms | backbone ms | head ms | decode ms | frame ms | fps | x native ANN time | x NanoTrack time | MACs | ACs | membrane updates | energy µJ | energy / ANN | ACs / s | ns / update |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in results:
        nspu = r.get("ns_per_update")
        lines.append(
            f"| {r['runtime']} | {r.get('threads', 1)} | {r['model']} | {r['mode']} | {r['template_ms']:.2f} | {r['crop_ms']:.2f} | {r['motion_ms']:.2f} | {r['fusion_ms']:.2f} | {r['backbone_ms']:.2f} | "
            f"{r['head_ms']:.2f} | {r['decode_ms']:.2f} | {r['total_ms']:.2f} | {r['fps']:.1f} | {r['total_ms'] / ann['total_ms']:.2f} | "
            + (f"{r['total_ms'] / nano['total_ms']:.1f}" if nano else "-")
            + f" | {r['macs']} | {r['acs']} | {r.get('membrane_updates', 0)} | {r['energy_uj']:.1f} | {r['energy_uj'] / ann['energy_uj']:.2f} | "
            + (f"{r['acs_per_s']:.3g} | " if r.get("acs") else "- | ")
            + (f"{nspu:.2f} |" if nspu is not None and nspu == nspu else "- |"))
    for p in peers:
        tmpl = "-" if p["template_ms"] != p["template_ms"] else f"{p['template_ms']:.2f}"
        lines.append(f"| {p['runtime']} | 1 | {p['model']} | {p['mode']} | {tmpl} | - | - | - | - | - | - | {p['total_ms']:.2f} | {p['fps']:.1f} | "
                     f"{p['total_ms'] / ann['total_ms']:.2f} | " + (f"{p['total_ms'] / nano['total_ms']:.1f}" if nano else "-") + " | - | - | - | - | - | - | - |")
    md = "\n".join(lines) + "\n"
    old = open(a.out).read() if os.path.exists(a.out) else ""
    doc = into_section(old, md, a.section)
    with open(a.out, "w") as f:
        f.write(doc)
    print(md)
    print(f"written to {a.out}", file=sys.stderr)


if __name__ == "__main__":
    main()
