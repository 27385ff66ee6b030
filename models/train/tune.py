#!/usr/bin/env python3
"""Tunes the tracker hyper-parameters (penalty_k, window_influence, lr) of a model on the validation
split with the Rust tracker (`spiketrack eval`), coordinate-wise over a small grid, or over every
combination of it with --full.

    python models/train/tune.py models/.cache/train/export.safetensors -o models/.cache/tuned.json
    python models/train/tune.py models/default.safetensors --full --mode snn \
        --grid '{"penalty_k": [0.10, 0.148, 0.20], "window_influence": [0.35, 0.462, 0.55], "lr": [0.30, 0.39, 0.50]}'

Prints every trial's mean AUC and, at the end, a markdown table of the trials sorted by AUC; with -o
writes the best values as JSON (for train.py export --tracker). Only these three are tuned; nothing
else is fitted to the validation set.
"""
import argparse
import itertools
import json
import os
import shutil
import subprocess
import sys
import tempfile

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(os.path.dirname(HERE))
sys.path.insert(0, HERE)
import data  # noqa: E402
import evaluate  # noqa: E402

GRID = {'penalty_k': [0.05, 0.15, 0.3], 'window_influence': [0.3, 0.45, 0.6], 'lr': [0.25, 0.35, 0.5]}


def auc(exe, model, cfg, seqs, tmp, mode):
    d = tempfile.mkdtemp(dir=tmp)
    os.symlink(os.path.abspath(model), os.path.join(d, 'm.safetensors'))
    json.dump(cfg, open(os.path.join(d, 'm.json'), 'w'))
    p = subprocess.run([exe, 'eval', seqs, '--model', os.path.join(d, 'm.safetensors'), '--mode', mode,
                        '--report', os.path.join(d, 'report')], capture_output=True, text=True, check=True)
    s = json.load(open(os.path.join(d, 'report', 'otb', 'summary.json')))
    shutil.rmtree(d)
    del p
    return s[0]['otb_mean']['auc'], s[0]['otb_mean']['precision_20']


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument('model')
    ap.add_argument('-o', '--out', help='write the best values here (JSON)')
    ap.add_argument('--mode', default='ann', choices=['ann', 'snn'], help='tracker mode (snn: at the model T)')
    ap.add_argument('--full', action='store_true', help='every combination of the grid, not coordinate-wise')
    ap.add_argument('--grid', type=json.loads, default=GRID, help='the grid as JSON {name: [values]}')
    ap.add_argument('--exe', default=os.path.join(ROOT, 'target', 'release', 'spiketrack'))
    ap.add_argument('--data', default=data.data_dir())
    ap.add_argument('--work', default=os.path.join(ROOT, 'models', '.cache', 'tune'))
    ap.add_argument('--rounds', type=int, default=1)
    a = ap.parse_args()
    split = json.load(open(os.path.join(ROOT, 'models', 'split.json')))
    os.makedirs(a.work, exist_ok=True)
    seqs = evaluate.val_folder(a.work, split['validation'], a.data)
    cfg = json.load(open(a.model[:-len('.safetensors')] + '.json'))
    best = {k: cfg['tracker'][k] for k in GRID}
    seen = {}

    def trial(p):
        key = tuple(sorted(p.items()))
        if key not in seen:
            c = json.loads(json.dumps(cfg))
            c['tracker'].update(p)
            seen[key] = auc(a.exe, a.model, c, seqs, a.work, a.mode)
            print('tune', p, 'AUC %.4f' % seen[key][0], flush=True)
        return seen[key][0]
    score = trial(best)
    if a.full:
        names = list(a.grid)
        for values in itertools.product(*(a.grid[k] for k in names)):
            p = dict(best, **dict(zip(names, values)))
            s = trial(p)
            if s > score:
                best, score = p, s
    else:
        for _ in range(a.rounds):
            for k, values in a.grid.items():
                for v in values:
                    p = dict(best, **{k: v})
                    s = trial(p)
                    if s > score:
                        best, score = p, s
    if a.out:
        json.dump(best, open(a.out, 'w'), indent=1)
    print('tune: best', best, 'AUC %.4f' % score, f'({len(seen)} trials)')
    names = list(GRID)
    print('\n| ' + ' | '.join(names) + ' | success AUC | precision@20 |\n|' + '---|' * (len(names) + 2))
    for key, (u, p20) in sorted(seen.items(), key=lambda kv: -kv[1][0]):
        d = dict(key)
        print('| ' + ' | '.join(str(d[n]) for n in names) + f' | {u:.3f} | {p20:.3f} |')


if __name__ == '__main__':
    main()
