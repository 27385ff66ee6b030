#!/usr/bin/env python3
"""Writes the golden fixtures of the motion sources and the fusion module.

    python models/reference/make_motion_fixtures.py

Reads the fixture frames make_fixtures.py wrote (crate/spiketrack/tests/fixtures/frames/OTB_Man, real
OTB frames stored losslessly) and writes, in crate/spiketrack/tests/fixtures/:
  motion/motion.safetensors  Algorithm 1 maps (thresholds +-15) of frame pairs (1,2), (2,3), (5,6):
                             mfe.<a>.on / .off (u8 0/255); the DVS emulator's per-pixel ON/OFF counts
                             (threshold 0.2, mismatch sigma 0.03, seed 0) at frames 2 and 3: dvs.<k>.on/.off
  alex_fusion/               alex_tiny (same seed and head scaling as make_fixtures.py) with a random
                             RgbDvsFusion in front (motion_ref.py); model.safetensors + model.json;
                             stages.safetensors: template and first search motion crops, masks (and the
                             template's branch outputs), x_fea and cls/loc of the first track step, all
                             computed in float64; track.json: the robot flow (observe frame 1, init on
                             frame 2 with its ground truth, track frames 3..10) with pysot's boxes.
"""
import copy
import json
import os
import sys

import cv2
import numpy as np
import torch
from safetensors.torch import save_file

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)
sys.path.insert(0, os.path.dirname(HERE))
import make_fixtures  # noqa: E402
import motion_ref  # noqa: E402
import pysot_ref  # noqa: E402

OUT = make_fixtures.OUT
THR = (15.0, -15.0)
# OTB_Man ground truth, lines 1-2 (groundtruth_rect.txt), as pysot reads it
GT = [[69, 48, 26, 39], [70, 50, 26, 39]]


def u8(a):
    return torch.from_numpy(np.ascontiguousarray(a.astype(np.uint8)))


def f32(t):
    return t.float().contiguous()


def main():
    frames = [cv2.imread(os.path.join(OUT, 'frames', 'OTB_Man', '%04d.png' % (i + 1))) for i in range(10)]
    greys = [motion_ref.grey(f) for f in frames]
    mot = {}
    for a, b in ((0, 1), (1, 2), (4, 5)):
        on, off = motion_ref.mfe(greys[a], greys[b], *THR)
        mot['mfe.%d.on' % (a + 1)], mot['mfe.%d.off' % (a + 1)] = u8(on), u8(off)
    dvs = motion_ref.DvsEmulator()
    h, w = greys[0].shape
    for k in range(3):
        n_on, n_off = dvs.step(frames[k])
        if k > 0:
            mot['dvs.%d.on' % (k + 1)] = u8(np.minimum(n_on, 255).reshape(h, w))
            mot['dvs.%d.off' % (k + 1)] = u8(np.minimum(n_off, 255).reshape(h, w))
    os.makedirs(os.path.join(OUT, 'motion'), exist_ok=True)
    save_file(mot, os.path.join(OUT, 'motion', 'motion.safetensors'))
    print('motion', {k: int((v > 0).sum()) for k, v in mot.items()})

    spec = dict(make_fixtures.ARCHS['alex_tiny'])
    spec['fusion'] = {'size': 127}
    torch.manual_seed(0)
    g = torch.Generator().manual_seed(0)
    model = pysot_ref.ModelBuilder(spec).eval()
    make_fixtures.randomise(model, g)
    fu = model.fusion
    with torch.no_grad():
        fu.norm.weight.uniform_(0.5, 1.5, generator=g)
        fu.norm.bias.normal_(0, 0.1, generator=g)
        fu.reverse.weight.fill_(4.0)
        fu.reverse.bias.fill_(-2.0)
        fu.channel.weight.normal_(0, 1, generator=g)
        fu.channel.bias.uniform_(0, 0.5, generator=g)
    name = 'alex_fusion'
    cfg = {'name': name, 'architecture': {k: spec[k] for k in ('backbone', 'head', 'fusion')},
           'tracker': spec['tracker'], 'snn': {'timesteps': 32},
           'motion': {'type': 'mfe', 'threshold_pos': THR[0], 'threshold_neg': THR[1]},
           'provenance': {'weights': 'random (seed 0), models/reference/make_motion_fixtures.py', 'licence': 'Apache-2.0'}}
    t = motion_ref.FusedSiamRPNTracker(model, cfg, *THR)
    t.observe(frames[0])
    t.init(frames[1], GT[1])
    # scale the heads on the first fused search crop (as make_fixtures.py does on RGB crops)
    t.track(frames[2])
    with torch.no_grad():
        z = model.fusion(pysot_ref.to_tensor(t.z_patch), motion_ref.map_tensor(t.z_motion))[0]
    make_fixtures.calibrate_heads(model, z, t.x_fea)
    d = os.path.join(OUT, name)
    make_fixtures.save_converted(model, cfg, d)
    t = motion_ref.FusedSiamRPNTracker(model, cfg, *THR)
    t.observe(frames[0])
    t.init(frames[1], GT[1])
    steps = []
    for i in range(2, 10):
        r = t.track(frames[i])
        if i == 2:
            m64 = copy.deepcopy(model).double().eval()
            with torch.no_grad():
                zm = motion_ref.map_tensor(t.z_motion).double()
                xm = motion_ref.map_tensor(t.x_motion).double()
                z64, zmask = m64.fusion(pysot_ref.to_tensor(t.z_patch).double(), zm)
                _, a, rr, s = m64.fusion.mask(zm)
                x64, xmask = m64.fusion(pysot_ref.to_tensor(t.x_patch).double(), xm)
                m64.template(z64)
                o64 = m64.track(x64)
            st = {'template_crop': u8(t.z_patch), 'search_crop': u8(t.x_patch),
                  'template_motion': u8(t.z_motion), 'search_motion': u8(t.x_motion),
                  'template_mask': f32(zmask[0, 0]), 'template_attention': f32(a[0, 0]),
                  'template_reverse': f32(rr[0, 0]), 'template_channel': f32(s.reshape(2)),
                  'search_mask': f32(xmask[0, 0]),
                  'cls': f32(o64['cls'][0]), 'loc': f32(o64['loc'][0])}
            save_file(st, os.path.join(d, 'stages.safetensors'))
        steps.append({'frame': i + 1, 'bbox': r['bbox'], 'score': r['best_score'], 'best_idx': r['best_idx']})
    json.dump({'sequence': 'OTB_Man', 'observe_frame': 1, 'init_frame': 2, 'init_bbox': GT[1], 'steps': steps,
               'script': 'models/reference/make_motion_fixtures.py',
               'torch': torch.__version__, 'opencv': cv2.__version__}, open(os.path.join(d, 'track.json'), 'w'), indent=1)
    print(name, 'steps', len(steps), 'last', steps[-1], 'mask range', float(zmask.min()), float(zmask.max()))


if __name__ == '__main__':
    main()
