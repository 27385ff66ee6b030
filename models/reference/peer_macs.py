#!/usr/bin/env python3
"""Dense MACs of one tracking step (the search pass; the template pass runs once) of pysot's SiamRPN
models, counted on their PyTorch twins (pysot_ref.ModelBuilder, random weights: the count depends on
shapes only), and the energy of that step at 4.6 pJ per MAC, the ANN side of the paper's comparison.

    python models/reference/peer_macs.py [models/presets/siamrpn_alex_dwxcorr.json ...]

Counted: every convolution, the depthwise cross-correlations included (output elements x input
channels per group x k x k). BN, ReLU and additions are not counted.
"""
import json
import os
import sys

import torch
import torch.nn.functional as F

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)
import pysot_ref  # noqa: E402

ROOT = os.path.dirname(os.path.dirname(HERE))
DEFAULT = ['siamrpn_alex_dwxcorr', 'siamrpn_mobilev2_l234_dwxcorr', 'siamrpn_r50_l234_dwxcorr']


def search_macs(cfg):
    model = pysot_ref.ModelBuilder(cfg['architecture']).eval()
    t = cfg['tracker']
    total = 0
    conv2d = F.conv2d

    def counted(x, w, *args, **kw):
        # nn.Conv2d and pysot_ref.xcorr_depthwise (the template as a grouped kernel) both call F.conv2d;
        # weight [out, in / groups, k, k]: each output element takes in / groups x k x k MACs
        nonlocal total
        out = conv2d(x, w, *args, **kw)
        total += out.numel() * w.shape[1] * w.shape[2] * w.shape[3]
        return out
    with torch.no_grad():
        model.template(torch.zeros(1, 3, t['exemplar_size'], t['exemplar_size']))
        F.conv2d = counted
        try:
            model.track(torch.zeros(1, 3, t['instance_size'], t['instance_size']))
        finally:
            F.conv2d = conv2d
    return total


def main():
    names = sys.argv[1:] or [os.path.join(ROOT, 'models', 'presets', n + '.json') for n in DEFAULT]
    print('| model | search crop | MACs per frame | energy at 4.6 pJ/MAC |')
    print('|---|---|---|---|')
    for path in names:
        cfg = json.load(open(path))
        m = search_macs(cfg)
        print(f"| {cfg['name']} | {cfg['tracker']['instance_size']} | {m / 1e9:.2f} G | {m * 4.6e-12 * 1e3:.1f} mJ |")


if __name__ == '__main__':
    main()
