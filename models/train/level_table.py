#!/usr/bin/env python3
"""The one table of a lowering: for each level L (T = L) that models/pipeline.py shipped and scored
(`--tables`), the network's QCFS ANN, its time-stepped and its layerwise SNN on the same split, from
the evaluate.py runs in <work>/<prefix><L>/ (--prefix: eval_burst for the pipeline's burst neurons,
eval with --neuron memory; test... in place of eval... with --split test): success AUC, P@20, the
paired difference (models/train/paired.py) of each SNN against its own ANN and against NanoTrack v2,
energy per search frame in the paper's FP32 convention (4.6 pJ a MAC, 0.9 pJ an AC or membrane
update: what the engine reports) and in an INT8 one (0.2 pJ a MAC, 0.03 pJ an AC or membrane
update; the same counts), events (spikes of either sign) per membrane update, i.e. per neuron and
step (from runs that record spikes), and fps natively, one thread (evaluate.py's per-frame
`ms.total`).

    python3 models/train/level_table.py --work ~/.cache/spiketrack/fewsteps-full --levels 16,8,4,3,2 \
        [--also 'eval_burst=SNN, time-stepped, burst neurons']
"""
import argparse
import json
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import paired  # noqa: E402

FP32 = (4.6e-12, 0.9e-12)
INT8 = (0.2e-12, 0.03e-12)


def energy(r, pj):
    """Joules per frame of run `r` under (MAC, AC) costs `pj`: MACs x MAC + (ACs + updates) x AC."""
    return r['macs'] * pj[0] + (r['acs'] + r['membrane_updates']) * pj[1]


def rate(r):
    """Events per membrane update of run `r` ('-' for the ANN or a run without a spike count)."""
    if not r.get('membrane_updates') or 'spikes' not in r:
        return '-'
    return f"{r['spikes'] / r['membrane_updates']:.3f}"


def table(work, levels, split='validation', also=(), prefix='eval'):
    head = ('| T = L | run | success AUC | P@20 | - its ANN (95 % CI, p) | - NanoTrack v2 (95 % CI, p) | '
            'MACs / ACs / updates (M) | energy FP32, mJ | energy INT8, mJ | x below its ANN (FP32 / INT8) | '
            'events per neuron and step | fps |')
    out = [head, '|' + '---|' * (head.count('|') - 1)]
    for lv in levels:
        d = os.path.join(work, f'{prefix}{lv}' if split == 'validation' else prefix.replace('eval', 'test', 1) + str(lv))
        res = json.load(open(os.path.join(d, 'results.json')))
        assert res['split'] == split, (d, res['split'])
        r = dict(res['results'])
        ann, nano = r['ours_ann'], r.get('nanotrack_v2')
        rows = [('ours_ann', 'ANN (QCFS)'), (f'ours_snn_t{lv}', 'SNN, time-stepped'),
                (f'ours_layerwise_t{lv}', 'SNN, layerwise')]
        for other_prefix, label in also:
            # another run of the same weights (e.g. another neuron model): its time-stepped row
            other = json.load(open(os.path.join(work, f'{other_prefix}{lv}', 'results.json')))
            assert other['split'] == split, (other_prefix, other['split'])
            r[f'{other_prefix}:{lv}'] = other['results'][f'ours_snn_t{lv}']
            rows.append((f'{other_prefix}:{lv}', label))
        for key, label in rows:
            if key not in r:
                continue
            x = r[key]

            def vs(b):
                if b is None or x is b:
                    return '-'
                c = paired.compare(x['auc_per_sequence'], b['auc_per_sequence'])
                return f"{c['mean']:+.3f} [{c['ci95'][0]:+.3f}, {c['ci95'][1]:+.3f}], {paired.p_text(c['p_sign_flip'])}"
            f32, i8 = energy(x, FP32), energy(x, INT8)
            ratio = f'{energy(ann, FP32) / f32:.2f} / {energy(ann, INT8) / i8:.2f}'
            out.append(f"| {lv} | {label} | {x['auc']:.3f} | {x['precision_20']:.3f} | {vs(ann)} | {vs(nano)} | "
                       f"{x['macs'] / 1e6:.1f} / {x['acs'] / 1e6:.1f} / {x['membrane_updates'] / 1e6:.1f} | "
                       f"{f32 * 1e3:.3f} | {i8 * 1e3:.4f} | {ratio} | {rate(x)} | {x['fps']:.0f} |")
    if nano is not None:
        out.append(f"| - | OpenCV NanoTrack v2 | {nano['auc']:.3f} | {nano['precision_20']:.3f} | | | | | | | | {nano['fps']:.0f} |")
    return '\n'.join(out) + '\n'


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument('--work', required=True)
    ap.add_argument('--levels', default='16,8,4')
    ap.add_argument('--split', choices=['validation', 'test'], default='validation')
    ap.add_argument('--also', action='append', default=[], metavar='PREFIX=LABEL',
                    help='also the time-stepped row of <work>/<PREFIX><L>/ (the same weights run another way, '
                         'e.g. eval_burst=SNN, time-stepped, burst neurons), labelled LABEL')
    ap.add_argument('--prefix', default='eval',
                    help="the runs' folders, <work>/<prefix><L>/ (pipeline.py: eval_burst, or eval with --neuron memory)")
    a = ap.parse_args()
    also = [tuple(x.split('=', 1)) for x in a.also]
    print(table(os.path.expanduser(a.work), [int(v) for v in a.levels.split(',')], a.split, also, a.prefix), end='')


if __name__ == '__main__':
    main()
