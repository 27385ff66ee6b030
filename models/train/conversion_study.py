#!/usr/bin/env python3
"""The conversion methods for the time-stepped schedule, measured on held-out pairs (the model card's
"time-stepped conversion" table).

    python models/train/conversion_study.py [--model models/default] [--work models/.cache/hybrid]

Each row runs the shipped weights (or --model's) through models/reference/stepped.py's twin of the
engine's clock (membranes from v_init * theta, fire at >=, reset by subtraction, currents of step t
from the spikes of step t, readouts averaged over the steps) with one method changed, and scores the
readouts against NanoTrack v2's own outputs on pairs of the *validation* split's cache (models/split.json,
source-disjoint; built by hybrid.py: every third frame): loss = MSE(cls logits) + MSE(log reg
distances), the loss compose_ban.py, on_off.py and hybrid.py train on. The first row is the QCFS ANN
(= the layerwise schedule at T = L). The fusion module is left out (it learnt the identity, the
model card): the pairs' crops drive the stem directly. Rate = mean spikes (events) per neuron and step
over the firing sites of the search pass.

Methods: plain IF neurons at v_init = theta / 2 and 0; IF neurons with memory (signed neurons that
take back an earlier spike below 0, Wang et al. 2022; stepped.memory_steps); burst spikes (up to K
spikes per neuron and step, stepped.burst_steps); the readout averaged from a later step (a burn-in);
a take-back hysteresis (memory neurons that take a spike back only below -h theta: fewer events,
a study of the twin only).
Writes <work>/conversion_study.md and prints it.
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
import stepped  # noqa: E402

MODELS = os.path.dirname(HERE)

# (label, T, keyword arguments of stepped.track_steps)
ROWS = [
    ('plain IF, v_init = 0', 16, dict(v_init=0.0)),
    ('plain IF, v_init = theta/2', 8, {}),
    ('plain IF, v_init = theta/2', 16, {}),
    ('plain IF, v_init = theta/2', 32, {}),
    ('memory neurons (signed), v_init = theta/2', 8, dict(memory=True)),
    ('memory neurons (signed), v_init = theta/2', 16, dict(memory=True)),
    ('memory neurons (signed), v_init = theta/2', 32, dict(memory=True)),
    ('burst spikes K = 2', 16, dict(burst=2)),
    ('burst spikes K = 4', 16, dict(burst=4)),
    ('plain IF, readout from step 4', 16, dict(readout_from=4)),
    ('memory neurons, readout from step 4', 16, dict(memory=True, readout_from=4)),
    ('memory neurons, readout from step 8', 16, dict(memory=True, readout_from=8)),
    ('memory neurons, take-back below -theta/4', 16, dict(memory=True, take_back=0.25)),
    ('memory neurons, take-back below -theta/2', 16, dict(memory=True, take_back=0.5)),
    ('burst neurons: bursts to catch up, take-back deferred to the last step (exact after it)', 16,
     dict(memory=True, burst=0)),
    ('burst neurons taking back at once (exact tracking)', 16, dict(memory=True, burst=-1)),
]


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument('--model', default=os.path.join(MODELS, 'default'))
    ap.add_argument('--work', default=os.path.join(MODELS, '.cache', 'hybrid'))
    ap.add_argument('--weights', default=os.path.join(MODELS, '..', '..', 'shared', 'weights'))
    ap.add_argument('--batches', type=int, default=2, help='held-out batches of 8 pairs')
    ap.add_argument('--rows', default=None, help='comma-separated row numbers (default: all)')
    ap.add_argument('--threads', type=int, default=2)
    ap.add_argument('--steps', type=int, default=None, help="every row's T (default: the row's own)")
    a = ap.parse_args()
    torch.set_num_threads(a.threads)
    os.makedirs(a.work, exist_ok=True)
    va_cache = os.path.join(a.work, 'val.npz')
    if not os.path.exists(va_cache):
        hybrid.build_cache(hybrid.split()[1], va_cache, 3)
    model, cfg = make_default_fixture.load(a.model)
    if hasattr(model, 'fusion'):
        del model.fusion
    model.eval()
    ref = compose_ban.teacher(a)
    g = data.Pairs(va_cache, seed=1234)
    batches = [tuple(torch.from_numpy(v) for v in g.sample(8)[:4]) for _ in range(a.batches)]

    def loss(c, r, rc, rr):
        return float(hybrid.loss_fn(c, r, rc, rr))

    lines = ['| method | T | held-out loss | spikes per neuron and step |', '|---|---|---|---|']
    with torch.no_grad():
        refs = [ref(z, x) for z, _, x, _ in batches]
        ann = np.mean([loss(*model.ban_head(model.backbone(z), model.backbone(x)), *rr)
                       for (z, _, x, _), rr in zip(batches, refs)])
        lines.append(f'| QCFS ANN (= layerwise SNN at T = L) | - | {ann:.3f} | - |')
        print(lines[-1], flush=True)
        pick = range(len(ROWS)) if a.rows is None else [int(i) for i in a.rows.split(',')]
        for i in pick:
            label, T, kw = ROWS[i]
            T = a.steps or T
            kw = dict(kw)
            v_init = kw.pop('v_init', cfg['snn'].get('v_init', 0.5))
            t0, st = time.time(), stepped.Stats()
            ls = [loss(*stepped.track_steps(model, z, x, T, v_init, stats=(None, st), **kw), *rr)
                  for (z, _, x, _), rr in zip(batches, refs)]
            rate = float(torch.stack(st.rates).mean())
            lines.append(f'| {label} | {T} | {np.mean(ls):.3f} | {rate:.3f} |')
            print(lines[-1], f'({time.time() - t0:.0f} s)', flush=True)
    with open(os.path.join(a.work, 'conversion_study.md'), 'w') as f:
        f.write('\n'.join(lines) + '\n')


if __name__ == '__main__':
    main()
