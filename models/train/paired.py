#!/usr/bin/env python3
"""Paired comparison of two trackers over the same sequences: how sure is a difference of mean AUC?

A validation split of 16 sequences is small, and one lost target moves its mean by ~0.03. For two
runs A and B scored on the same sequences, with per-sequence success AUCs a_i and b_i and
differences d_i = a_i - b_i (i = 1..n), this gives:
  * the mean difference mean(d) (= the difference of the two mean AUCs: the OTB mean is the
    unweighted mean over sequences);
  * a 95 % percentile bootstrap interval over sequences: mean(d*) over `reps` resamples d* of the
    n sequences drawn with replacement (seeded), its 2.5th and 97.5th percentiles (what the mean
    difference could be on another set of sequences like these);
  * the two-sided sign-flip (paired permutation) p-value of "no difference": the share of the 2^n
    sign vectors e in {-1, 1}^n with |mean(e d)| >= |mean(d)| (exact up to n = 20, else `reps`
    random sign vectors);
  * how many sequences A wins, loses and ties (|d_i| < 5e-4, below the tables' rounding).

    python3 models/train/paired.py RESULTS.json [--against ours_ann] [--reps 10000]
    python3 models/train/paired.py --pair A/results.json:ours_snn_t16 B/results.json:ours_snn_t16

reads evaluate.py's results.json and compares each of our runs with our ANN (and with OpenCV NanoTrack v2
when it ran), or (--pair) one run of one results.json with one of another, e.g. two models'
time-stepped runs; evaluate.py writes the first table under its results. tests/metrics/paired_check.py checks
the numbers against scipy.stats (bootstrap, permutation_test).
"""
import argparse
import json

import numpy as np

TIE = 5e-4
EXACT_MAX = 20


def sign_flip_p(d, reps=10000, seed=0):
    """Two-sided paired permutation p-value of mean(d) = 0 (exact for len(d) <= EXACT_MAX)."""
    d = np.asarray(d, dtype=np.float64)
    n = len(d)
    if n == 0:
        return float('nan')
    obs = abs(d.mean())
    tol = 1e-12 * max(1.0, obs)
    if n <= EXACT_MAX:
        hits, total, chunk = 0, 1 << n, 1 << 16
        bits = np.arange(n, dtype=np.int64)
        for start in range(0, total, chunk):
            k = np.arange(start, min(total, start + chunk), dtype=np.int64)
            signs = 1.0 - 2.0 * ((k[:, None] >> bits[None, :]) & 1)
            hits += int((np.abs(signs @ d) / n >= obs - tol).sum())
        return hits / total
    rng = np.random.default_rng(seed)
    signs = rng.choice([-1.0, 1.0], size=(reps, n))
    # the observed signs count as one draw (a valid Monte Carlo p-value is never 0)
    return (1 + int((np.abs(signs @ d) / n >= obs - tol).sum())) / (reps + 1)


def bootstrap_ci(d, reps=10000, seed=0, level=0.95):
    """Percentile bootstrap interval of mean(d) over resamples of the n items with replacement."""
    d = np.asarray(d, dtype=np.float64)
    n = len(d)
    if n == 0:
        return float('nan'), float('nan')
    rng = np.random.default_rng(seed)
    means = d[rng.integers(0, n, size=(reps, n))].mean(axis=1)
    lo, hi = np.percentile(means, [50 * (1 - level), 50 * (1 + level)])
    return float(lo), float(hi)


def compare(a, b, reps=10000, seed=0):
    """A against B: `a`, `b` map sequence -> AUC; only the sequences both scored are compared."""
    common = sorted(set(a) & set(b))
    d = np.array([a[s] - b[s] for s in common], dtype=np.float64)
    lo, hi = bootstrap_ci(d, reps, seed)
    return {'n': len(common), 'mean': float(d.mean()) if len(d) else float('nan'), 'ci95': [lo, hi],
            'p_sign_flip': sign_flip_p(d, reps, seed), 'wins': int((d >= TIE).sum()),
            'losses': int((d <= -TIE).sum()), 'ties': int((np.abs(d) < TIE).sum())}


def p_text(p):
    """A p-value for the tables: 3 decimals, or 2 significant digits below 0.001."""
    return f'{p:.3f}' if p >= 1e-3 else f'{p:.1e}'


def rows(results, labels, against, reps=10000):
    """Markdown rows: each of our runs in `results` (name -> {'auc_per_sequence': ...}; ours are
    named `ours_*`) against each run named in `against` that ran."""
    out = ['| A | B | mean AUC difference A - B | 95 % bootstrap interval | sign-flip p | A better / worse / tied |',
           '|---|---|---|---|---|---|']
    for base in against:
        if base not in results:
            continue
        for name, r in results.items():
            if name == base or not name.startswith('ours_'):
                continue
            c = compare(r['auc_per_sequence'], results[base]['auc_per_sequence'], reps)
            out.append(f"| {labels.get(name, name)} | {labels.get(base, base)} | {c['mean']:+.3f} | "
                       f"[{c['ci95'][0]:+.3f}, {c['ci95'][1]:+.3f}] | {p_text(c['p_sign_flip'])} | "
                       f"{c['wins']} / {c['losses']} / {c['ties']} |")
    return out


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument('results', nargs='?', help="evaluate.py's results.json")
    ap.add_argument('--against', default='ours_ann,nanotrack_v2',
                    help='comma-separated runs every other run is compared with')
    ap.add_argument('--pair', nargs=2, metavar=('A.json:RUN', 'B.json:RUN'),
                    help='compare one run of one results.json with one run of another (two models)')
    ap.add_argument('--reps', type=int, default=10000)
    a = ap.parse_args()
    if a.pair:
        runs = []
        for spec in a.pair:
            path, _, run = spec.rpartition(':')
            res = json.load(open(path))
            runs.append((f"{res.get('model', path)} {run}", res['results'][run]))
        results = {'ours_a': runs[0][1], 'ours_b': runs[1][1]}
        print('\n'.join(rows(results, {'ours_a': runs[0][0], 'ours_b': runs[1][0]}, ['ours_b'], a.reps)))
        return
    if not a.results:
        ap.error('give a results.json, or --pair')
    results = json.load(open(a.results))['results']
    print('\n'.join(rows(results, {}, a.against.split(','), a.reps)))


if __name__ == '__main__':
    main()
