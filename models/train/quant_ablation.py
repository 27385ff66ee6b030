#!/usr/bin/env python3
"""Where QCFS quantisation costs tracking accuracy: the distilled float student under NanoTrack v2's
head (compose_ban.py's network, no fine-tuning), QCFS-calibrated with L levels everywhere but a chosen
set of sites, each variant tracked as an ANN by the engine on the validation split.

    python models/train/quant_ablation.py --work W [--out OUT]

W holds train.py's cache.npz and distil.pt (pipeline.py's first two stages). Each row is one model:
every QCFS site's per-channel thresholds calibrated as compose_ban.py does (the 99.9th percentile of
its input over 8 batches of training pairs, the head's capped at 6), `--levels` levels at the sites
whose QCFS module names match the row's `coarse` patterns (fnmatch) and `fine` levels at the others
(1024, the engine's most: the float network up to its clip values). No training anywhere, so a row
isolates what the quantisation of those sites costs. Scored by evaluate.py (--only ann --no-peers,
native, one thread) and compared paired with the float network (paired.py). Writes OUT/table.md.
Validation only: nothing here ships.
"""
import argparse
import fnmatch
import json
import os
import subprocess
import sys

import torch

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)
sys.path.insert(0, os.path.join(os.path.dirname(HERE), 'reference'))
import compose_ban  # noqa: E402
import data  # noqa: E402
import nets  # noqa: E402
import paired  # noqa: E402

REG = 'ban_head.bbox_pw_tower'
# (name, levels, coarse patterns (QCFS module names at `levels`), fine levels of the others)
ROWS = [('float', None, [], None),
        ('all sites at 16', 16, ['*'], 1024),
        ('the backbone at 16', 16, ['backbone*'], 1024),
        ('the head at 16', 16, ['ban_head*'], 1024),
        ('the cls tower at 16', 16, ['ban_head.cls*'], 1024),
        ('the reg tower at 16', 16, [REG + '*'], 1024),
        ('all at 16 but the last reg tower site', 16, ['backbone*', 'ban_head.cls*'] +
         [f'{REG}.{i}' for i in (3, 7, 11, 15, 19)], 1024),
        ('only the last reg tower site at 16', 16, ['backbone*', 'ban_head.cls*', f'{REG}.23'], 1024),
        ('all at 16, the last reg tower site at 64', 16, ['backbone*', 'ban_head.cls*'] +
         [f'{REG}.{i}' for i in (3, 7, 11, 15, 19)], 64),
        ('all at 8', 8, ['*'], 1024),
        ('all at 8, the last reg tower site at 64', 8, ['backbone*', 'ban_head.cls*'] +
         [f'{REG}.{i}' for i in (3, 7, 11, 15, 19)], 64)]


def build(work, weights, levels, coarse, fine):
    torch.manual_seed(0)
    model = compose_ban.build(argparse.Namespace(work=work, weights=weights, levels=levels))
    cfg = compose_ban.config('quant_ablation', levels)
    del cfg['architecture']['fusion']
    if levels is None:
        return model, cfg
    # compose_ban.py's calibration pairs (seed 3, no grey or dark pairs)
    compose_ban.calibrate(model, data.Pairs(os.path.join(work, 'cache.npz'), seed=3))
    nets.set_levels(model, levels)
    own = {site: fine for q, site in nets.all_sites(model).items()
           if not any(fnmatch.fnmatch(q, p) for p in coarse)}
    if own:
        cfg['snn']['site_levels'] = own
    return model, cfg


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument('--work', required=True)
    ap.add_argument('--out', default=os.path.join(HERE, '..', '.cache', 'quant_ablation'))
    ap.add_argument('--weights', default=os.path.join(HERE, '..', '..', '..', 'shared', 'weights'))
    ap.add_argument('--exe', default=None, help='the spiketrack binary for evaluate.py (default: its own)')
    a = ap.parse_args()
    os.makedirs(a.out, exist_ok=True)
    results, rows = {}, []
    for k, (label, levels, coarse, fine) in enumerate(ROWS):
        model, cfg = build(a.work, a.weights, levels, coarse, fine)
        base = os.path.join(a.out, f'row{k}')
        nets.export(model, cfg, base)
        ev = [sys.executable, os.path.join(HERE, 'evaluate.py'), '--model', base + '.safetensors', '--only', 'ann',
              '--no-peers', '--out', base + '_eval'] + (['--exe', a.exe] if a.exe else [])
        subprocess.run(ev, check=True, capture_output=True)
        r = json.load(open(os.path.join(base + '_eval', 'results.json')))['results']['ours_ann']
        results[f'ours_{k}'] = r
        rows.append((label, r))
        print(f"{label}: {r['auc']:.3f}", flush=True)
    labels = {f'ours_{k}': label for k, (label, *_) in enumerate(ROWS)}
    diffs = paired.rows({**{n: r for n, r in results.items() if n != 'ours_0'}, 'float': results['ours_0']},
                        {**labels, 'float': 'float'}, ['float'])
    table = '\n'.join(['| QCFS sites (the others at their fine levels; no training) | success AUC | precision@20 |',
                       '|---|---|---|'] + [f"| {l} | {r['auc']:.3f} | {r['precision_20']:.3f} |" for l, r in rows]
                      + ['', 'Paired against the float network (paired.py):', ''] + diffs)
    open(os.path.join(a.out, 'table.md'), 'w').write(table + '\n')
    print(table)


if __name__ == '__main__':
    main()
