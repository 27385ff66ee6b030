#!/usr/bin/env python3
"""What the time-stepped SNN's gap to its ANN is made of: the QCFS ANN tracking with noise of the size
of the SNN's error added to its head outputs (the model card's "noise study").

    python3 models/train/noise_study.py [--model models/default] [--scales 0,0.25,0.5,1] [--seeds 0,1]
                                        [--parts cls,reg]
    python3 models/train/noise_study.py --attribute

1. The error: the time-stepped twin (models/reference/stepped.py, memory neurons, the model's T and
   calibration) and the QCFS ANN on held-out pairs of the validation split's cache (as
   conversion_study.py: 2 batches of 8); per head output, the std of (SNN - ANN) over every element
   (cls logits s_c; log reg distances s_r) and the correlation of the error between horizontal
   neighbours of the 16x16 map.
2. Tracking: pysot's tracker (models/reference/pysot_ref.py) runs the ANN on every validation
   sequence (models/split.json) from the first ground-truth box; at every frame Gaussian noise with
   std k s_c / k s_r (k in --scales, one run per seed) is added to the cls logits and to the log reg
   distances, spatially correlated by a 3x3 box blur of white noise rescaled to that std (a
   neighbour correlation of 2/3, near the measured one); `--parts cls` or `reg` adds it to one
   output only. k = 0 is the noiseless PyTorch ANN (it differs from the engine's ANN only by float
   rounding).
3. `spiketrack eval` scores every run (success AUC) and paired.py compares each noisy run with k = 0
   over the sequences.

`--attribute` only measures where the error arises (attribution(): the time-stepped backbone into
the ANN head, the ANN backbone into the time-stepped head, the whole network) and prints it.

The noise is independent from frame to frame and the SNN's error is a deterministic function of the
crop, so this is a model of the gap, not the gap. Writes <out>/noise_study.md and prints it.
"""
import argparse
import json
import os
import subprocess
import sys

import numpy as np
import torch
import torch.nn.functional as F

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(os.path.dirname(HERE))
sys.path.insert(0, HERE)
sys.path.insert(0, os.path.join(ROOT, 'models', 'reference'))
import cv2  # noqa: E402
import data  # noqa: E402
import evaluate  # noqa: E402
import hybrid  # noqa: E402
import make_default_fixture  # noqa: E402
import paired  # noqa: E402
import stepped  # noqa: E402

BLUR = torch.ones(1, 1, 3, 3) / 9.0


def held_out_pairs(work):
    """The held-out pairs (seeded) of the validation split's cache <work>/val.npz, built when missing."""
    va_cache = os.path.join(work, 'val.npz')
    if not os.path.exists(va_cache):
        hybrid.build_cache(hybrid.split()[1], va_cache, 3)
    return data.Pairs(va_cache, seed=1234)


ROWS = ('whole network', 'backbone only', 'head only')


def error_maps(model, cfg, work, rows=ROWS, batches=2):
    """The time-stepped SNN's head-output error against its QCFS ANN on held-out pairs, {row: (cls
    logits error, log reg error)} for the rows asked: 'whole network' (the time-stepped twin);
    'backbone only' (the time-stepped backbone's features, averaged over the readout steps, into the
    ANN head); 'head only' (the ANN backbone's features as a constant current every step into the
    time-stepped head)."""
    g = held_out_pairs(work)
    T, v_init = cfg['snn']['timesteps'], cfg['snn'].get('v_init', 0.5)
    memory = cfg['snn'].get('neuron') == 'memory'
    rf = min(cfg['snn'].get('readout_from', 0), T - 1)
    names = stepped.names_of(model)

    def clock():
        return stepped.Clock(T, v_init, False, None, names, memory, 1, rf)

    def steps(f):
        return f.unsqueeze(0).expand(T, *f.shape)
    err = {k: ([], []) for k in rows}
    with torch.no_grad():
        for _ in range(batches):
            z, _, x, _ = (torch.from_numpy(v) for v in g.sample(8)[:4])
            fz, fx = model.backbone(z), model.backbone(x)
            c, r = model.ban_head(fz, fx)
            out = {}
            if 'whole network' in rows or 'backbone only' in rows:
                cz, cx = clock(), clock()
                zs = stepped.backbone_steps(model.backbone, z, cz)
                xs = stepped.backbone_steps(model.backbone, x, cx)
                out['whole network'] = stepped.ban_steps(
                    model.ban_head, stepped.kernels_steps(model.ban_head, zs, cz), xs, cx)
                out['backbone only'] = model.ban_head(zs[rf:].mean(0), xs[rf:].mean(0))
            if 'head only' in rows:
                hz, hx = clock(), clock()
                out['head only'] = stepped.ban_steps(
                    model.ban_head, stepped.kernels_steps(model.ban_head, steps(fz), hz), steps(fx), hx)
            for k in rows:
                cs, rs = out[k]
                err[k][0].append(cs - c)
                err[k][1].append(torch.log(rs) - torch.log(r))
    return {k: (torch.cat(a), torch.cat(b)) for k, (a, b) in err.items()}


def measured_error(model, cfg, work):
    """(s_c, s_r, neighbour correlation of the cls error, of the log reg error) of the whole
    time-stepped network on held-out pairs."""
    ec, er = error_maps(model, cfg, work, ('whole network',))['whole network']

    def neighbour(e):
        return float(np.corrcoef(e[..., :-1].reshape(-1), e[..., 1:].reshape(-1))[0, 1])
    return float(ec.std()), float(er.std()), neighbour(ec), neighbour(er)


def attribution(model, cfg, work):
    """Where the SNN's head-output error arises (error_maps' rows): {row: (cls std, log reg std)}."""
    return {k: (float(ec.std()), float(er.std())) for k, (ec, er) in error_maps(model, cfg, work).items()}


def correlated_noise(shape, std, gen):
    """White noise blurred by a 3x3 box (per map) and rescaled to `std`."""
    b, c, h, w = shape
    n = torch.randn(shape, generator=gen)
    m = F.conv2d(n.reshape(b * c, 1, h, w), BLUR, padding=1).reshape(shape)
    return m / m.std().clamp_min(1e-12) * std


def track_all(model, cfg, seqs, out, s_c, s_r, seed):
    """pysot's tracker on every sequence of `seqs` with head-output noise of std (s_c, s_r); a std
    of 0 leaves that output as it is."""
    gen = torch.Generator().manual_seed(seed)
    inner = type(model).track

    def noisy(x):
        o = inner(model, x)
        if s_c > 0:
            o['cls'] = o['cls'] + correlated_noise(o['cls'].shape, s_c, gen)
        if s_r > 0:
            o['loc'] = torch.exp(torch.log(o['loc']) + correlated_noise(o['loc'].shape, s_r, gen))
        return o
    model.track = noisy
    os.makedirs(out, exist_ok=True)
    try:
        with torch.no_grad():
            for name, frames, boxes in seqs:
                t = make_default_fixture.tracker(model, cfg)
                x, y, w, h = boxes[0]
                t.init(cv2.imread(frames[0]), [float(x), float(y), float(w), float(h)])
                lines = [f'{x},{y},{w},{h}']
                for f in frames[1:]:
                    lines.append(','.join('%.3f' % v for v in t.track(cv2.imread(f))['bbox']))
                with open(os.path.join(out, name + '.txt'), 'w') as fh:
                    fh.write('\n'.join(lines) + '\n')
    finally:
        del model.track


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument('--model', default=os.path.join(ROOT, 'models', 'default'))
    ap.add_argument('--exe', default=os.path.join(ROOT, 'target', 'release', 'spiketrack'))
    ap.add_argument('--data', default=data.data_dir())
    ap.add_argument('--work', default=os.path.join(ROOT, 'models', '.cache', 'hybrid'))
    ap.add_argument('--out', default=os.path.join(ROOT, 'models', '.cache', 'noise_study'))
    ap.add_argument('--scales', default='0,0.25,0.5,1')
    ap.add_argument('--seeds', default='0,1')
    ap.add_argument('--parts', default='cls,reg', help='the head outputs the noise is added to: cls, reg or both')
    ap.add_argument('--sequences', default=None, help='comma-separated subset of the validation split (a smoke)')
    ap.add_argument('--threads', type=int, default=1)
    ap.add_argument('--attribute', action='store_true',
                    help='only print where the error arises (backbone or head; no tracking)')
    a = ap.parse_args()
    torch.set_num_threads(a.threads)
    os.makedirs(a.work, exist_ok=True)
    model, cfg = make_default_fixture.load(a.model)
    if hasattr(model, 'fusion'):
        del model.fusion
    if a.attribute:
        print('| time-stepped part (the rest QCFS ANN) | cls logits error std | log reg error std |\n|---|---|---|')
        for k, (sc, sr) in attribution(model, cfg, a.work).items():
            print(f'| {k} | {sc:.3f} | {sr:.3f} |')
        return
    e_c, e_r, n_c, n_r = measured_error(model, cfg, a.work)
    names = json.load(open(os.path.join(ROOT, 'models', 'split.json')))['validation']
    if a.sequences:
        names = a.sequences.split(',')
    folder = evaluate.val_folder(a.out, names, a.data)
    seqs = [s for s in data.sequences(a.out) if s[0] in names]
    scales = [float(k) for k in a.scales.split(',')]
    seeds = [int(s) for s in a.seeds.split(',')]
    parts = set(a.parts.split(','))
    assert parts and parts <= {'cls', 'reg'}, f'--parts: cls and/or reg, not {a.parts}'
    s_c, s_r = (e_c if 'cls' in parts else 0.0), (e_r if 'reg' in parts else 0.0)
    runs = {}
    for k in scales:
        for seed in (seeds if k > 0 else [0]):
            name = f'k{k:g}_seed{seed}' if k > 0 else 'k0'
            track_all(model, cfg, seqs, os.path.join(a.out, name), k * s_c, k * s_r, seed)
            runs[name] = os.path.join(a.out, name)
            print('tracked', name, flush=True)
    scores = evaluate.score(a.exe, folder, runs, a.out)
    per = {n: {q['sequence']: q['otb']['auc'] for q in scores[n]['sequences']} for n in runs}
    lines = [f"Held-out error of the time-stepped SNN (T = {cfg['snn']['timesteps']}) against its ANN: "
             f"cls logits std {e_c:.3f} (neighbour correlation {n_c:.2f}), log reg std {e_r:.3f} ({n_r:.2f}); "
             f"noise added to: {' and '.join(sorted(parts))}.", '',
             '| noise (x the SNN error std) | seed | success AUC | vs noiseless: mean difference | 95 % bootstrap interval '
             '| sign-flip p | better / worse / tied |', '|---|---|---|---|---|---|---|']
    for n in runs:
        auc = scores[n]['otb_mean']['auc']
        if n == 'k0':
            lines.append(f'| 0 | - | {auc:.3f} | - | - | - | - |')
            continue
        c = paired.compare(per[n], per['k0'])
        k, seed = n[1:].split('_seed')
        lines.append(f"| {k} | {seed} | {auc:.3f} | {c['mean']:+.3f} | [{c['ci95'][0]:+.3f}, {c['ci95'][1]:+.3f}] | "
                     f"{paired.p_text(c['p_sign_flip'])} | {c['wins']} / {c['losses']} / {c['ties']} |")
    lines += ['', 'Success AUC per sequence:', '', '| sequence | ' + ' | '.join(runs) + ' |', '|---' * (len(runs) + 1) + '|']
    lines += [f'| {q} | ' + ' | '.join(f'{per[n].get(q, float("nan")):.3f}' for n in runs) + ' |' for q in sorted(names)]
    with open(os.path.join(a.out, 'noise_study.md'), 'w') as f:
        f.write('\n'.join(lines) + '\n')
    print('\n'.join(lines))


if __name__ == '__main__':
    main()
