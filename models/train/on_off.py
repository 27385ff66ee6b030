#!/usr/bin/env python3
"""ON/OFF spiking of the default model's linear values: the shipped network (--base) with a pair of IF
populations (one driven by x, one by -x: mobilenet_v3.QCFS(signed=True)) at every value that no ReLU
follows: each backbone block's output (MobileNet's linear bottlenecks, residual included), the head's
conv_kernel / conv_search outputs and each tower depthwise output. Then every convolution but the
stem, the first depthwise conv of each tower and the fusion takes spikes in the SNN, so its
operations are accumulations (ACs) instead of multiply-accumulates.

    python models/train/on_off.py --work models/.cache/train_kd --steps 800 -o models/.cache/on_off16

The new pairs get one threshold per channel (the 99.9th percentile of |x| on training pairs) and L =
the base model's levels (or --levels: a base that has the pairs already is taken on to fewer levels); then the whole network (all blocks, the head; BN statistics kept, the
fusion frozen) is fine-tuned so that its cls logits and log-reg maps match NanoTrack v2's own on
training pairs (compose_ban.py's loss), or with --target float those of the float network being
converted (compose_ban.target), with thresholds learning at 5e-3 and weights at --lr. With
--rate-reg lambda the loss gains sparsify.py's penalty on the search pass's expected synaptic ACs,
lambda ACs(x) / ACs_0 (each site's events at the levels it is trained at, times its fan-out; ACs_0
the base's on the first held-out batch), so that the stage trades fit for fewer events on the full
teacher cache rather than on sparsify.py's small calibration cache.
Seeded; resumes from <work>/<the output's name>.pt (e.g. -o W/on_off4_model: W/on_off4_model.pt).
"""
import argparse
import os
import sys

import numpy as np
import torch
from safetensors import safe_open

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)
sys.path.insert(0, os.path.join(os.path.dirname(HERE), 'reference'))
import compose_ban  # noqa: E402
import data  # noqa: E402
import make_default_fixture  # noqa: E402
import mobilenet_v3  # noqa: E402
import nets  # noqa: E402
import sparsify  # noqa: E402
import train  # noqa: E402


def forward(model, z, zm, x, xm, cost=None):
    """Fusion (frozen; when the model has one), backbone, NanoTrack's head: (cls logits, reg
    distances). With a `sparsify.SpikeCost`, it records the search pass (the template's features
    run once per sequence)."""
    if hasattr(model, 'fusion'):
        with torch.no_grad():
            z, _ = model.fusion(z, zm)
            x, _ = model.fusion(x, xm)
    zf = model.backbone(z)
    if cost is not None:
        cost.on = True
    try:
        return model.ban_head(zf, model.backbone(x))
    finally:
        if cost is not None:
            cost.on = False


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument('--work', default=os.path.join(HERE, '..', '.cache', 'train_kd'))
    ap.add_argument('--base', default=os.path.join(HERE, '..', 'default'))
    ap.add_argument('--weights', default=os.path.join(HERE, '..', '..', '..', 'shared', 'weights'))
    ap.add_argument('--steps', type=int, default=800)
    ap.add_argument('--batch', type=int, default=16)
    ap.add_argument('--lr', type=float, default=1e-4)
    ap.add_argument('--levels', type=int, default=None,
                    help="QCFS levels L = the shipped T (default: the base model's); the thresholds keep their meaning (the clip value)")
    ap.add_argument('--site-levels', action='append', default=[], metavar='PATTERN=L',
                    help='QCFS levels of the sites whose module names match the fnmatch PATTERN (e.g. '
                         '"ban_head.bbox*=4"; repeatable; the JSON\'s snn.site_levels, by engine site name)')
    ap.add_argument('--grey', type=float, default=0.0, help='probability of a grey training pair')
    ap.add_argument('--dark', type=float, default=0.0, help='probability of a low-light training pair')
    ap.add_argument('--held-out', default=None,
                    help='a pre-crop cache of other sequences (e.g. hybrid.py --build-cache val.npz) for the held-out loss '
                         '(default: the training cache with another seed)')
    ap.add_argument('--target', choices=compose_ban.TARGETS, default='teacher',
                    help="what the fine-tuning matches: NanoTrack v2, or the float student of <work>/distil.pt under its head")
    ap.add_argument('--rate-reg', type=float, default=0.0,
                    help="lambda of the penalty on the search pass's expected ACs / the base's (sparsify.py's; 0: none)")
    ap.add_argument('--seed', type=int, default=0)
    ap.add_argument('--calibrate', type=int, default=8, help='batches of 8 training pairs for the threshold calibration')
    ap.add_argument('--threads', type=int, default=2)
    ap.add_argument('--name', default='spiketrack_nanoban_onoff')
    ap.add_argument('-o', '--out', required=True)
    a = ap.parse_args()
    torch.set_num_threads(a.threads)
    torch.manual_seed(a.seed)
    os.makedirs(a.work, exist_ok=True)
    model, cfg = make_default_fixture.load(a.base, on_off=True)
    levels = a.levels or cfg['snn']['qcfs_levels']
    cfg['snn']['qcfs_levels'] = cfg['snn']['timesteps'] = levels
    pairs = data.Pairs(os.path.join(a.work, 'cache.npz'), seed=a.seed + 6, grey=a.grey, dark=a.dark)
    shipped = set(safe_open(a.base + '.safetensors', 'pt').keys())
    # the pairs the base does not have yet (all of them, from the default; none from an ON/OFF base)
    new = {q: s for q, s in nets.on_off_sites(model).items() if 'snn.threshold.' + s not in shipped}
    mods = dict(model.named_modules())
    # the checkpoint is the output's (two runs at the same level into different outputs keep apart)
    name = os.path.basename(a.out)
    ck_path = os.path.join(a.work, name + '.pt')
    if not new:
        pass
    elif os.path.exists(ck_path):  # per-channel thetas: shape them as the checkpoint has them
        sd = torch.load(ck_path, map_location='cpu', weights_only=False)['modules']['model']
        for q in new:
            mods[q].per_channel(sd[q + '.theta'].numel())
    else:
        def run():
            with torch.no_grad():
                for _ in range(a.calibrate):
                    forward(model, *(torch.from_numpy(v) for v in pairs.sample(8)[:4]))
        mobilenet_v3.calibrate_per_channel(model, run, only=lambda n, m: n in new)
    nets.set_levels(model, levels)
    # the base's own site levels stay
    own = compose_ban.site_levels(model, a.site_levels, cfg['snn'].get('site_levels'))
    if own:
        cfg['snn']['site_levels'] = own
    ref = compose_ban.target(a)
    for p in (model.fusion.parameters() if hasattr(model, 'fusion') else ()):
        p.requires_grad = False
    thetas = [p for n, p in model.named_parameters() if n.endswith('.theta')]
    rest = [p for n, p in model.named_parameters() if p.requires_grad and not n.endswith('.theta')]
    for p in thetas:
        p.requires_grad = True
    st = train.Stage(name, a.work, {'model': model}, [{'params': rest, 'lr': a.lr}, {'params': thetas, 'lr': 5e-3}],
                     a.steps, a.lr)
    rng = np.random.default_rng(a.seed + 6)

    def held_pairs():
        """The held-out pairs, drawn in the same order on every call."""
        return data.Pairs(a.held_out or os.path.join(a.work, 'cache.npz'), seed=1234)

    def evaluate():
        model.eval()
        g = held_pairs()
        with torch.no_grad():
            tot = 0.0
            for _ in range(4):
                z, zm, x, xm = (torch.from_numpy(v) for v in g.sample(8)[:4])
                rc, rr = ref(z, x)
                c, r = forward(model, z, zm, x, xm)
                tot += float(train.head_loss(c, r, rc, rr))
        return tot / 4
    cost, acs0 = None, 1.0
    if a.rate_reg:
        cost = sparsify.SpikeCost(model)
        g = held_pairs()
        with torch.no_grad():
            forward(model, *(torch.from_numpy(v) for v in g.sample(8)[:4]), cost=cost)  # the fan-out map
        cost.mapped()
        acs0 = float(cost.total())

    def held_acs():
        """The expected search-pass ACs per crop on the held-out batches, relative to ACs_0."""
        model.eval()
        g = held_pairs()
        with torch.no_grad():
            for _ in range(4):
                forward(model, *(torch.from_numpy(v) for v in g.sample(8)[:4]), cost=cost)
            return float(cost.total()) / 4 / acs0
    print(f'{name}: held-out loss before fine-tuning {evaluate():.4f}' +
          (f'; expected ACs {acs0 / 1e6:.1f} M a crop, held-out {held_acs():.3f} of that' if cost else ''), flush=True)

    def step(i):
        train.train_keeping_bn_statistics(model)
        z, zm, x, xm = (torch.from_numpy(v) for v in pairs.sample(a.batch)[:4])
        with torch.no_grad():
            rc, rr = ref(z, x)
        c, r = forward(model, z, zm, x, xm, cost=cost)
        fit = train.head_loss(c, r, rc, rr)
        loss = fit
        out = {'loss': fit.item()}
        if cost is not None:
            n = cost.total() / acs0  # per crop, relative to the base's
            loss = fit + a.rate_reg * n
            out['acs'] = n.item()
        st.opt.zero_grad()
        loss.backward()
        st.opt.step()
        return out
    st.run(step, rng)
    ratio = held_acs() if cost else None
    print(f'{name}: held-out loss after fine-tuning {evaluate():.4f}' +
          (f'; expected ACs {ratio:.3f} of the base' if cost else ''), flush=True)
    model.eval()
    base_name = cfg['name']
    cfg['name'] = a.name
    cfg['provenance'] = dict(cfg.get('provenance', {}))
    cfg['provenance']['on_off_base'] = f'{os.path.relpath(a.base)} ({base_name})'
    cfg['provenance']['on_off'] = 'models/train/on_off.py ' + ' '.join(sys.argv[1:])
    if cost:
        cfg['provenance']['on_off_expected_acs_ratio'] = round(ratio, 4)
    nets.export(model, cfg, a.out)
    print('wrote', a.out + '.json', a.out + '.safetensors', flush=True)


if __name__ == '__main__':
    main()
