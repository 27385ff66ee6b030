#!/usr/bin/env python3
"""Tunes the tracker hyper-parameters (penalty_k, window_influence, lr) of a model on the validation
split with the Rust tracker (`spiketrack eval`, ANN mode), coordinate-wise over a small grid.

    python models/train/tune.py models/.cache/train/export.safetensors -o models/.cache/tuned.json

Writes the best values as JSON (for train.py export --tracker) and prints every trial's mean AUC.
Only these three are tuned; nothing else is fitted to the validation set.
"""
import argparse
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


def auc(exe, model, cfg, seqs, tmp):
    d = tempfile.mkdtemp(dir=tmp)
    os.symlink(os.path.abspath(model), os.path.join(d, 'm.safetensors'))
    json.dump(cfg, open(os.path.join(d, 'm.json'), 'w'))
    p = subprocess.run([exe, 'eval', seqs, '--model', os.path.join(d, 'm.safetensors'), '--mode', 'ann',
                        '--report', os.path.join(d, 'report')], capture_output=True, text=True, check=True)
    s = json.load(open(os.path.join(d, 'report', 'otb', 'summary.json')))
    shutil.rmtree(d)
    del p
    return s[0]['otb_mean']['auc']


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument('model')
    ap.add_argument('-o', '--out', required=True)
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
            seen[key] = auc(a.exe, a.model, c, seqs, a.work)
            print('tune', p, 'AUC %.4f' % seen[key], flush=True)
        return seen[key]
    score = trial(best)
    for _ in range(a.rounds):
        for k, values in GRID.items():
            for v in values:
                p = dict(best, **{k: v})
                s = trial(p)
                if s > score:
                    best, score = p, s
    json.dump(best, open(a.out, 'w'), indent=1)
    print('tune: best', best, 'AUC %.4f' % score, f'({len(seen)} trials)')


if __name__ == '__main__':
    main()
