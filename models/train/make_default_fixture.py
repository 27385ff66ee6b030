#!/usr/bin/env python3
"""Writes the parity fixture of the shipped default model (crate/spiketrack/tests/fixtures/default_model/).

    python models/train/make_default_fixture.py [models/default] [--out DIR]

Loads models/default.{json,safetensors} into the PyTorch twin (nets.build: pysot_ref + mobilenet_v3,
QCFS thresholds from snn.threshold.*), runs pysot's tracking step (for a model with a fusion module
with it in front: motion_ref.FusedSiamRPNTracker, Algorithm 1 at the model's thresholds) on the
OTB_Man fixture frames: observe frame 1, init on frame 2 with its ground truth, track frames 3..10.
Writes, for the model as shipped (qcfs/) and with its QCFS activations replaced by ReLUs (relu/),
track.json (boxes, scores, anchors) and stages.safetensors (template and first search crops, with
their motion crops for a fusion model, cls, loc of that step) for tests/default_model.rs.
"""
import json
import os
import sys

import cv2
import numpy as np
import torch
from safetensors.torch import load_file, save_file

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)
import nets  # noqa: E402
import motion_ref  # noqa: E402
import pysot_ref  # noqa: E402
from mobilenet_v3 import QCFS  # noqa: E402

ROOT = os.path.dirname(os.path.dirname(HERE))
FIX = os.path.join(ROOT, 'crate', 'spiketrack', 'tests', 'fixtures')
GT = [[69, 48, 26, 39], [70, 50, 26, 39]]  # OTB_Man groundtruth_rect.txt lines 1-2


def load(base, qcfs=True, on_off=False):
    """The PyTorch model of base.{json,safetensors}, in eval mode, and its config (with qcfs=False:
    the same weights with ReLUs, as the engine runs a config without snn.qcfs_levels; with
    on_off=True: the same weights with ON/OFF pairs added at the linear values, thresholds unset)."""
    cfg = json.load(open(base + '.json'))
    if on_off:
        cfg['architecture']['backbone']['on_off'] = True
        cfg['architecture']['head']['on_off'] = True
    if not qcfs:
        cfg['snn'].pop('qcfs_levels', None)
    sd = load_file(base + '.safetensors')
    model = nets.build(cfg)
    levels = cfg['snn'].get('qcfs_levels')
    nets.set_levels(model, levels)
    mods = dict(model.named_modules())
    own = cfg['snn'].get('site_levels') or {}  # sites with their own QCFS levels
    for q, site in nets.all_sites(model).items():
        if levels and site in own:
            mods[q].levels = own[site]
        th = sd.pop('snn.threshold.' + site, None)
        if th is not None:  # QCFS.forward adds 1e-3 back
            if bool((th != th[0]).any()):
                mods[q].per_channel(th.numel())
                mods[q].theta.data.copy_(th - 1e-3)
            else:
                mods[q].theta.data.fill_(float(th[0]) - 1e-3)
        for kind in ('gain', 'bias', 'potential'):  # the time-stepped calibration (stepped.calibration)
            v = sd.pop(f'snn.{kind}.' + site, None)
            if v is not None:
                setattr(mods[q], 'snn_' + kind, v.clone())
    missing, unexpected = model.load_state_dict(sd, strict=False)
    assert not unexpected and all(k.endswith('theta') for k in missing), (missing, unexpected)
    return model.eval(), cfg


def tracker(model, cfg):
    m = cfg.get('motion') or {}
    thr = (m.get('threshold_pos', 25.0), m.get('threshold_neg', -25.0))
    if 'fusion' in cfg['architecture']:
        return motion_ref.FusedSiamRPNTracker(model, cfg, *thr)
    t = pysot_ref.SiamRPNTracker(model, cfg)
    t.observe = lambda img: None
    return t


def main():
    import argparse
    ap = argparse.ArgumentParser()
    ap.add_argument('base', nargs='?', default=os.path.join(ROOT, 'models', 'default'))
    ap.add_argument('--out', default=os.path.join(FIX, 'default_model'))
    a = ap.parse_args()
    for qcfs in (True, False):
        write(a.base, qcfs, os.path.join(a.out, 'qcfs' if qcfs else 'relu'))


def write(base, qcfs, d):
    model, cfg = load(base, qcfs)
    frames = [cv2.imread(os.path.join(FIX, 'frames', 'OTB_Man', '%04d.png' % (i + 1))) for i in range(10)]
    t = tracker(model, cfg)
    t.observe(frames[0])
    t.init(frames[1], GT[1])
    steps = []
    for i in range(2, 10):
        r = t.track(frames[i])
        if i == 2:
            u8 = lambda a: torch.from_numpy(np.ascontiguousarray(a).astype(np.uint8))  # noqa: E731
            st = {'search_crop': u8(t.x_patch), 'template_crop': u8(t.z_patch),
                  'cls': t.last['cls'][0].float().contiguous(), 'loc': t.last['loc'][0].float().contiguous()}
            if 'fusion' in cfg['architecture']:
                st.update(template_motion=u8(t.z_motion), search_motion=u8(t.x_motion))
        steps.append({'frame': i + 1, 'bbox': r['bbox'], 'score': r['best_score'], 'best_idx': r['best_idx']})
    os.makedirs(d, exist_ok=True)
    save_file(st, os.path.join(d, 'stages.safetensors'))
    json.dump({'sequence': 'OTB_Man', 'observe_frame': 1, 'init_frame': 2, 'init_bbox': GT[1], 'steps': steps,
               'model': cfg['name'], 'script': 'models/train/make_default_fixture.py',
               'torch': torch.__version__, 'opencv': cv2.__version__}, open(os.path.join(d, 'track.json'), 'w'), indent=1)
    print('default_model fixture: last step', steps[-1], 'QCFS modules', sum(isinstance(m, QCFS) for m in model.modules()))


if __name__ == '__main__':
    main()
