#!/usr/bin/env python3
"""The paper's motion branch trained with the network it feeds: the RGB-DVS fusion (fusion_ref.py,
Algorithm 1's map cropped like the RGB crops) put in front of the shipped ANN (--base, the fewsteps
pipeline's on_off<L>_model) and trained jointly with the backbone's first --blocks blocks and
NanoTrack's head, towards NanoTrack v2's cls logits and log reg maps (on_off.py's loss), on pairs that
draw the hard training sequences --hard-weight times as often and, with probability --degraded, take
both crops and their motion maps from the degraded cache (frames darkened and motion-blurred before
Algorithm 1 differenced them: data.build_degraded_cache).

    python models/train/fuse_ban.py --work W --base W/on_off8_model --steps 300 -o W/motion8_model
    python models/train/fuse_ban.py --work W --build-cache                # W/degraded.npz only

The teacher sees the *clean* crops (the same window, colour jitter and blur): it is NanoTrack v2 on
what the camera would have seen in good light, the answer the student should recover from the dark,
blurred frame and its motion map. The teacher on the degraded crop would instead teach the student
NanoTrack's own failures there, and leave the motion branch nothing to add.

The fusion starts near the identity with live gradients: its channel attention's 1x1 conv has zero
weights and bias --init-bias (0.05), so both ReLUs pass gradient and the mask is 1 +- a few %. (With
bias 0 as well, nets.build's identity start, ReLU'(0) = 0 stops every gradient into the channel
attention: the mask stays exactly 1, which is what the earlier fusion learnt.)

--no-fusion trains the same network, data and steps without the fusion: the RGB-only twin that
separates what the motion branch adds from what the degraded data alone does. Seeded; resumes from
<work>/<the output's name>.pt.
"""
import argparse
import json
import os
import sys

import numpy as np
import torch

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)
sys.path.insert(0, os.path.join(os.path.dirname(HERE), 'reference'))
import compose_ban  # noqa: E402
import data  # noqa: E402
import degrade  # noqa: E402
import make_default_fixture  # noqa: E402
import nets  # noqa: E402
import train  # noqa: E402
from fusion_ref import RgbDvsFusion  # noqa: E402

MODELS = os.path.dirname(HERE)


def forward(model, z, zm, x, xm):
    """Fusion (when the model has one) on both crops, backbone, NanoTrack's head: (cls logits, reg)."""
    if hasattr(model, 'fusion'):
        z, _ = model.fusion(z, zm)
        x, _ = model.fusion(x, xm)
    return model.ban_head(model.backbone(z), model.backbone(x))


def degraded_cache(work, data_root, log=print):
    """<work>/degraded.npz for the hard training sequences (degrade.hard), aligned with <work>/cache.npz
    (built by train.py cache from the training split of models/split.json, in that order)."""
    path = os.path.join(work, 'degraded.npz')
    if os.path.exists(path):
        return path
    names = json.load(open(os.path.join(MODELS, 'split.json')))['train']
    seqs = [s for s in data.all_sequences(data_root) if s[0] in names]
    hard = degrade.hard(names, data_root)
    log(f'degraded cache: {len(hard)} hard training sequences: {", ".join(hard)}')
    data.build_degraded_cache(seqs, os.path.join(work, 'cache.npz'), path + '.tmp.npz', set(hard), log=log)
    os.replace(path + '.tmp.npz', path)
    return path


def add_fusion(model, init_bias):
    model.fusion = RgbDvsFusion(127)
    torch.nn.init.zeros_(model.fusion.channel.weight)
    torch.nn.init.constant_(model.fusion.channel.bias, init_bias)


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument('--work', required=True)
    ap.add_argument('--base', help='the ANN to start from (no suffix), e.g. W/on_off8_model')
    ap.add_argument('--data', default=data.data_dir())
    ap.add_argument('--weights', default=os.path.join(MODELS, '..', '..', 'shared', 'weights'))
    ap.add_argument('--build-cache', action='store_true', help='only write <work>/degraded.npz')
    ap.add_argument('--no-fusion', action='store_true', help='the RGB-only twin: the same training without the fusion')
    ap.add_argument('--steps', type=int, default=300)
    ap.add_argument('--batch', type=int, default=16)
    ap.add_argument('--lr', type=float, default=1e-4, help='the backbone blocks and the head')
    ap.add_argument('--fusion-lr', type=float, default=1e-3)
    ap.add_argument('--init-bias', type=float, default=0.05, help="the channel attention's starting bias")
    ap.add_argument('--blocks', type=int, default=4, help='backbone blocks (features.0..) trained with the fusion')
    ap.add_argument('--degraded', type=float, default=0.5, help='probability of a pair from the degraded cache')
    ap.add_argument('--hard-weight', type=float, default=3.0, help='how much more often a hard sequence is drawn')
    ap.add_argument('--grey', type=float, default=0.1)
    ap.add_argument('--seed', type=int, default=0)
    ap.add_argument('--threads', type=int, default=2)
    ap.add_argument('--name', default=None)
    ap.add_argument('-o', '--out')
    a = ap.parse_args()
    torch.set_num_threads(a.threads)
    torch.manual_seed(a.seed)
    cache = degraded_cache(a.work, a.data)
    if a.build_cache:
        return
    model, cfg = make_default_fixture.load(a.base)
    if not a.no_fusion:
        add_fusion(model, a.init_bias)
        cfg['architecture']['fusion'] = {'size': 127}
    pairs = data.MotionPairs(os.path.join(a.work, 'cache.npz'), cache, a.degraded, a.hard_weight, seed=a.seed + 7,
                             grey=a.grey)
    ref = compose_ban.teacher(a)
    for p in model.parameters():
        p.requires_grad = False
    trained = [model.backbone.features[k] for k in range(a.blocks)] + [model.ban_head]
    for m in trained:
        for p in m.parameters():
            p.requires_grad = True
    named = [(n, p) for n, p in model.named_parameters() if p.requires_grad]
    thetas = [p for n, p in named if n.endswith('.theta')]
    rest = [p for n, p in named if not n.endswith('.theta')]
    groups = [{'params': rest, 'lr': a.lr}, {'params': thetas, 'lr': 5e-3}]
    if hasattr(model, 'fusion'):
        for p in model.fusion.parameters():
            p.requires_grad = True
        groups.append({'params': list(model.fusion.parameters()), 'lr': a.fusion_lr})
    name = os.path.basename(a.out)
    st = train.Stage(name, a.work, {'model': model}, groups, a.steps, a.lr)
    rng = np.random.default_rng(a.seed + 7)

    def evaluate():
        """Held-out loss on 4 batches of 8 pairs (another seed), all clean and all degraded."""
        model.eval()
        out = {}
        for label, p in (('clean', 0.0), ('degraded', 1.0)):
            g = data.MotionPairs(os.path.join(a.work, 'cache.npz'), cache, p, a.hard_weight, seed=1234)
            tot = 0.0
            with torch.no_grad():
                for _ in range(4):
                    z, zm, x, xm, zt, xt = (torch.from_numpy(v) for v in g.sample(8)[:6])
                    rc, rr = ref(zt, xt)
                    c, r = forward(model, z, zm, x, xm)
                    tot += float(train.head_loss(c, r, rc, rr))
            out[label] = round(tot / 4, 4)
        return out
    before = evaluate()
    print(f'{name}: held-out loss before {before}', flush=True)

    def step(i):
        train.train_keeping_bn_statistics(model)
        z, zm, x, xm, zt, xt = (torch.from_numpy(v) for v in pairs.sample(a.batch)[:6])
        with torch.no_grad():
            rc, rr = ref(zt, xt)
        c, r = forward(model, z, zm, x, xm)
        loss = train.head_loss(c, r, rc, rr)
        st.opt.zero_grad()
        loss.backward()
        st.opt.step()
        out = {'loss': loss.item()}
        if hasattr(model, 'fusion'):
            out['ca'] = float(model.fusion.channel.weight.detach().abs().mean())
        return out
    st.run(step, rng)
    after = evaluate()
    print(f'{name}: held-out loss after {after}', flush=True)
    model.eval()
    cfg['name'] = a.name or ('spiketrack_nanoban_rgb_hard' if a.no_fusion else 'spiketrack_nanoban_motion')
    cfg['provenance'] = dict(cfg.get('provenance', {}))
    cfg['provenance']['motion'] = 'models/train/fuse_ban.py ' + ' '.join(sys.argv[1:])
    cfg['provenance']['fusion'] = ('none (RGB only; the twin of a fused run)' if a.no_fusion else
                                   f'the RGB-DVS fusion trained here with backbone blocks 0-{a.blocks - 1} and the head '
                                   '(Algorithm 1, threshold 25)')
    cfg['provenance']['motion_held_out_loss'] = {'before': before, 'after': after}
    nets.export(model, cfg, a.out)
    print('wrote', a.out + '.json', a.out + '.safetensors', flush=True)


if __name__ == '__main__':
    main()
