"""Cross-check of models/train/paired.py (the validation tables' paired comparisons) against scipy.stats.

* the sign-flip p-value against `scipy.stats.permutation_test(..., permutation_type='samples',
  n_resamples=np.inf)` (an exact paired permutation test: every within-pair swap) on AUC-like data,
  to 1e-12; and for n = 21 (above the exact limit) the Monte Carlo value within 0.01 of scipy's exact one;
* the bootstrap interval against `scipy.stats.bootstrap(..., method='percentile')` on the same data
  (both Monte Carlo: within 0.004 at 40,000 resamples each);
* a constant shift: interval [s, s], p = 2 / 2^n, every sequence a win; equal runs: p = 1, all ties;
* `compare` on two maps with one sequence only in one of them compares the common ones.

Usage: python tests/metrics/paired_check.py   (numpy and scipy: the metrics venv of .ci/run)
"""
import os
import sys

import numpy as np
from scipy import stats

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), '..', '..', 'models', 'train'))
import paired  # noqa: E402


def mean_diff(x, y, axis=-1):
    return np.mean(x - y, axis=axis)


def main():
    rng = np.random.default_rng(7)
    for n in (5, 12, 16):
        b = rng.uniform(0.3, 0.9, n)
        a = np.clip(b + rng.normal(-0.02, 0.05, n), 0, 1)
        ours = paired.sign_flip_p(a - b)
        ref = stats.permutation_test((a, b), mean_diff, permutation_type='samples', n_resamples=np.inf,
                                     vectorized=True, alternative='two-sided').pvalue
        assert abs(ours - ref) < 1e-12, (n, ours, ref)
        lo, hi = paired.bootstrap_ci(a - b, reps=40000, seed=1)
        ci = stats.bootstrap((a - b,), np.mean, n_resamples=40000, method='percentile', confidence_level=0.95,
                             random_state=np.random.default_rng(2)).confidence_interval
        assert abs(lo - ci.low) < 4e-3 and abs(hi - ci.high) < 4e-3, (n, lo, hi, ci)
        print(f'paired_check: n = {n}: sign-flip p {ours:.4f} (scipy {ref:.4f}), '
              f'bootstrap [{lo:+.4f}, {hi:+.4f}] (scipy [{ci.low:+.4f}, {ci.high:+.4f}])')
    # above the exact limit: Monte Carlo against scipy's exact test
    n = paired.EXACT_MAX + 1
    b = rng.uniform(0.3, 0.9, n)
    a = b + rng.normal(0.01, 0.04, n)
    mc = paired.sign_flip_p(a - b, reps=40000, seed=3)
    ref = stats.permutation_test((a, b), mean_diff, permutation_type='samples', n_resamples=np.inf,
                                 vectorized=True, alternative='two-sided', batch=1 << 18).pvalue
    assert abs(mc - ref) < 0.01, (mc, ref)
    print(f'paired_check: n = {n} (Monte Carlo): p {mc:.4f} (scipy exact {ref:.4f})')
    # degenerate cases
    b = {f's{i}': 0.5 + 0.01 * i for i in range(10)}
    c = paired.compare({k: v + 0.03 for k, v in b.items()}, b)
    assert c['n'] == 10 and abs(c['mean'] - 0.03) < 1e-12, c
    assert all(abs(v - 0.03) < 1e-12 for v in c['ci95']), c
    assert abs(c['p_sign_flip'] - 2 / 2 ** 10) < 1e-15 and (c['wins'], c['losses'], c['ties']) == (10, 0, 0), c
    c = paired.compare(dict(b), {**b, 'only_in_b': 0.1})
    assert c['n'] == 10 and c['mean'] == 0 and c['p_sign_flip'] == 1 and c['ties'] == 10, c
    print('paired_check: ok')


if __name__ == '__main__':
    main()
