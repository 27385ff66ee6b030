#!/usr/bin/env python3
"""Bias and potential calibration of a converted model for the time-stepped schedule (Li et al. 2021,
"A Free Lunch From ANN: Towards Efficient, Accurate Spiking Neural Networks Calibration", the light
pipeline), layer by layer on a few batches of *training* pairs.

    python models/train/calibrate.py --base models/default --kind bias -o models/.cache/calibrated/bc

The time-stepped network (models/reference/stepped.py, the twin of the engine's clock) runs the
calibration batch; at each firing site, in the order the clock reaches them (the template pass for
the template-only sites, conv_kernel; the search pass for all the others), the error of its mean
output over the readout steps against the QCFS ANN's output at the same site on the same crops,

    e_c = E_{b,y,x}[ a_ann(c) - theta_c mean_t s_t(c) ]          (one value per channel c)

is cancelled before the next site runs (so each site is calibrated on the spikes of the already
calibrated ones):

* `bias` (BC): a current b_c added at every step: b_c += e_c (T b_c more charge moves the count by
  T b_c / theta_c, the mean output by b_c);
* `potential` (PC): the initial membrane V_c[-1] = v_init theta_c + p_c, p_c += (T - readout_from) e_c
  (the same charge, all of it before the first step);
* `both`: each half of the error through each;
* `gain` (gain and bias): for each gain of `--gains` (relative to the site's gain so far, 1 at
  first) a bias is fitted as above, and each channel keeps the gain (and its bias) whose mean output
  is closest to the ANN's in mean squared error over the batch and the map, E[(a_ann - theta_c
  mean_t s_t)^2]: the bias matches the mean, the gain the spread (the channels of a site are
  independent given its input current, so one pass per gain serves them all).

Each site is corrected `--iters` times (the neurons clip at 0 and at one event per step, so the
first correction under-shoots); `--rounds` repeats the whole pass. The result ships as
snn.gain.<site> / snn.bias.<site> / snn.potential.<site> tensors (one value per channel; the engine
applies them in time-stepped mode only: the ANN and the layerwise schedule of the same file are
unchanged).

Held-out loss before and after (the loss of conversion_study.py: MSE of cls logits + MSE of log reg
against NanoTrack v2's outputs, on pairs of the validation split's cache) is printed and recorded in
the JSON's provenance. Calibration data: every 10th frame of the training split (models/split.json)
in <work>/calib.npz (built when missing).
"""
import argparse
import os
import sys
import time

import numpy as np
import torch

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)
sys.path.insert(0, os.path.join(os.path.dirname(HERE), 'reference'))
import compose_ban  # noqa: E402
import data  # noqa: E402
import hybrid  # noqa: E402
import make_default_fixture  # noqa: E402
import nets  # noqa: E402
import stepped  # noqa: E402
from mobilenet_v3 import QCFS  # noqa: E402

MODELS = os.path.dirname(HERE)


def ann_outputs(model, z, x):
    """The QCFS ANN's output at every site: {module: [B, C, H, W]} for the template pass (template-only
    sites) and for the search pass (all other sites)."""
    out_z, out_x, phase = {}, {}, {'p': 'z'}
    template_only = {m for n, m in model.named_modules() if isinstance(m, QCFS) and n.endswith('q_kernel')}

    def hook(m, _inp, y):
        (out_z if phase['p'] == 'z' or m in template_only else out_x)[m] = y.detach()
    hs = [m.register_forward_hook(hook) for m in model.modules() if isinstance(m, QCFS)]
    try:
        zf = model.backbone(z)
        phase['p'] = 'x'
        xf = model.backbone(x)
        model.ban_head(zf, xf)
    finally:
        for h in hs:
            h.remove()
    return {m: v for m, v in out_z.items() if m in template_only}, out_x


class CalibratingClock(stepped.Clock):
    """A stepped.Clock that, at each site with a target, corrects the site's bias / potential until its
    mean output over the readout steps matches the target's per channel, then fires it."""

    def __init__(self, T, v_init, names, memory, readout_from, targets, kind, iters, log, gains=(1.0,)):
        super().__init__(T, v_init, False, None, names, memory, 1, readout_from)
        self.targets, self.kind, self.iters, self.log = targets, kind, iters, log
        self.gains = gains

    def mean_out(self, q, current):
        """The site's mean output over the readout steps under its current corrections."""
        return super().fire(q, current)[self.readout_from:].mean(0)

    def fit_gain(self, q, current, want):
        """Per channel, the gain of self.gains (times the site's gain so far) and its fitted bias
        whose mean output has the least squared error against `want`."""
        c = want.shape[1]
        g0 = getattr(q, 'snn_gain', torch.ones(c)).clone()
        b0 = getattr(q, 'snn_bias', torch.zeros(c)).clone()
        best = (torch.full((c,), float('inf')), g0, b0)
        for m in self.gains:
            q.snn_gain, q.snn_bias = g0 * m, b0.clone()
            for _ in range(self.iters):
                q.snn_bias = q.snn_bias + (want - self.mean_out(q, current)).mean((0, 2, 3))
            err = ((want - self.mean_out(q, current)) ** 2).mean((0, 2, 3))
            keep = err < best[0]
            best = (torch.where(keep, err, best[0]), torch.where(keep, q.snn_gain, best[1]),
                    torch.where(keep, q.snn_bias, best[2]))
        q.snn_gain, q.snn_bias = best[1], best[2]

    def fire(self, q, current):
        want = self.targets.get(q)
        if want is None:
            return super().fire(q, current)
        c = want.shape[1]
        w = 0.5 if self.kind == 'both' else 1.0
        if self.kind == 'gain':
            self.fit_gain(q, current, want)
        else:
            for _ in range(self.iters):
                e = w * (want - self.mean_out(q, current)).mean((0, 2, 3))
                if self.kind in ('bias', 'both'):
                    q.snn_bias = getattr(q, 'snn_bias', torch.zeros(c)) + e
                if self.kind in ('potential', 'both'):
                    q.snn_potential = getattr(q, 'snn_potential', torch.zeros(c)) + (self.T - self.readout_from) * e
        out = super().fire(q, current)
        got = out[self.readout_from:].mean(0)
        self.log.append((self.names.get(q, '?'), float((want - got).mean((0, 2, 3)).abs().mean()),
                         float((want - got).abs().mean())))
        return out


def calibrate(model, cfg, z, x, T, kind, iters, rounds, memory, gains=(1.0,)):
    """Calibrates `model`'s sites in place on template crops z and search crops x (after the fusion)."""
    v_init = cfg['snn'].get('v_init', 0.5)
    readout_from = cfg['snn'].get('readout_from', 0)
    names = stepped.names_of(model)
    with torch.no_grad():
        tz, tx = ann_outputs(model, z, x)
        for r in range(rounds):
            log = []
            ck = CalibratingClock(T, v_init, names, memory, readout_from, tz, kind, iters, log, gains)
            K = stepped.kernels_steps(model.ban_head, stepped.backbone_steps(model.backbone, z, ck), ck)
            cx = CalibratingClock(T, v_init, names, memory, readout_from, tx, kind, iters, log, gains)
            stepped.ban_steps(model.ban_head, K, stepped.backbone_steps(model.backbone, x, cx), cx)
            worst = max(log, key=lambda e: e[1])
            print(f'round {r + 1}: {len(log)} sites calibrated; after correction, mean |channel error| '
                  f'{np.mean([e[1] for e in log]):.2e} (worst {worst[0]} {worst[1]:.2e}), mean |error| '
                  f'{np.mean([e[2] for e in log]):.3f}', flush=True)


def held_out(model, batches, refs, T, v_init, memory, readout_from):
    """Mean held-out loss and firing rate (events per neuron and step, search pass) of the time-stepped net."""
    ls, st = [], stepped.Stats()
    with torch.no_grad():
        for (z, zm, x, xm), rr in zip(batches, refs):
            c, r = stepped.track_steps(model, z, x, T, v_init, stats=(None, st), zm=zm if hasattr(model, 'fusion') else None,
                                       xm=xm, memory=memory, readout_from=readout_from)
            ls.append(float(hybrid.loss_fn(c, r, *rr)))
    return float(np.mean(ls)), float(torch.stack(st.rates).mean())


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument('--base', default=os.path.join(MODELS, 'default'))
    ap.add_argument('--work', default=os.path.join(MODELS, '.cache', 'hybrid'))
    ap.add_argument('--weights', default=os.path.join(MODELS, '..', '..', 'shared', 'weights'))
    ap.add_argument('--kind', choices=['bias', 'potential', 'both', 'gain'], default='bias')
    ap.add_argument('--gains', default='0.85,0.9,0.95,1,1.05,1.1,1.15',
                    help="--kind gain: the gains tried per site and round, relative to the site's gain so far")
    ap.add_argument('--timesteps', type=int, default=None, help="default: the model's snn.timesteps")
    ap.add_argument('--pairs', type=int, default=16, help='calibration pairs (one batch)')
    ap.add_argument('--iters', type=int, default=2)
    ap.add_argument('--rounds', type=int, default=1)
    ap.add_argument('--val-batches', type=int, default=2, help='held-out batches of 8 pairs (0: skip)')
    ap.add_argument('--frames', type=int, default=None, help='frames per sequence in the caches (smoke)')
    ap.add_argument('--seed', type=int, default=0)
    ap.add_argument('--threads', type=int, default=2)
    ap.add_argument('-o', '--out', required=True)
    a = ap.parse_args()
    torch.set_num_threads(a.threads)
    torch.manual_seed(a.seed)
    os.makedirs(a.work, exist_ok=True)
    cal_cache, va_cache = hybrid.calibration_caches(a.work, a.frames)
    model, cfg = make_default_fixture.load(a.base)
    T = a.timesteps or cfg['snn'].get('timesteps', 16)
    memory = cfg['snn'].get('neuron') == 'memory'
    v_init, readout_from = cfg['snn'].get('v_init', 0.5), cfg['snn'].get('readout_from', 0)
    for m in model.modules():  # start from an uncalibrated model
        for kind in ('snn_gain', 'snn_bias', 'snn_potential'):
            if hasattr(m, kind):
                delattr(m, kind)

    def fused(z, zm, x, xm):
        if hasattr(model, 'fusion'):
            with torch.no_grad():
                return model.fusion(z, zm)[0], model.fusion(x, xm)[0]
        return z, x

    if a.val_batches:
        g = data.Pairs(va_cache, seed=1234)
        batches = [tuple(torch.from_numpy(v) for v in g.sample(8)[:4]) for _ in range(a.val_batches)]
        ref = compose_ban.teacher(a)
        with torch.no_grad():
            refs = [ref(z, x) for z, _, x, _ in batches]
        t0 = time.time()
        l0, r0 = held_out(model, batches, refs, T, v_init, memory, readout_from)
        print(f'held-out (validation pairs) loss before {l0:.4f}, rate {r0:.4f} ({time.time() - t0:.0f} s)', flush=True)
    z, zm, x, xm = (torch.from_numpy(v) for v in data.Pairs(cal_cache, seed=a.seed + 11).sample(a.pairs)[:4])
    z, x = fused(z, zm, x, xm)
    t0 = time.time()
    gains = tuple(float(g) for g in a.gains.split(','))
    assert all(g > 0 for g in gains), f'gains must be > 0: {gains}'
    calibrate(model, cfg, z, x, T, a.kind, a.iters, a.rounds, memory, gains)
    print(f'calibrated ({a.kind}) in {time.time() - t0:.0f} s', flush=True)
    prov = dict(cfg.get('provenance', {}))
    prov['calibration'] = 'models/train/calibrate.py ' + ' '.join(sys.argv[1:])
    if a.val_batches:
        l1, r1 = held_out(model, batches, refs, T, v_init, memory, readout_from)
        print(f'held-out (validation pairs) loss after {l1:.4f} (before {l0:.4f}), rate {r1:.4f} '
              f'(before {r0:.4f})', flush=True)
        prov['calibration_held_out'] = {'timesteps': T, 'loss_before': round(l0, 4), 'loss_after': round(l1, 4),
                                        'rate_before': round(r0, 4), 'rate_after': round(r1, 4)}
    cfg['provenance'] = prov
    nets.export(model, cfg, a.out)  # the fusion's tensors, when it has one, are in the state_dict
    print('wrote', a.out + '.json', a.out + '.safetensors', flush=True)


if __name__ == '__main__':
    main()
