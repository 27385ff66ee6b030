#!/usr/bin/env python3
"""Firing-rate regularisation of the converted network at the QCFS level: fine-tunes the base (--base)
as a QCFS ANN, whose activation level at a site is the spike count its neurons emit over T = L steps,
so that its outputs keep matching a target (its own frozen QCFS ANN: self-distillation, or NanoTrack
v2 with --target teacher) while its search pass emits fewer synaptic events:

    loss = MSE(cls, cls_ref) + MSE(log reg, log reg_ref) + lambda * ACs(x) / ACs_0

    ACs(x) = sum over firing sites s of  fan_out(s) * sum_{c,y,x} n_s(c, y, x),
    n_s = clamp(floor(|a| L / theta_s + 1/2), 0, L)          (the site's level = its spike count)

with fan_out(s) the synapses a spike of s reaches (out_channels / groups * k^2 for each Conv2d that
takes s's output; the template's cells for the search features that the pixel-wise correlation
reads; 0 for the template side, which runs once per sequence), ACs_0 the base's value on the first
held-out batch (a scale only), and lambda = --rate-reg. Floor has a straight-through gradient, so
the penalty pulls each site's input down (d n / d a = L / theta) and its threshold up
(d n / d theta = -|a| L / theta^2).
Unlike hybrid.py's regulariser (mean spikes per neuron and step of the time-stepped network, through
T steps with a surrogate gradient) a step costs one ANN pass; the memory neurons of the time-stepped
schedule fire about these counts plus their take-backs.

    python models/train/sparsify.py --base models/default --rate-reg 0.3 --steps 300 -o OUT
    python models/train/calibrate.py --base OUT --kind bias --pairs 16 --iters 2 --rounds 2 -o OUT_cal

The export drops the base's time-stepped calibration (snn.bias.*: fitted to the old weights); run
calibrate.py on it, as above, before the time-stepped schedule. Data: the caches of hybrid.py /
calibrate.py in --work (calib.npz: every 10th frame of the training split of models/split.json,
train_extra included; val.npz: the validation split, held-out loss and counts only). BN statistics
stay the base's. Seeded; resumable from <work>/<name>.pt.
"""
import argparse
import os
import sys
import time

import numpy as np
import torch
import torch.nn as nn

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)
sys.path.insert(0, os.path.join(os.path.dirname(HERE), 'reference'))
import compose_ban  # noqa: E402
import data  # noqa: E402
import hybrid  # noqa: E402
import make_default_fixture  # noqa: E402
import nets  # noqa: E402
import train  # noqa: E402
from mobilenet_v3 import QCFS, Floor  # noqa: E402
from nanotrack_ban import PixelwiseXCorr  # noqa: E402

MODELS = hybrid.MODELS


class SpikeCost:
    """The expected synaptic ACs of the passes run while `on` (the formula in the module's doc):
    forward hooks on every QCFS site (with levels) record each output tensor and its level sum; a
    forward pre-hook on every Conv2d adds that conv's fan-out to the site whose output it takes (the
    first pass learns the map); the pixel-wise correlation's search features reach the template's
    cells (h_z * w_z each); the template's features are synapses, not events (fan-out 0)."""

    def __init__(self, model):
        self.on, self.learn = False, True
        # out: the sites' outputs of this pass by id, kept alive so that no other tensor takes an id
        self.fan, self.out, self.sums = {}, {}, []
        self.names = {}
        for name, m in model.named_modules():
            if isinstance(m, QCFS) and m.levels:
                self.names[m] = name
                m.register_forward_hook(self._site)
            elif isinstance(m, nn.Conv2d):
                m.register_forward_pre_hook(self._conv)
            elif isinstance(m, PixelwiseXCorr):
                m.register_forward_hook(self._xcorr)

    def _site(self, q, inp, y):
        if not self.on:
            return
        name = self.names[q]
        t = q.theta.abs() + 1e-3
        if t.dim() == 1:
            t = t.view(1, -1, 1, 1)
        a = inp[0].abs() if q.signed else inp[0]
        n = torch.clamp(Floor.apply(a * q.levels / t + 0.5), 0, q.levels)
        self.out[id(y)] = (name, y)
        self.sums.append((name, n.sum() / n.shape[0]))
        if self.learn:
            self.fan.setdefault(name, 0.0)

    def _conv(self, conv, inp):
        if self.on and self.learn and id(inp[0]) in self.out:
            k = conv.kernel_size[0] * conv.kernel_size[1]
            self.fan[self.out[id(inp[0])][0]] += conv.out_channels // conv.groups * k

    def _xcorr(self, corr, inp, _y):
        if self.on and self.learn:
            z = inp[0]
            for q, cells in ((corr.q_search, z.shape[-2] * z.shape[-1]), (corr.q_kernel, 0)):
                if q in self.names:
                    self.fan[self.names[q]] = float(cells)

    def mapped(self):
        """Ends the learning of the fan-out map (after a first recorded pass) and checks that every
        site's spikes reach a synapse (the template side's `q_kernel` excepted)."""
        self.learn = False
        unmapped = sorted(n for n, f in self.fan.items() if f == 0 and not n.endswith('q_kernel'))
        assert not unmapped, f'sites whose spikes reach no synapse: {unmapped}'

    def total(self):
        """The ACs per crop of the passes since the last call (a differentiable scalar)."""
        if not self.sums:
            return torch.tensor(0.0)
        t = sum(self.fan.get(n, 0.0) * s for n, s in self.sums)
        self.sums, self.out = [], {}
        return t


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument('--work', default=os.path.join(MODELS, '.cache', 'hybrid'))
    ap.add_argument('--base', default=os.path.join(MODELS, 'default'))
    ap.add_argument('--weights', default=os.path.join(MODELS, '..', '..', 'shared', 'weights'))
    ap.add_argument('--target', choices=('ann', 'teacher'), default='ann',
                    help="the outputs to keep: the base's own QCFS ANN (a frozen copy) or NanoTrack v2's")
    ap.add_argument('--rate-reg', type=float, default=0.3, help='lambda: the weight of ACs / ACs_0')
    ap.add_argument('--steps', type=int, default=300)
    ap.add_argument('--batch', type=int, default=8)
    ap.add_argument('--lr', type=float, default=5e-5)
    ap.add_argument('--theta-lr', type=float, default=2e-3)
    ap.add_argument('--eval-batches', type=int, default=4, help='held-out batches of 8 validation pairs')
    ap.add_argument('--frames', type=int, default=None, help='frames per sequence in the caches (smoke)')
    ap.add_argument('--seed', type=int, default=0)
    ap.add_argument('--threads', type=int, default=2)
    ap.add_argument('--name', default='sparse')
    ap.add_argument('-o', '--out', required=True)
    a = ap.parse_args()
    torch.set_num_threads(a.threads)
    torch.manual_seed(a.seed)
    os.makedirs(a.work, exist_ok=True)
    tr_cache, va_cache = hybrid.calibration_caches(a.work, a.frames)
    model, cfg = make_default_fixture.load(a.base)
    assert not hasattr(model, 'fusion'), 'sparsify.py takes a model without the fusion'
    for m in model.modules():  # the time-stepped calibration belongs to the old weights
        for kind in ('snn_gain', 'snn_bias', 'snn_potential'):
            if hasattr(m, kind):
                delattr(m, kind)
    teacher = compose_ban.teacher(a)
    ref = teacher if a.target == 'teacher' else compose_ban.own_ann(model)
    cost = SpikeCost(model)

    def forward(z, x):
        """(cls, reg) and the search pass's expected ACs per crop."""
        zf = model.backbone(z)
        cost.on = True
        out = model.ban_head(zf, model.backbone(x))
        cost.on = False
        return out, cost.total()

    pairs = data.Pairs(tr_cache, seed=a.seed + 8)
    g = data.Pairs(va_cache, seed=1234)
    held = [tuple(torch.from_numpy(v) for v in g.sample(8)[:4]) for _ in range(a.eval_batches)]
    with torch.no_grad():
        refs = [(r, r if ref is teacher else teacher(z, x)) for z, _, x, _ in held for r in [ref(z, x)]]
        (c, r), acs0 = forward(held[0][0], held[0][2])  # learns the fan-out map
    cost.mapped()
    acs0 = float(acs0)

    def evaluate():
        model.eval()
        tot, tot_t, acs = 0.0, 0.0, 0.0
        with torch.no_grad():
            for (z, _, x, _), ((rc, rr), (tc, tr)) in zip(held, refs):
                (c, r), n = forward(z, x)
                tot += float(hybrid.loss_fn(c, r, rc, rr))
                tot_t += float(hybrid.loss_fn(c, r, tc, tr))
                acs += float(n)
        k = len(held)
        return tot / k, tot_t / k, acs / k

    l0, t0_, n0 = evaluate()
    print(f'{a.name}: held-out (validation pairs) loss against the {a.target} {l0:.4f}, against NanoTrack v2 '
          f'{t0_:.4f}; expected search-pass ACs {n0 / 1e6:.1f} M per crop ({len(cost.fan)} sites)', flush=True)
    thetas = [p for n, p in model.named_parameters() if p.requires_grad and n.endswith('.theta')]
    rest = [p for n, p in model.named_parameters() if p.requires_grad and not n.endswith('.theta')]
    st = train.Stage(a.name, a.work, {'model': model}, [{'params': rest, 'lr': a.lr}, {'params': thetas, 'lr': a.theta_lr}],
                     a.steps, a.lr, every=25)
    rng = np.random.default_rng(a.seed + 8)

    def step(i):
        train.train_keeping_bn_statistics(model)
        z, _, x, _ = (torch.from_numpy(v) for v in pairs.sample(a.batch)[:4])
        with torch.no_grad():
            rc, rr = ref(z, x)
        (c, r), n = forward(z, x)
        fit = hybrid.loss_fn(c, r, rc, rr)
        loss = fit + a.rate_reg * n / acs0
        st.opt.zero_grad()
        loss.backward()
        st.opt.step()
        return {'loss': fit.item(), 'acs': n.item() / acs0}
    t0 = time.time()
    st.run(step, rng)
    l1, t1_, n1 = evaluate()
    print(f'{a.name}: held-out loss against the {a.target} {l1:.4f} (before {l0:.4f}), against NanoTrack v2 '
          f'{t1_:.4f} (before {t0_:.4f}); expected ACs {n1 / 1e6:.1f} M ({n1 / n0:.3f} of before); '
          f'{time.time() - t0:.0f} s', flush=True)
    model.eval()
    cfg['provenance'] = dict(cfg.get('provenance', {}))
    for k in ('calibration', 'calibration_held_out'):
        cfg['provenance'].pop(k, None)
    cfg['provenance']['sparsify'] = 'models/train/sparsify.py ' + ' '.join(sys.argv[1:])
    cfg['provenance']['sparsify_held_out'] = {'loss_before': round(l0, 4), 'loss_after': round(l1, 4),
                                              'teacher_loss_before': round(t0_, 4), 'teacher_loss_after': round(t1_, 4),
                                              'expected_acs_ratio': round(n1 / n0, 4)}
    nets.export(model, cfg, a.out)
    print('wrote', a.out + '.json', a.out + '.safetensors', flush=True)


if __name__ == '__main__':
    main()
