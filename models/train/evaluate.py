#!/usr/bin/env python3
"""The model card's results table, measured in one run on the validation split (models/split.json).

    python models/train/evaluate.py [--model models/default.safetensors] [--out models/.cache/eval]

Runs, on the same frames from the same first ground-truth box:
  ours: ANN, the time-stepped SNN at each T of --timesteps (default: the shipped T), the layerwise SNN
  at T = the model's QCFS levels L (--schedule layerwise: the QCFS ANN evaluated with spike counts), and for a fusion
  model the RGB-only ablation (fusion switched off; plus a separately trained RGB-only model with
  --rgb-model), through `spiketrack track --json --output` (native release build, one thread);
  peers: OpenCV NanoTrack v2, CSRT and KCF (opencv-contrib-python; tests/bench/peers.py's settings).
Scores every result folder with `spiketrack eval --tracker NAME=DIR` (success AUC, precision@20) and
computes mean IoU here (same box convention: 0-based x, y, w, h). fps = frames / tracking time
(our per-frame `ms.total`; the peers' update time). Energy per frame from the `--json` op counts:
4.6 pJ x MACs + 0.9 pJ x (synaptic ACs + membrane updates). The validation sequences may live in
../shared/data/sequences or ../shared/data/train_extra/sequences (models/split.json).
Writes <out>/results.json and <out>/table.md (the table, the success AUC of every run on every
sequence, then each of our runs against our ANN and NanoTrack v2: the mean difference with its 95 %
bootstrap interval over sequences and sign-flip p-value, models/train/paired.py) and prints them. --sequences runs a subset of the split (a smoke).
--degrade dark,blur tracks the split's frames made harder (degrade.py: low light, motion blur along the
target's velocity), written once into <out>/sequences, so the motion source differences the degraded
frames; the table then also gives each run's mean over the real hard sequences (degrade.hard).
--flags passes more CLI flags to every run of ours (e.g. --flags=--motion=dvs).
"""
import argparse
import json
import os
import re
import subprocess
import sys
import time

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(os.path.dirname(HERE))
sys.path.insert(0, HERE)
import data  # noqa: E402
import paired  # noqa: E402


def iou(a, b):
    x1, y1 = np.maximum(a[:, 0], b[:, 0]), np.maximum(a[:, 1], b[:, 1])
    x2, y2 = np.minimum(a[:, 0] + a[:, 2], b[:, 0] + b[:, 2]), np.minimum(a[:, 1] + a[:, 3], b[:, 1] + b[:, 3])
    inter = np.clip(x2 - x1, 0, None) * np.clip(y2 - y1, 0, None)
    return inter / (a[:, 2] * a[:, 3] + b[:, 2] * b[:, 3] - inter)


def val_folder(out, names, root, degrade=None):
    """<out>/sequences: links to the split's sequences, or with `degrade` (kinds of degrade.degrade)
    degraded copies of them."""
    d = os.path.join(out, 'sequences')
    os.makedirs(d, exist_ok=True)
    if degrade:
        import degrade as dg
        for n in names:
            src = os.path.join(root, 'sequences', n)
            if not os.path.isdir(src):
                src = os.path.join(root, 'train_extra', 'sequences', n)
            _, frames, boxes = next(q for q in data.sequences(os.path.dirname(os.path.dirname(src))) if q[0] == n)
            dg.write_sequence(n, frames, boxes, os.path.join(src, 'groundtruth_rect.txt'), os.path.join(d, n), degrade)
        return d
    for n in os.listdir(d):  # an earlier run's links to other sequences (--sequences)
        if n not in names and os.path.islink(os.path.join(d, n)):
            os.unlink(os.path.join(d, n))
    for n in names:
        link = os.path.join(d, n)
        if not os.path.exists(link):
            src = os.path.join(root, 'sequences', n)
            if not os.path.isdir(src):
                src = os.path.join(root, 'train_extra', 'sequences', n)
            os.symlink(os.path.abspath(src), link)
    return d


def run_ours(exe, model, seqs, out, name, extra, reuse=False):
    d = os.path.join(out, name)
    os.makedirs(d, exist_ok=True)
    stats = os.path.join(d, 'stats.json')
    if reuse and os.path.exists(stats):
        return d, json.load(open(stats))
    frames, ms, macs, acs, upd, joules, spikes = 0, 0.0, 0, 0, 0, 0.0, 0
    for s in sorted(os.listdir(seqs)):
        # one thread: the fps of the tables are one-thread figures (the boxes are the same for any count)
        p = subprocess.run([exe, '--threads', '1', 'track', os.path.join(seqs, s), '--model', model, '--json',
                            '--output', os.path.join(d, s + '.txt')] + extra, capture_output=True, text=True, check=True)
        for line in p.stdout.splitlines():
            r = json.loads(line)
            if r['frame'] == 0:
                continue  # the init frame
            frames += 1
            ms += r['ms']['total']
            macs, acs, joules = macs + r['macs'], acs + r['acs'], joules + r['energy_j']
            upd += r.get('membrane_updates', 0)
            spikes += r.get('spikes', 0)
    r = {'fps': 1e3 * frames / ms, 'macs': macs / frames, 'acs': acs / frames,
         'membrane_updates': upd / frames, 'spikes': spikes / frames, 'joules': joules / frames, 'args': extra}
    json.dump(r, open(stats, 'w'))
    return d, r


def run_peers(seqs, weights, out):
    sys.path.insert(0, os.path.join(ROOT, 'tests', 'bench'))
    import peers  # the same constructors and settings as the benchmark's peers
    keys = {'OpenCV NanoTrack v2': 'nanotrack_v2', 'OpenCV CSRT': 'csrt', 'OpenCV KCF': 'kcf'}
    res = {}
    for label, make in peers.trackers(weights):
        d = os.path.join(out, keys[label])
        res[keys[label]] = (d, track_opencv(seqs, make, d))
    return res


def track_opencv(seqs, make, d):
    """An OpenCV tracker (`make()` builds one) over every sequence of `seqs` from its first
    ground-truth box (rounded to whole pixels), one thread: writes d/<sequence>.txt (the init box,
    then one box a frame) and returns {'fps': frames / update time}."""
    import cv2
    cv2.setNumThreads(1)
    os.makedirs(d, exist_ok=True)
    n, t = 0, 0.0
    for s in sorted(os.listdir(seqs)):
        _, frames, boxes = next(q for q in data.sequences(os.path.dirname(seqs)) if q[0] == s)
        tr = make()
        x, y, w, h = boxes[0]
        init = (int(round(x)), int(round(y)), int(round(w)), int(round(h)))
        tr.init(cv2.imread(frames[0]), init)
        lines = [','.join(str(v) for v in init)]
        for f in frames[1:]:
            img = cv2.imread(f)
            c = time.perf_counter()
            _, b = tr.update(img)
            t += time.perf_counter() - c
            n += 1
            lines.append(','.join('%.3f' % v for v in b))
        open(os.path.join(d, s + '.txt'), 'w').write('\n'.join(lines) + '\n')
    return {'fps': n / t}


def score(exe, seqs, dirs, out):
    args = [exe, 'eval', seqs, '--report', os.path.join(out, 'report')]
    for name, d in dirs.items():
        args += ['--tracker', f'{name}={d}']
    subprocess.run(args, check=True, capture_output=True)
    summary = json.load(open(os.path.join(out, 'report', 'otb', 'summary.json')))
    return {t['name']: t for t in summary}


def mean_iou(seqs, d):
    vals = []
    for s in sorted(os.listdir(seqs)):
        gt = data.read_boxes(os.path.join(seqs, s, 'groundtruth_rect.txt'))
        rows = [[float(v) for v in re.split(r'[,\t ]+', l.strip())] for l in open(os.path.join(d, s + '.txt')) if l.strip()]
        r = np.array(rows)
        n = min(len(r), len(gt))
        ok = (gt[:n, 2] > 0) & (gt[:n, 3] > 0)
        vals.append(iou(r[:n][ok], gt[:n][ok])[1:].mean())  # frames after the init frame, per sequence
    return float(np.mean(vals))


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument('--model', default=os.path.join(ROOT, 'models', 'default.safetensors'))
    ap.add_argument('--rgb-model', help='a separately trained RGB-only model (.safetensors)')
    ap.add_argument('--exe', default=os.path.join(ROOT, 'target', 'release', 'spiketrack'))
    ap.add_argument('--data', default=data.data_dir())
    ap.add_argument('--weights', default=os.path.join(ROOT, '..', 'shared', 'weights'))
    ap.add_argument('--out', default=os.path.join(ROOT, 'models', '.cache', 'eval'))
    ap.add_argument('--timesteps', default=None, help="comma-separated T of the time-stepped SNN (default: the model's)")
    ap.add_argument('--no-peers', action='store_true', help='skip the OpenCV peers')
    ap.add_argument('--only', default=None,
                    help='comma-separated subset of our runs: ann, snn (the time-stepped T of --timesteps), '
                         'layerwise, rgb_only (default: all)')
    ap.add_argument('--split', choices=['validation', 'test'], default='validation',
                    help="models/split.json's split to score: validation (tuned on) or test (whole source "
                         "repositories nothing else uses: score each shipped model on it once)")
    ap.add_argument('--sequences', default=None,
                    help='comma-separated subset of the split (a smoke; the table says which)')
    ap.add_argument('--degrade', default=None,
                    help='comma-separated kinds of degrade.py (dark, blur): track degraded copies of the frames')
    ap.add_argument('--flags', default='', help='more flags for every run of ours, split at "=" and "," (--flags=--motion=dvs)')
    ap.add_argument('--reuse', action='store_true',
                    help="keep our results of an earlier run in --out (each run's stats.json) instead of tracking again")
    a = ap.parse_args()
    split = json.load(open(os.path.join(ROOT, 'models', 'split.json')))
    names = split[a.split]
    if a.sequences:
        names = a.sequences.split(',')
        unknown = sorted(set(names) - set(split[a.split]))
        assert not unknown, f'not in the {a.split} split: {unknown}'
    seqs = val_folder(a.out, names, a.data, a.degrade.split(',') if a.degrade else None)
    flags = [v for v in re.split('[=,]', a.flags) if v]
    cfg = json.load(open(a.model[:-len('.safetensors')] + '.json'))
    T = cfg['snn']['timesteps']
    ts = [int(t) for t in a.timesteps.split(',')] if a.timesteps else [T]
    # the layerwise schedule is the QCFS ANN with spike counts at T = L (at most one spike a step)
    L = cfg['snn'].get('qcfs_levels') or T
    burst = cfg['snn'].get('neuron') == 'burst'
    runs = {'ours_ann': ('ann', ['--mode', 'ann'])}  # name: (kind for --only, flags)
    for t in ts:
        runs[f'ours_snn_t{t}'] = ('snn', ['--mode', 'snn', '--schedule', 'time_stepped', '--timesteps', str(t)])
    runs[f'ours_layerwise_t{L}'] = ('layerwise', ['--mode', 'snn', '--schedule', 'layerwise', '--timesteps', str(L)])
    if 'fusion' in cfg['architecture']:
        runs['ours_rgb_only_switch'] = ('rgb_only', ['--mode', 'ann', '--no-fusion'])
        for t in ts:  # the same switch on the shipped schedule
            runs[f'ours_snn_t{t}_no_fusion'] = ('snn_no_fusion', runs[f'ours_snn_t{t}'][1] + ['--no-fusion'])
    keep = set(a.only.split(',')) if a.only else {kind for kind, _ in runs.values()}
    runs = {n: args for n, (kind, args) in runs.items() if kind in keep}
    dirs, extra = {}, {}
    for name, args in runs.items():
        dirs[name], extra[name] = run_ours(a.exe, a.model, seqs, a.out, name, args + flags, a.reuse)
    if a.rgb_model:
        dirs['ours_rgb_only_trained'], extra['ours_rgb_only_trained'] = run_ours(a.exe, a.rgb_model, seqs, a.out, 'ours_rgb_only_trained', ['--mode', 'ann'])
    if not a.no_peers:
        for name, (d, e) in run_peers(seqs, a.weights, a.out).items():
            dirs[name], extra[name] = d, e
    scores = score(a.exe, seqs, dirs, a.out)
    label = {'ours_ann': 'spiketrack ANN (QCFS' + (', fusion)' if 'fusion' in cfg['architecture'] else ')'),
             f'ours_layerwise_t{L}': f'spiketrack SNN, layerwise, T = {L}',
             'ours_rgb_only_switch': 'spiketrack ANN, fusion switched off',
             'ours_rgb_only_trained': 'spiketrack ANN, trained RGB-only', 'nanotrack_v2': 'OpenCV NanoTrack v2',
             'csrt': 'OpenCV CSRT', 'kcf': 'OpenCV KCF'}
    for t in ts:
        # burst neurons of L levels on T != L steps: bursts of up to L / T spikes a step on average
        label[f'ours_snn_t{t}'] = f'spiketrack SNN, time-stepped, T = {t}' + (f' (L = {L})' if burst and t != L else '')
        label[f'ours_snn_t{t}_no_fusion'] = label[f'ours_snn_t{t}'] + ', fusion switched off'
    rows, results = [], {}
    for name in dirs:
        m = scores[name]['otb_mean']
        per = {q['sequence']: q['otb']['auc'] for q in scores[name]['sequences']}
        r = {'auc': m['auc'], 'precision_20': m['precision_20'], 'mean_iou': mean_iou(seqs, dirs[name]), **extra[name],
             'auc_per_sequence': per}
        results[name] = r
        e = (f"{r['macs'] / 1e6:.1f} M / {r['acs'] / 1e6:.1f} M / {r['membrane_updates'] / 1e6:.1f} M / "
             f"{r['joules'] * 1e3:.3f} mJ") if 'macs' in r else '-'
        rows.append(f"| {label[name]} | {r['auc']:.3f} | {r['precision_20']:.3f} | {r['mean_iou']:.3f} | {r['fps']:.0f} | {e} |")
    frames = sum(len(os.listdir(os.path.join(seqs, s, 'img'))) for s in names)
    what = f'{a.split.capitalize()} split' if names == split[a.split] else f'A subset of the {a.split} split'
    if a.degrade:
        import degrade as dg
        what += f' degraded ({a.degrade}: degrade.py, gamma {dg.GAMMA}, noise {dg.SIGMA}, blur cap {dg.BLUR_CAP} px)'
    if flags:
        what += f" (our runs with {' '.join(flags)})"
    import degrade as dg
    hard = dg.hard(names, a.data)
    for n in dirs:  # the mean over the real hard sequences of these
        results[n]['auc_hard'] = float(np.mean([results[n]['auc_per_sequence'][q] for q in hard])) if hard else None
    hard_rows = ([f'Mean success AUC over the {len(hard)} hard sequences (degrade.HARD_RULE: {", ".join(hard)}):', '']
                 + [f"- {label[n]}: {results[n]['auc_hard']:.3f}" for n in dirs] + ['']) if hard else []
    # success AUC per sequence, one column per run (a paired comparison: which sequences moved)
    per_seq = ['| sequence | ' + ' | '.join(label[n] for n in dirs) + ' |', '|---' * (len(dirs) + 1) + '|']
    per_seq += [f'| {q} | ' + ' | '.join(f"{results[n]['auc_per_sequence'].get(q, float('nan')):.3f}" for n in dirs) + ' |'
                for q in sorted(names)]
    # how sure each difference of mean AUC is (paired.py: bootstrap over sequences, sign-flip test)
    diffs = paired.rows(results, label, ['ours_ann', 'nanotrack_v2'])
    table = '\n'.join([f"{what}: {len(names)} sequences, {frames} frames ({', '.join(names)}).", '',
                       '| tracker | success AUC | precision@20 | mean IoU | fps | MACs / ACs / membrane updates / energy per frame |',
                       '|---|---|---|---|---|---|'] + rows + [''] + hard_rows + ['Success AUC per sequence:', ''] + per_seq
                      + ['', 'Paired differences of success AUC over the same sequences (models/train/paired.py):', '']
                      + diffs)
    json.dump({'model': cfg['name'], 'results': results, 'split': a.split, a.split: names, 'degrade': a.degrade,
               'flags': flags, 'hard': hard},
              open(os.path.join(a.out, 'results.json'), 'w'), indent=1)
    open(os.path.join(a.out, 'table.md'), 'w').write(table + '\n')
    print(table)


if __name__ == '__main__':
    main()
