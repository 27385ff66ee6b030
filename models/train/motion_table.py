#!/usr/bin/env python3
"""The motion branch's decision table: runs of evaluate.py (results.json) on clean and degraded
validation, each compared with a baseline run on the same frames, paired over sequences
(paired.compare): all 16 sequences and the hard ones (degrade.HARD_RULE), with each run's cost per
frame (MACs, ACs, membrane updates, energy; time per frame: `spiketrack bench`, evaluate.py's fps are
one busy machine's) and the issue's rule (models/MODEL_CARD.md):

  carry the motion branch in the default iff  degraded AUC lift >= 0.02,  clean AUC loss <= 0.005,
  energy per frame <= 1.15x the baseline's.

    python models/train/motion_table.py --base CLEAN.json:RUN,DEGRADED.json:RUN \\
        --run "label=CLEAN.json:RUN,DEGRADED.json:RUN" [--run ...] [--rule label]
"""
import argparse
import json

import paired

LIFT, LOSS, ENERGY = 0.02, 0.005, 1.15


def load(spec):
    path, _, run = spec.rpartition(':')
    res = json.load(open(path))
    return res['results'][run], res.get('hard') or []


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument('--base', required=True, help='CLEAN.json:RUN,DEGRADED.json:RUN of the baseline')
    ap.add_argument('--base-label', default='baseline')
    ap.add_argument('--run', action='append', required=True, help='LABEL=CLEAN.json:RUN,DEGRADED.json:RUN')
    ap.add_argument('--rule', default=None, help='the run (label) the rule decides on')
    a = ap.parse_args()
    base = [load(s) for s in a.base.split(',')]
    hard = base[0][1]
    out = ['| model | clean AUC (diff, 95 % CI, p) | degraded AUC (diff, 95 % CI, p) | hard, clean | hard, degraded '
           '| MACs / ACs / updates / energy per frame (clean) | energy ratio |', '|---|---|---|---|---|---|---|']

    def cell(r, b, subset=None):
        pa, pb = r['auc_per_sequence'], b['auc_per_sequence']
        if subset:
            pa, pb = {k: pa[k] for k in subset}, {k: pb[k] for k in subset}
        mean = sum(pa.values()) / len(pa)
        if r is b:
            return f'{mean:.3f}', None
        c = paired.compare(pa, pb)
        return (f"{mean:.3f} ({c['mean']:+.3f}, [{c['ci95'][0]:+.3f}, {c['ci95'][1]:+.3f}], "
                f"p {paired.p_text(c['p_sign_flip'])})"), c['mean']

    runs = [(a.base_label, base)] + [(s.rpartition('=')[0], [load(x) for x in s.rpartition('=')[2].split(',')]) for s in a.run]
    verdict = None
    for label, ((rc, _), (rd, _)) in runs:
        bc, bd = base[0][0], base[1][0]
        c, dc = cell(rc, bc)
        d, dd = cell(rd, bd)
        hc, _ = cell(rc, bc, hard)
        hd, _ = cell(rd, bd, hard)
        ratio = rc['joules'] / bc['joules']
        out.append(f"| {label} | {c} | {d} | {hc} | {hd} | {rc['macs'] / 1e6:.1f} M / {rc['acs'] / 1e6:.1f} M / "
                   f"{rc['membrane_updates'] / 1e6:.1f} M / {rc['joules'] * 1e3:.3f} mJ | {ratio:.3f} |")
        if label == a.rule:
            ok = dd >= LIFT and dc >= -LOSS and ratio <= ENERGY
            verdict = (f'rule for {label}: degraded lift {dd:+.3f} (>= {LIFT}: {dd >= LIFT}), clean change {dc:+.3f} '
                       f'(>= -{LOSS}: {dc >= -LOSS}), energy {ratio:.3f}x (<= {ENERGY}: {ratio <= ENERGY}) -> '
                       + ('the default carries it' if ok else 'not the default: models/fused/'))
    print(f'Hard sequences ({len(hard)}): {", ".join(hard)}')
    print()
    print('\n'.join(out))
    if verdict:
        print()
        print(verdict)


if __name__ == '__main__':
    main()
