#!/usr/bin/env python3
"""Exports a fixture model's per-frame graph (backbone + neck + RPN head on a search crop, the
template's features baked in as constants) to ONNX, so onnxruntime can run the *same network* as
spiketrack's ANN in the benchmark, and checks onnxruntime's cls/loc against the fixture's float64
stages.

    python models/reference/export_onnx.py [--fixture alex_tiny] [--out tests/bench/alex_tiny_search.onnx]
    python models/reference/export_onnx.py --default models/default --out tests/bench/default_search.onnx

With --default BASE: the shipped model's network (backbone + head, ReLU/ReLU6 where it has QCFS: the same
convolutions and MACs; without the fusion, which runs before the crop reaches the network), the template
features of the default-model fixture's template crop baked in, checked against PyTorch on its search crop.

Needs torch and safetensors (export) and, for the check, onnxruntime (tests/bench's venv has it).
"""
import argparse
import json
import os
import sys

import numpy as np
import torch
from safetensors.torch import load_file

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)
import pysot_ref  # noqa: E402

REPO = os.path.dirname(os.path.dirname(HERE))
FIX = os.path.join(REPO, 'crate', 'spiketrack', 'tests', 'fixtures')


class Search(torch.nn.Module):
    def __init__(self, model, z):
        super().__init__()
        self.model = model
        with torch.no_grad():
            model.template(z)
        self.zf = [f.detach().clone() for f in model.zf]

    def forward(self, x):
        self.model.zf = self.zf
        out = self.model.track(x)
        return out['cls'], out['loc']


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument('--fixture', default='alex_tiny')
    ap.add_argument('--default', help='export a shipped model (BASE.json/.safetensors) instead of a fixture')
    ap.add_argument('--out', default=os.path.join(REPO, 'tests', 'bench', 'alex_tiny_search.onnx'))
    a = ap.parse_args()
    if a.default:
        return export_default(a)
    d = os.path.join(FIX, a.fixture)
    cfg = json.load(open(os.path.join(d, 'model.json')))
    model = pysot_ref.ModelBuilder(cfg['architecture']).eval()
    sd = {k: v for k, v in load_file(os.path.join(d, 'model.safetensors')).items() if not k.startswith('snn.')}
    missing, unexpected = model.load_state_dict(sd, strict=False)
    assert not unexpected and all(k.endswith('num_batches_tracked') for k in missing), (missing, unexpected)
    st = load_file(os.path.join(d, 'stages.safetensors'))
    z = pysot_ref.to_tensor(st['template_crop'].numpy())
    x = pysot_ref.to_tensor(st['search_crop'].numpy())
    m = Search(model, z).eval()
    torch.onnx.export(m, (x,), a.out, input_names=['search'], output_names=['cls', 'loc'], opset_version=17,
                      dynamo=False)
    print('wrote', a.out, os.path.getsize(a.out), 'bytes')
    try:
        import onnxruntime as ort
    except ImportError:
        print('onnxruntime not installed: skipped the check')
        return
    s = ort.InferenceSession(a.out, providers=['CPUExecutionProvider'])
    cls, loc = s.run(None, {'search': x.numpy()})
    for name, got in (('cls', cls[0]), ('loc', loc[0])):
        want = st[name].numpy()
        e = np.abs(got - want).max() / np.abs(want).max()
        print(f'onnxruntime {name}: relative error {e:.2e} vs the float64 reference')
        assert e < 1e-4, name


def export_default(a):
    sys.path.insert(0, os.path.join(REPO, 'models', 'train'))
    import make_default_fixture
    model, _ = make_default_fixture.load(a.default, qcfs=False)
    st = load_file(os.path.join(FIX, 'default_model', 'relu', 'stages.safetensors'))
    z = pysot_ref.to_tensor(st['template_crop'].numpy())
    x = pysot_ref.to_tensor(st['search_crop'].numpy())
    m = Search(model, z).eval()
    with torch.no_grad():
        want = m(x)
    torch.onnx.export(m, (x,), a.out, input_names=['search'], output_names=['cls', 'loc'], opset_version=17,
                      dynamo=False)
    print('wrote', a.out, os.path.getsize(a.out), 'bytes')
    import onnxruntime as ort
    s = ort.InferenceSession(a.out, providers=['CPUExecutionProvider'])
    got = s.run(None, {'search': x.numpy()})
    for name, g, w in zip(('cls', 'loc'), got, want):
        e = np.abs(g - w.numpy()).max() / np.abs(w.numpy()).max()
        print(f'onnxruntime {name}: relative error {e:.2e} vs PyTorch')
        assert e < 1e-4, name


if __name__ == '__main__':
    main()
