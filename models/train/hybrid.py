#!/usr/bin/env python3
"""Hybrid conversion of the default model for the time-stepped schedule (Rathi et al. 2020): start
from the converted (QCFS, ON/OFF) network and train it *as an SNN*, through its T steps, with a
surrogate gradient (backpropagation through time), so that the time-stepped network's readouts match
NanoTrack v2's own outputs (the teacher: cls logits and log reg distances, MSE, as compose_ban.py and
on_off.py distil; with --target ann, the base model's own QCFS ANN's outputs instead; --reg-weight
w weighs the log reg term w times), with a firing-rate regulariser. With --part head only the head
learns: the backbone's spike trains are fixed inputs (no gradients through them), a fraction of the
cost of a step.

    python models/train/hybrid.py --timesteps 16 --steps 600 -o models/.cache/hybrid16

The network is models/reference/stepped.py's time-stepped twin of the engine's clock
(crate/spiketrack/src/snn/clock.rs): membranes from v_init * theta, fire at >=, reset by
subtraction, spikes carrying theta, currents of step t from the spikes of step t, the running-mean
attention gate, readouts averaged over the steps. Weights (BN statistics frozen), biases and the
per-channel thresholds all learn (thresholds at --theta-lr).

Data: the pre-crop cache of the training split of models/split.json (built with --build-cache from
../shared/data/sequences and ../shared/data/train_extra/sequences); held-out loss on pairs of the
validation split's cache (--val-cache). Seeded; resumable from <work>/<name>.pt.
"""
import argparse
import json
import os
import sys
import time

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)
sys.path.insert(0, os.path.join(os.path.dirname(HERE), 'reference'))
import compose_ban  # noqa: E402
import data  # noqa: E402
import make_default_fixture  # noqa: E402
import nets  # noqa: E402
import stepped  # noqa: E402
import train  # noqa: E402

MODELS = os.path.dirname(HERE)


def split():
    with open(os.path.join(MODELS, 'split.json')) as f:
        s = json.load(f)
    return s['train'], s['validation']


def build_cache(names, path, step, frames=None, log=print):
    seqs = [s for s in data.all_sequences() if s[0] in names]
    missing = set(names) - {s[0] for s in seqs}
    assert not missing, f'sequences not found: {sorted(missing)}'
    data.build_cache(seqs, path, step=step, limit=frames, log=log)


def calibration_caches(work, frames=None):
    """<work>/calib.npz (every 10th frame of the training split) and <work>/val.npz (every 3rd of the
    validation split), built when missing: the caches of calibrate.py and sparsify.py."""
    tr_names, va_names = split()
    cal_cache, va_cache = os.path.join(work, 'calib.npz'), os.path.join(work, 'val.npz')
    for names, path, every in ((tr_names, cal_cache, 10), (va_names, va_cache, 3)):
        if not os.path.exists(path):
            build_cache(names, path, every, frames)
    return cal_cache, va_cache


def loss_fn(c, r, rc, rr, reg_weight=1.0):
    """MSE(cls logits) + reg_weight MSE(log reg distances). With the default weight the cls term
    dominates (the SNN's cls error variance is about 27x its log reg error's), while tracking is
    hurt by the reg error (noise_study.py --parts)."""
    return F.mse_loss(c, rc) + reg_weight * F.mse_loss(torch.log(r), torch.log(rr))


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument('--work', default=os.path.join(MODELS, '.cache', 'hybrid'))
    ap.add_argument('--base', default=os.path.join(MODELS, 'default'))
    ap.add_argument('--weights', default=os.path.join(MODELS, '..', '..', 'shared', 'weights'))
    ap.add_argument('--timesteps', type=int, default=16)
    ap.add_argument('--steps', type=int, default=600)
    ap.add_argument('--batch', type=int, default=8)
    ap.add_argument('--lr', type=float, default=1e-4)
    ap.add_argument('--theta-lr', type=float, default=2e-3)
    ap.add_argument('--reg-weight', type=float, default=1.0,
                    help='weight of the log reg term in the training loss (the held-out loss printed stays '
                         'the unweighted one)')
    ap.add_argument('--rate-reg', type=float, default=0.0,
                    help='weight of the firing-rate regulariser: mean spikes per neuron and step over the sites')
    ap.add_argument('--no-fusion', action='store_true', help='drop the fusion module (the crop drives the stem directly)')
    ap.add_argument('--search', type=int, default=255,
                    help='search crop side for training: the centre of the 255 crop (the network is fully '
                         'convolutional; 191 costs 0.56x, the teacher sees the same crop)')
    ap.add_argument('--memory', action='store_true',
                    help="signed neurons with memory (stepped.memory_steps; the model's snn.neuron = memory)")
    ap.add_argument('--readout-from', type=int, default=None,
                    help="the first clock step the readouts average (default: the base model's snn.readout_from)")
    ap.add_argument('--part', choices=('all', 'head'), default='all',
                    help="what learns: the whole network, or the head only (the backbone, its calibration "
                         "included, frozen and run without gradients: its spike trains are fixed inputs, "
                         "so a step costs a fraction; the template pass is fixed either way)")
    ap.add_argument('--target', choices=('teacher', 'ann'), default='teacher',
                    help="what the readouts learn to match: NanoTrack v2's outputs, or the base model's own QCFS "
                         "ANN (a frozen copy: self-distillation, the gap the conversion left)")
    ap.add_argument('--train-cache', default=None,
                    help='a pre-crop cache to train on instead of <work>/train.npz (e.g. calibrate.py\'s '
                         'calib.npz: every 10th frame of the training split)')
    ap.add_argument('--frames', type=int, default=None, help='frames per sequence in the cache (smoke)')
    ap.add_argument('--eval-batches', type=int, default=4)
    ap.add_argument('--seed', type=int, default=0)
    ap.add_argument('--threads', type=int, default=2)
    ap.add_argument('--name', default=None)
    ap.add_argument('--export-only', action='store_true',
                    help="export the weights of <work>/<name>.pt as they are (a run still going, or stopped early)")
    ap.add_argument('-o', '--out', required=True)
    a = ap.parse_args()
    torch.set_num_threads(a.threads)
    torch.manual_seed(a.seed)
    os.makedirs(a.work, exist_ok=True)
    tr_names, va_names = split()
    tr_cache, va_cache = a.train_cache or os.path.join(a.work, 'train.npz'), os.path.join(a.work, 'val.npz')
    for names, path, every in ((tr_names, tr_cache, 2), (va_names, va_cache, 3)):
        if not os.path.exists(path):
            assert path != a.train_cache, f'--train-cache {path} does not exist'
            build_cache(names, path, every, a.frames)
    model, cfg = make_default_fixture.load(a.base)
    T = a.timesteps
    readout_from = cfg['snn'].get('readout_from', 0) if a.readout_from is None else a.readout_from
    name = a.name or f'hybrid{T}'
    if a.no_fusion and hasattr(model, 'fusion'):
        del model.fusion
        cfg['architecture'].pop('fusion', None)
    ref = compose_ban.teacher(a) if a.target == 'teacher' else compose_ban.own_ann(model)
    pairs = data.Pairs(tr_cache, seed=a.seed + 7)
    names = stepped.names_of(model)

    def forward(z, zm, x, xm, grad, stats=None):
        if a.part == 'head':
            return head_forward(z, x, grad, stats)
        return stepped.track_steps(model, z, x, T, cfg['snn'].get('v_init', 0.5), grad, stats,
                                   zm if hasattr(model, 'fusion') else None, xm, memory=a.memory,
                                   template_grad=False, readout_from=readout_from)

    def head_forward(z, x, grad, stats):
        # the backbone's spike trains (template and search) and the template kernels as fixed inputs;
        # the search pass's head runs with gradients (stepped.track_steps' rules, split at the head)
        v_init = cfg['snn'].get('v_init', 0.5)
        sz, sx = stats if isinstance(stats, tuple) else (stats, stats)
        with torch.no_grad():
            ck = stepped.Clock(T, v_init, False, sz, names, a.memory, 1, readout_from)
            K = stepped.kernels_steps(model.ban_head, stepped.backbone_steps(model.backbone, z, ck), ck)
            xs = stepped.backbone_steps(model.backbone, x, stepped.Clock(T, v_init, False, None, names, a.memory))
        cx = stepped.Clock(T, v_init, grad, sx, names, a.memory, 1, readout_from)
        return stepped.ban_steps(model.ban_head, K, xs, cx)

    def centre(x):
        o = (x.shape[-1] - a.search) // 2
        return x[..., o:o + a.search, o:o + a.search].contiguous() if o > 0 else x

    def evaluate():
        model.eval()
        g = data.Pairs(va_cache, seed=1234)
        tot, tot_r, rates = 0.0, 0.0, []
        with torch.no_grad():
            for _ in range(a.eval_batches):
                z, zm, x, xm = (torch.from_numpy(v) for v in g.sample(8)[:4])
                rc, rr = ref(z, x)
                st = stepped.Stats()
                c, r = forward(z, zm, x, xm, False, (None, st))
                tot += float(loss_fn(c, r, rc, rr))
                tot_r += float(F.mse_loss(torch.log(r), torch.log(rr)))
                rates.append(float(torch.stack(st.rates).mean()))
        return tot / a.eval_batches, tot_r / a.eval_batches, float(np.mean(rates))
    l0, lr0, r0 = (float('nan'),) * 3 if a.export_only else evaluate()
    if not a.export_only:
        print(f'{name}: held-out (validation pairs) time-stepped loss before {l0:.4f} (its log reg MSE {lr0:.4f}), '
              f'mean firing rate {r0:.4f}', flush=True)
    for m in model.modules():
        if isinstance(m, nn.BatchNorm2d):
            for p in m.parameters():
                p.requires_grad = True
    if hasattr(model, 'fusion'):
        for p in model.fusion.parameters():
            p.requires_grad = False
    if a.part == 'head':
        for p in model.backbone.parameters():
            p.requires_grad = False
        for corr in (model.ban_head.corr_pw_cls, model.ban_head.corr_pw_reg):
            # the template side runs without gradients: its kernels stay as converted
            for p in list(corr.conv_kernel.parameters()) + list(corr.q_kernel.parameters()):
                p.requires_grad = False
    # what learns is what the freezing above left trainable (the thresholds at their own rate)
    thetas = [p for n, p in model.named_parameters() if p.requires_grad and n.endswith('.theta')]
    rest = [p for n, p in model.named_parameters() if p.requires_grad and not n.endswith('.theta')]
    st = train.Stage(name, a.work, {'model': model}, [{'params': rest, 'lr': a.lr}, {'params': thetas, 'lr': a.theta_lr}],
                     a.steps, a.lr, every=25)
    rng = np.random.default_rng(a.seed + 7)

    def step(i):
        train.train_keeping_bn_statistics(model)
        z, zm, x, xm = (torch.from_numpy(v) for v in pairs.sample(a.batch)[:4])
        x, xm = centre(x), centre(xm)
        with torch.no_grad():
            rc, rr = ref(z, x)
        stats = stepped.Stats()
        c, r = forward(z, zm, x, xm, True, stats)
        fit = loss_fn(c, r, rc, rr, a.reg_weight)
        rate = torch.stack(stats.rates).mean()
        loss = fit + a.rate_reg * rate
        st.opt.zero_grad()
        loss.backward()
        st.opt.step()
        return {'loss': fit.item(), 'rate': rate.item()}
    t0 = time.time()
    if a.export_only:
        ck = torch.load(st.path, map_location='cpu', weights_only=False)
        print(f'{name}: exporting the checkpoint at step {ck["step"]}/{ck["steps"]}', flush=True)
        cfg.setdefault('provenance', {})['hybrid_steps_done'] = int(ck['step'])
    else:
        st.run(step, rng)
        l1, lr1, r1 = evaluate()
        print(f'{name}: held-out time-stepped loss after {l1:.4f} (before {l0:.4f}), its log reg MSE {lr1:.4f} '
              f'(before {lr0:.4f}), mean firing rate {r1:.4f} (before {r0:.4f}); {time.time() - t0:.0f} s', flush=True)
    cfg['name'] = 'spiketrack_nanoban_stepped'
    cfg['snn']['timesteps'] = T
    cfg['snn']['schedule'] = 'time_stepped'
    if a.memory:
        cfg['snn']['neuron'] = 'memory'
    cfg['snn']['readout_from'] = readout_from
    cfg['provenance'] = dict(cfg.get('provenance', {}))
    cfg['provenance']['hybrid'] = 'models/train/hybrid.py ' + ' '.join(sys.argv[1:])
    cfg['provenance']['hybrid_base'] = os.path.relpath(a.base, os.path.dirname(MODELS))
    extra = {}
    if hasattr(model, 'fusion'):
        extra = {}  # the fusion's tensors are part of the state_dict already
    nets.export(model, cfg, a.out, extra=extra)
    print('wrote', a.out + '.json', a.out + '.safetensors', flush=True)
    del names


if __name__ == '__main__':
    main()
