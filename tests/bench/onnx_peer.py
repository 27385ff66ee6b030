"""onnxruntime running the same network as spiketrack's ANN: the per-frame graph of a fixture model
(backbone + head on a search crop; exported by models/reference/export_onnx.py, which checks its
outputs against the float64 reference), one thread, on the fixture's real search crop.
Prints one JSON row. Usage: python onnx_peer.py MODEL.onnx STAGES.safetensors SAMPLES WARMUP"""
import json
import statistics
import struct
import sys
import time

import numpy as np
import onnxruntime as ort


def read_tensor(path, name):
    # safetensors: u64 header length, JSON header, raw little-endian data
    with open(path, 'rb') as f:
        n = struct.unpack('<Q', f.read(8))[0]
        head = json.loads(f.read(n))
        base = 8 + n
        t = head[name]
        a, b = t['data_offsets']
        f.seek(base + a)
        dtype = {'U8': np.uint8, 'F32': np.float32}[t['dtype']]
        return np.frombuffer(f.read(b - a), dtype=dtype).reshape(t['shape'])


def main():
    model, stages, samples, warmup = sys.argv[1], sys.argv[2], int(sys.argv[3]), int(sys.argv[4])
    o = ort.SessionOptions()
    o.intra_op_num_threads = 1
    o.inter_op_num_threads = 1
    o.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    s = ort.InferenceSession(model, o, providers=['CPUExecutionProvider'])
    crop = read_tensor(stages, 'search_crop')  # HWC BGR u8, as pysot crops it
    x = np.ascontiguousarray(crop.transpose(2, 0, 1)[None].astype(np.float32))
    for _ in range(warmup):
        s.run(None, {'search': x})
    times = []
    for _ in range(samples):
        c = time.perf_counter()
        s.run(None, {'search': x})
        times.append((time.perf_counter() - c) * 1e3)
    med = statistics.median(times)
    print(json.dumps({"runtime": "native (onnxruntime %s, 1 thread)" % ort.__version__,
                      "model": "same network, ANN (backbone + head)", "mode": "ann", "template_ms": float('nan'),
                      "total_ms": med, "fps": 1e3 / med, "samples": len(times)}))


if __name__ == "__main__":
    main()
