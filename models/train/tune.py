#!/usr/bin/env python3
"""Grid search of the tracker hyper-parameters (penalty_k, window_influence, lr) on the validation
split, for the shipped model in its shipped mode (SNN at its T), with `spiketrack eval`.

    cargo build --release -p spiketrack-cli && python3 models/train/tune.py [--model models/default.safetensors]

Each candidate is the model's JSON with the three values replaced, beside a link to its weights
(models/.cache/tune/<id>/), scored by success AUC over the validation sequences (models/split.json,
the folder evaluate.py links). Writes models/.cache/tune/results.json and prints a markdown table
sorted by AUC. It chooses nothing: the choice and its reason go into the model's JSON by hand.
"""
import argparse
import itertools
import json
import os
import subprocess
import sys

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(os.path.dirname(HERE))
sys.path.insert(0, HERE)
import data  # noqa: E402
from evaluate import val_folder  # noqa: E402

GRID = {
    'penalty_k': [0.10, 0.148, 0.20],
    'window_influence': [0.35, 0.462, 0.55],
    'lr': [0.30, 0.39, 0.50],
}


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument('--model', default=os.path.join(ROOT, 'models', 'default.safetensors'))
    ap.add_argument('--exe', default=os.path.join(ROOT, 'target', 'release', 'spiketrack'))
    ap.add_argument('--data', default=data.data_dir())
    ap.add_argument('--out', default=os.path.join(ROOT, 'models', '.cache', 'tune'))
    a = ap.parse_args()
    split = json.load(open(os.path.join(ROOT, 'models', 'split.json')))
    seqs = val_folder(a.out, split['validation'], a.data)
    base = json.load(open(os.path.splitext(a.model)[0] + '.json'))
    rows = []
    keys = list(GRID)
    total = len(list(itertools.product(*GRID.values())))
    for k, vals in enumerate(itertools.product(*(GRID[n] for n in keys))):
        d = os.path.join(a.out, f'c{k:02d}')
        os.makedirs(d, exist_ok=True)
        cfg = json.loads(json.dumps(base))
        cfg['tracker'].update(dict(zip(keys, vals)))
        json.dump(cfg, open(os.path.join(d, 'model.json'), 'w'), indent=1)
        w = os.path.join(d, 'model.safetensors')
        if not os.path.exists(w):
            os.symlink(os.path.abspath(a.model), w)
        subprocess.run([a.exe, 'eval', seqs, '--protocol', 'otb', '--model', w, '--report', os.path.join(d, 'report')],
                       check=True, capture_output=True)
        s = json.load(open(os.path.join(d, 'report', 'otb', 'summary.json')))[0]
        m = s['otb_mean']
        rows.append({**dict(zip(keys, vals)), 'auc': m['auc'], 'precision': m['precision_20']})
        print(f'{k + 1}/{total} {dict(zip(keys, vals))}: AUC {m["auc"]:.3f}', file=sys.stderr, flush=True)
    json.dump(rows, open(os.path.join(a.out, 'results.json'), 'w'), indent=1)
    print('| penalty_k | window_influence | lr | success AUC | precision@20 |\n|---|---|---|---|---|')
    for r in sorted(rows, key=lambda r: -r['auc']):
        print(f"| {r['penalty_k']} | {r['window_influence']} | {r['lr']} | {r['auc']:.3f} | {r['precision']:.3f} |")


if __name__ == '__main__':
    main()
