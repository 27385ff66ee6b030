#!/usr/bin/env python3
"""An anchor RPN head (pysot's DepthwiseRPN: DepthwiseXCorr cls and loc branches, 5 anchors) under the
shipped spiking student, trained on SiamRPN pairs against both the ground truth and NanoTrack v2's
dense outputs (teacher pseudo-labels), then QCFS-calibrated and fine-tuned; exported in the engine's
format.

    python models/train/distil_rpn.py --work models/.cache/train_kd --steps 3000 --qcfs-steps 400 -o models/.cache/kd_rpn

The backbone (with its per-channel QCFS thresholds) and the fusion, when --base has one, come from
--base (the shipped default, models/default, has none since 2026-12-18) and stay frozen. The head is pysot's: neck (1x1 48 -> 64 + BN), per branch
conv 3x3 + BN + ReLU on template (8x8 -> 6x6) and search (16x16 -> 14x14), depthwise cross-correlation
(9x9), 1x1 + BN + ReLU, 1x1 to 2A (cls) or 4A (loc) channels; anchors of stride 16, ratios 0.33-3,
scale 4 (64 px at ratio 1), on a 9x9 grid whose points coincide with NanoTrack's 16x16 points 4..12.

Losses, per pair (t = NanoTrack v2's teacher output at the anchor's point: foreground probability p,
box B = (px - l, py - t, px + r, py + b)):
* ground truth: pysot's SiamRPN loss (targets.py: IoU > 0.6 positive, < 0.3 negative, L1 on deltas);
* teacher: each anchor's foreground probability against q = p min(1, IoU(anchor, B) / 0.6) (binary
  cross-entropy over all anchors), and its deltas against the encoding of B relative to the anchor
  (L1, weighted by q / sum q).
Loss = GT + --kd x (teacher cls + 1.2 teacher loc). Seeded; the stages resume from <work>/kd_rpn*.pt.
"""
import argparse
import os
import sys

import numpy as np
import torch
import torch.nn.functional as F

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)
sys.path.insert(0, os.path.join(os.path.dirname(HERE), 'reference'))
import compose_ban  # noqa: E402
import data  # noqa: E402
import make_default_fixture  # noqa: E402
import mobilenet_v3  # noqa: E402
import nets  # noqa: E402
import targets  # noqa: E402
import train  # noqa: E402
from mobilenet_v3 import QCFS  # noqa: E402

# NanoTrack v2's tracking hyper-parameters (the teacher's); the anchors of nets.config
TRACK = {'penalty_k': 0.148, 'window_influence': 0.462, 'lr': 0.39}


def build(a):
    """The anchor-RPN model: backbone and fusion (if any) of --base (frozen), a fresh neck and
    DepthwiseRPN."""
    base, bcfg = make_default_fixture.load(a.base)
    a.levels = a.levels or bcfg['snn'].get('qcfs_levels')
    fused = hasattr(base, 'fusion')
    cfg = nets.config(a.name, fusion=fused, levels=a.levels, tracker=TRACK)
    cfg['architecture']['backbone'] = dict(bcfg['architecture']['backbone'])  # its ON/OFF flag too
    torch.manual_seed(a.seed)
    model = nets.build(cfg)
    model.backbone = base.backbone
    nets.set_levels(model.backbone, a.levels)
    if fused:
        model.fusion = base.fusion
    for p in list(model.backbone.parameters()) + (list(model.fusion.parameters()) if fused else []):
        p.requires_grad = False
    return model, cfg


def head_modules(model):
    return torch.nn.ModuleDict({'neck': model.neck, 'rpn_head': model.rpn_head})


def features(model, z, zm, x, xm):
    """Backbone features of the (fused, with a fusion module) crops (no gradient: the backbone is
    frozen)."""
    with torch.no_grad():
        if hasattr(model, 'fusion'):
            z, _ = model.fusion(z, zm)
            x, _ = model.fusion(x, xm)
        return model.backbone(z), model.backbone(x)


def forward(model, zf, xf):
    return model.rpn_head(model.neck([zf])[0], model.neck([xf])[0])


def teacher_targets(ref, z, x, anc, S):
    """q [B, A*S*S] and deltas [B, 4, A*S*S] from NanoTrack v2's maps (cells 4..12 of its 16x16)."""
    with torch.no_grad():
        cls, reg = ref(z, x)
    n = cls.shape[-1]
    off = (n - S) // 2
    p = F.softmax(cls, 1)[:, 1, off:off + S, off:off + S]
    reg = reg[:, :, off:off + S, off:off + S]
    pts = (torch.arange(off, off + S, dtype=torch.float32) - n // 2) * 16
    py, px = torch.meshgrid(pts, pts, indexing='ij')
    x1, y1, x2, y2 = px - reg[:, 0], py - reg[:, 1], px + reg[:, 2], py + reg[:, 3]
    A = len(anc) // (S * S)
    rep = lambda t: t.reshape(t.shape[0], 1, S * S).expand(-1, A, -1).reshape(t.shape[0], -1)  # noqa: E731
    x1, y1, x2, y2, p = rep(x1), rep(y1), rep(x2), rep(y2), rep(p)
    a = torch.from_numpy(anc)
    acx, acy, aw, ah = a[:, 0], a[:, 1], a[:, 2], a[:, 3]
    bw, bh = (x2 - x1).clamp(min=1e-3), (y2 - y1).clamp(min=1e-3)
    delta = torch.stack([((x1 + x2) / 2 - acx) / aw, ((y1 + y2) / 2 - acy) / ah,
                         torch.log(bw / aw), torch.log(bh / ah)], 1)
    iw = (torch.minimum(x2, acx + aw / 2) - torch.maximum(x1, acx - aw / 2)).clamp(min=0)
    ih = (torch.minimum(y2, acy + ah / 2) - torch.maximum(y1, acy - ah / 2)).clamp(min=0)
    inter = iw * ih
    iou = inter / (aw * ah + bw * bh - inter)
    return p * (iou / 0.6).clamp(max=1.0), delta


def kd_loss(cls, loc, q, delta, A):
    b, _, s, _ = cls.shape
    logits = torch.stack([cls[:, :A], cls[:, A:]], -1).reshape(b, -1, 2)
    fg = F.log_softmax(logits, -1)
    lc = -(q * fg[..., 1] + (1 - q) * fg[..., 0]).mean()
    w = q / q.sum(1, keepdim=True).clamp(min=1e-6)
    ll = ((loc.reshape(b, 4, -1) - delta).abs().sum(1) * w).sum() / b
    return lc, ll


def stage(a, name, model, ref, pairs, steps, groups, lr):
    anc = nets.anchors(model.cfg)
    S, A = nets.score_size(model.cfg), model.cfg['architecture']['head']['anchor_num']
    rng = np.random.default_rng(a.seed + 5)
    st = train.Stage(name, a.work, {'head': head_modules(model)}, groups, steps, lr)
    if st.done():
        return

    def step(i):
        model.train()
        model.backbone.eval()
        if hasattr(model, 'fusion'):
            model.fusion.eval()
        z, zm, x, xm, boxes, pos = (pairs.sample(a.batch))
        label, delta, weight = targets.batch_targets(anc, boxes, pos, S, data.INSTANCE, rng)
        zt, xt = torch.from_numpy(z), torch.from_numpy(x)
        q, tdelta = teacher_targets(ref, zt, xt, anc, S)
        zf, xf = features(model, zt, torch.from_numpy(zm), xt, torch.from_numpy(xm))
        cls, loc = forward(model, zf, xf)
        loss, lc, ll = targets.rpn_loss(cls, loc, label, delta, weight, A)
        kc, kl = kd_loss(cls, loc, q, tdelta, A)
        total = loss + a.kd * (kc + 1.2 * kl)
        st.opt.zero_grad()
        total.backward()
        torch.nn.utils.clip_grad_norm_(head_modules(model).parameters(), 10.0)
        st.opt.step()
        return {'loss': total.item(), 'gt_cls': lc, 'gt_loc': ll, 'kd_cls': kc.item(), 'kd_loc': kl.item()}
    st.run(step, rng)


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument('--work', default=os.path.join(HERE, '..', '.cache', 'train_kd'))
    ap.add_argument('--base', default=os.path.join(HERE, '..', 'default'))
    ap.add_argument('--weights', default=os.path.join(HERE, '..', '..', '..', 'shared', 'weights'))
    ap.add_argument('--steps', type=int, default=3000)
    ap.add_argument('--qcfs-steps', type=int, default=400)
    ap.add_argument('--levels', type=int, default=None, help="the head's QCFS levels (default: the base's)")
    ap.add_argument('--batch', type=int, default=16)
    ap.add_argument('--kd', type=float, default=1.0, help='weight of the teacher losses')
    ap.add_argument('--seed', type=int, default=0)
    ap.add_argument('--calibrate', type=int, default=8, help='batches of 8 training pairs for the threshold calibration')
    ap.add_argument('--threads', type=int, default=2)
    ap.add_argument('--name', default='spiketrack_nanorpn')
    ap.add_argument('-o', '--out', required=True)
    a = ap.parse_args()
    torch.set_num_threads(a.threads)
    os.makedirs(a.work, exist_ok=True)
    model, cfg = build(a)
    model.cfg = cfg
    ref = compose_ban.teacher(a)
    pairs = data.Pairs(os.path.join(a.work, 'cache.npz'), seed=a.seed + 4)
    head = [p for p in head_modules(model).parameters()]
    stage(a, 'kd_rpn', model, ref, pairs, a.steps, [{'params': head}], 1e-3)
    if a.levels:
        path = os.path.join(a.work, 'kd_rpn_qcfs.pt')
        hm = head_modules(model)
        if not os.path.exists(path):
            model.eval()

            def run():
                with torch.no_grad():
                    for _ in range(a.calibrate):
                        z, zm, x, xm = (torch.from_numpy(v) for v in pairs.sample(8)[:4])
                        forward(model, *features(model, z, zm, x, xm))
            mobilenet_v3.calibrate_per_channel(hm, run)
        else:  # the checkpoint holds per-channel thetas: give the modules their shape first
            for m in hm.modules():
                if isinstance(m, QCFS):
                    m.per_channel(1)
            ck = torch.load(path, map_location='cpu', weights_only=False)['modules']['head']
            for n, m in hm.named_modules():
                if isinstance(m, QCFS):
                    m.theta = torch.nn.Parameter(ck[n + '.theta'].clone())
        mobilenet_v3.set_levels(hm, a.levels)
        thetas = [p for n, p in hm.named_parameters() if n.endswith('.theta')]
        rest = [p for n, p in hm.named_parameters() if not n.endswith('.theta')]
        stage(a, 'kd_rpn_qcfs', model, ref, pairs, a.qcfs_steps,
              [{'params': rest, 'lr': 1e-4}, {'params': thetas, 'lr': 5e-3}], 1e-4)
    model.eval()
    prov = {'backbone': 'the shipped default\'s spiking MobileNetV3-small student (' + os.path.basename(a.base) + '), frozen',
            'head': 'pysot DepthwiseRPN trained on the train split against ground truth and NanoTrack v2 (Apache-2.0) outputs',
            'fusion': 'the base\'s' if hasattr(model, 'fusion') else 'none (RGB only)', 'script': 'models/train/distil_rpn.py ' + ' '.join(sys.argv[1:])}
    cfg['provenance'] = prov
    nets.export(model, cfg, a.out)
    print('wrote', a.out + '.json', a.out + '.safetensors', flush=True)


if __name__ == '__main__':
    main()
