#!/usr/bin/env python3
"""Writes the golden fixtures the Rust parity tests compare against.

    python models/reference/make_fixtures.py [--data ../shared/data] [--frames 10]

For each tiny random-weight pysot architecture (AlexNetLegacy, ResNet-50 l234 weighted MultiRPN,
MobileNetV2 l357): builds the network (pysot_ref.py), randomises weights and BN statistics (seed 0),
saves a pysot-format checkpoint ({'state_dict': {'module.<key>': ...}}), converts it with
models/convert_pysot.py, and runs pysot's tracking step (cv2 crops, torch network, numpy decode) on
the first frames of OTB_Man. Output in crate/spiketrack/tests/fixtures/:
  frames/OTB_Man/NNNN.png     the frames as cv2.imread decoded them (lossless, so Rust sees the same pixels)
  <arch>/model.safetensors    converted weights;  <arch>/model.json  their config
  <arch>/stages.safetensors   init template crop, first search crop (u8 HWC BGR), template and search
                              neck features, cls and loc of the first track step
  <arch>/track.json           init box and, per frame, pysot's box, score and best anchor index
"""
import argparse
import copy
import json
import os
import sys
import tempfile

import cv2
import numpy as np
import torch
from safetensors.torch import save_file

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)
sys.path.insert(0, os.path.dirname(HERE))
import pysot_ref  # noqa: E402
import convert_pysot  # noqa: E402

REPO = os.path.dirname(os.path.dirname(HERE))
OUT = os.path.join(REPO, 'crate', 'spiketrack', 'tests', 'fixtures')
ANCHOR = {'stride': 8, 'ratios': [0.33, 0.5, 1.0, 2.0, 3.0], 'scales': [8.0]}


def tracker(pk, wi, lr, inst, base):
    return {'penalty_k': pk, 'window_influence': wi, 'lr': lr, 'context_amount': 0.5, 'exemplar_size': 127,
            'instance_size': inst, 'base_size': base, 'anchor': ANCHOR}


ARCHS = {
    'alex_tiny': {
        'backbone': {'type': 'alexnet_legacy', 'width_mult': 0.125},
        'head': {'type': 'depthwise_rpn', 'anchor_num': 5, 'in_channels': 32, 'out_channels': 32},
        'tracker': tracker(0.16, 0.40, 0.30, 287, 0)},
    'r50_tiny': {
        'backbone': {'type': 'resnet50', 'used_layers': [2, 3, 4], 'blocks': [2, 2, 2, 2], 'base_width': 8},
        'neck': {'in_channels': [64, 128, 256], 'out_channels': [32, 32, 32], 'center_size': 7},
        'head': {'type': 'multi_rpn', 'anchor_num': 5, 'in_channels': [32, 32, 32], 'weighted': True},
        'tracker': tracker(0.05, 0.42, 0.38, 255, 8)},
    'mobilev2_tiny': {
        'backbone': {'type': 'mobilenet_v2', 'width_mult': 0.25, 'used_layers': [3, 5, 7]},
        'neck': {'in_channels': [8, 24, 80], 'out_channels': [16, 16, 16], 'center_size': 7},
        'head': {'type': 'multi_rpn', 'anchor_num': 5, 'in_channels': [16, 16, 16], 'weighted': False},
        'tracker': tracker(0.04, 0.4, 0.5, 255, 8)},
}


def randomise(model, g):
    for m in model.modules():
        if isinstance(m, torch.nn.Conv2d):
            fan_in = m.in_channels // m.groups * m.kernel_size[0] * m.kernel_size[1]
            m.weight.data.normal_(0, (1.0 / fan_in) ** 0.5, generator=g)  # LeCun: keeps random deep nets well conditioned
            if m.bias is not None:
                m.bias.data.uniform_(-0.1, 0.1, generator=g)
        elif isinstance(m, torch.nn.BatchNorm2d):
            m.weight.data.uniform_(0.5, 1.5, generator=g)
            m.bias.data.normal_(0, 0.1, generator=g)
            m.running_mean.normal_(0, 0.1, generator=g)
            m.running_var.uniform_(0.5, 1.5, generator=g)
    for n, p in model.named_parameters():
        if n.endswith('cls_weight') or n.endswith('loc_weight'):
            p.data.normal_(0, 1, generator=g)


def calibrate_heads(model, z, x):
    """Rescales each head's last conv so cls has std ~2 and loc ~0.3 (random weights otherwise
    saturate the softmax and overflow exp(dw))."""
    with torch.no_grad():
        zf, xf = model.features(z), model.features(x)
        rpns = [model.rpn_head] if isinstance(model.rpn_head, pysot_ref.DepthwiseRPN) else \
            [getattr(model.rpn_head, 'rpn%d' % (i + 2)) for i in range(len(zf))]
        for rpn, zz, xx in zip(rpns, zf, xf):
            for branch, target in ((rpn.cls, 2.0), (rpn.loc, 0.3)):
                out = branch(zz, xx)
                s = float(out.std()) / target
                branch.head[3].weight.data /= s
                branch.head[3].bias.data /= s


def save_converted(model, cfg, d):
    """Saves `model` as a pysot checkpoint and converts it with convert_pysot.py into d/model.*."""
    os.makedirs(d, exist_ok=True)
    with tempfile.TemporaryDirectory() as tmp:
        ckpt = os.path.join(tmp, 'model.pth')
        torch.save({'epoch': 0, 'state_dict': {'module.' + k: v for k, v in model.state_dict().items()}}, ckpt)
        cfg_path = os.path.join(tmp, 'cfg.json')
        json.dump(cfg, open(cfg_path, 'w'))
        convert_pysot.main([ckpt, '--config', cfg_path, '-o', os.path.join(d, 'model')])


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument('--data', default=os.environ.get('SPIKETRACK_DATA', os.path.join(REPO, '..', 'shared', 'data')))
    ap.add_argument('--frames', type=int, default=10)
    a = ap.parse_args()
    seq = os.path.join(a.data, 'sequences', 'OTB_Man')
    gt = [list(map(float, l.replace('\t', ',').split(','))) for l in open(os.path.join(seq, 'groundtruth_rect.txt')) if l.strip()]
    frames = []
    os.makedirs(os.path.join(OUT, 'frames', 'OTB_Man'), exist_ok=True)
    for i in range(a.frames):
        img = cv2.imread(os.path.join(seq, 'img', '%04d.jpg' % (i + 1)))
        cv2.imwrite(os.path.join(OUT, 'frames', 'OTB_Man', '%04d.png' % (i + 1)), img)
        frames.append(img)
    for name, spec in ARCHS.items():
        torch.manual_seed(0)
        g = torch.Generator().manual_seed(0)
        model = pysot_ref.ModelBuilder(spec).eval()
        randomise(model, g)
        cfg = {'name': name, 'architecture': {k: spec[k] for k in ('backbone', 'neck', 'head') if k in spec},
               'tracker': spec['tracker'], 'snn': {'timesteps': 32},
               'provenance': {'weights': 'random (seed 0), models/reference/make_fixtures.py', 'licence': 'Apache-2.0'}}
        t = pysot_ref.SiamRPNTracker(model, cfg)
        t.init(frames[0], gt[0])
        # first search crop with the init state, to scale the heads
        ca = cfg['tracker']['context_amount']
        size = np.array(gt[0][2:])
        s_z = np.sqrt((size[0] + ca * size.sum()) * (size[1] + ca * size.sum()))
        s_x = s_z * cfg['tracker']['instance_size'] / 127
        x0 = pysot_ref.get_subwindow(frames[1], t.center_pos, cfg['tracker']['instance_size'], round(s_x), t.channel_average)
        calibrate_heads(model, pysot_ref.to_tensor(t.z_patch), pysot_ref.to_tensor(x0))
        d = os.path.join(OUT, name)
        save_converted(model, cfg, d)
        t = pysot_ref.SiamRPNTracker(model, cfg)
        t.init(frames[0], gt[0])
        with torch.no_grad():
            zf = [f.clone() for f in t.model.zf]
        steps = []
        for i in range(1, a.frames):
            r = t.track(frames[i])
            if i == 1:
                # Per-stage tensors in float64 (then rounded to f32): the exact values both the
                # Rust f32 engine and torch's f32 kernels approximate.
                m64 = copy.deepcopy(model).double().eval()
                with torch.no_grad():
                    z64 = pysot_ref.to_tensor(t.z_patch).double()
                    x64 = pysot_ref.to_tensor(t.x_patch).double()
                    m64.template(z64)
                    o64 = m64.track(x64)
                st = {'template_crop': torch.from_numpy(np.ascontiguousarray(t.z_patch)),
                      'search_crop': torch.from_numpy(np.ascontiguousarray(t.x_patch)),
                      'cls': o64['cls'][0].float().contiguous(), 'loc': o64['loc'][0].float().contiguous()}
                for j, f in enumerate(m64.zf):
                    st['zf.%d' % j] = f[0].float().contiguous()
                for j, f in enumerate(o64['xf']):
                    st['xf.%d' % j] = f[0].float().contiguous()
                save_file(st, os.path.join(d, 'stages.safetensors'))
            steps.append({'frame': i + 1, 'bbox': r['bbox'], 'score': r['best_score'], 'best_idx': r['best_idx']})
        json.dump({'sequence': 'OTB_Man', 'init_frame': 1, 'init_bbox': gt[0], 'steps': steps,
                   'script': 'models/reference/make_fixtures.py --frames %d' % a.frames,
                   'torch': torch.__version__, 'opencv': cv2.__version__}, open(os.path.join(d, 'track.json'), 'w'), indent=1)
        print(name, 'steps', len(steps), 'last', steps[-1])


if __name__ == '__main__':
    main()
