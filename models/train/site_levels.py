#!/usr/bin/env python3
"""Where fewer QCFS levels cost the most: the held-out loss against NanoTrack v2 of one network with a
different number of levels per firing site (no training).

    python3 models/train/site_levels.py --base W/on_off8_model --work W/calib [--low 4] [--high 8]

The base network runs at --high levels everywhere, then with one group of sites (the backbone, the cls
branch, the reg branch, each block or tower stage) at --low, then with every site at --low: each row is
the loss of that mix on held-out pairs of the validation cache (<work>/val.npz, `conversion_study.py`'s;
the same batches for every row) and the fraction of the QCFS ANN's activations at the sites it lowers
(a proxy for the share of spikes a lower level saves). `--single` adds one row per site, `--mix` a row
per set of module-name patterns. Prints a Markdown table.
"""
import argparse
import fnmatch
import os
import sys

import torch
import torch.nn.functional as F

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)
sys.path.insert(0, os.path.join(os.path.dirname(HERE), 'reference'))
import compose_ban  # noqa: E402
import data  # noqa: E402
import make_default_fixture  # noqa: E402
import nets  # noqa: E402
from mobilenet_v3 import QCFS  # noqa: E402


def group_of(name):
    """A site's groups: the part (backbone / cls / reg) and its stage within it."""
    if name.startswith('backbone'):
        blk = name.split('.')[2] if name.split('.')[1] == 'features' else name.split('.')[1]
        return ['backbone', f'backbone block {blk}']
    branch = 'cls' if '.cls' in name else 'reg'
    out = [branch]
    for part in name.split('.'):
        if part.isdigit():
            out.append(f'{branch} stage {part}')
            break
    return out


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument('--base', required=True)
    ap.add_argument('--work', required=True, help="conversion_study.py's work directory (val.npz)")
    ap.add_argument('--weights', default=os.path.join(HERE, '..', '..', '..', 'shared', 'weights'))
    ap.add_argument('--low', type=int, default=4)
    ap.add_argument('--high', type=int, default=8)
    ap.add_argument('--batches', type=int, default=6)
    ap.add_argument('--single', action='store_true')
    ap.add_argument('--mix', action='append', default=[],
                    help='one more row: the sites whose module names match any of these comma-separated fnmatch '
                         'patterns (e.g. "ban_head.bbox*,ban_head.corr_pw_reg.*"); repeatable')
    ap.add_argument('--threads', type=int, default=2)
    a = ap.parse_args()
    torch.set_num_threads(a.threads)
    model, _ = make_default_fixture.load(a.base)
    ref = compose_ban.teacher(a)
    g = data.Pairs(os.path.join(a.work, 'val.npz'), seed=1234)
    batches = [tuple(torch.from_numpy(v) for v in g.sample(8)[:4]) for _ in range(a.batches)]
    with torch.no_grad():
        refs = [ref(z, x) for z, _, x, _ in batches]
    mods = {n: m for n, m in model.named_modules() if isinstance(m, QCFS)}
    sizes = {}

    def hook(n):
        def f(_m, _i, out):
            sizes[n] = sizes.get(n, 0.0) + float(out.abs().sum())
        return f
    hs = [m.register_forward_hook(hook(n)) for n, m in mods.items()]

    def loss(low):
        for n, m in mods.items():
            m.levels = a.low if n in low else a.high
        tot = 0.0
        with torch.no_grad():
            for (z, _, x, _), (rc, rr) in zip(batches, refs):
                c, r = model.ban_head(model.backbone(z), model.backbone(x))
                tot += float(F.mse_loss(c, rc) + F.mse_loss(torch.log(r), torch.log(rr)))
        return tot / len(batches)
    base = loss(set())
    for h in hs:
        h.remove()
    total = sum(sizes.values())
    groups = {}
    for n in mods:
        for gname in group_of(n):
            groups.setdefault(gname, []).append(n)
    rows = [('none', set())] + [(k, set(v)) for k, v in groups.items()] + [('all', set(mods))]
    if a.single:
        rows += [(n, {n}) for n in mods]
    for mix in a.mix:
        pats = mix.split(',')
        rows.append((mix, {n for n in mods if any(fnmatch.fnmatch(n, p) for p in pats)}))
    print(f'| sites at L = {a.low} (the rest at {a.high}) | sites | held-out loss | + loss | activity share |')
    print('|---|---|---|---|---|')
    for name, low in rows:
        v = base if not low else loss(low)
        share = sum(sizes[n] for n in low) / total
        print(f'| {name} | {len(low)} | {v:.4f} | {v - base:+.4f} | {share:.2f} |', flush=True)


if __name__ == '__main__':
    main()
