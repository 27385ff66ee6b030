#!/usr/bin/env python3
"""Trains spiketrack's models in stages, each resumable from its checkpoint: the distilled spiking backbone
and the fusion that the shipped default uses (models/train/compose_ban.py puts them under NanoTrack v2's
head), and the anchor-RPN tracker that was the default before (`export`).

    python models/train/train.py cache             # pre-crops + motion maps of the train split
    python models/train/train.py distil            # ReLU student <- NanoTrack v2 backbone features
    python models/train/train.py rpn               # neck + anchor RPN head on SiamRPN pairs (RGB)
    python models/train/train.py fuse              # + the fusion module, on pairs with motion maps
    python models/train/train.py qcfs --levels 16   # QCFS activations (L levels), calibrated, fine-tuned
    python models/train/train.py qcfs --no-fusion  # the RGB-only ablation (rpn -> qcfs, no fusion)
    python models/train/train.py export -o models/.cache/rpn16   # the anchor-RPN model
    python models/train/train.py all               # the stages and the export, in order
    python models/train/train.py all --smoke       # a few frames and steps of each (CI)

State lives in --work (default models/.cache/train, git-ignored): cache.npz, <stage>.pt (weights,
optimiser, step, RNG state; a stage restarts from its last checkpoint and skips when finished).
Data: --data (default $SPIKETRACK_DATA or ../shared/data); the split is models/split.json.
Teacher: NanoTrack v2 (--weights, default ../shared/weights; Apache-2.0, see NOTICE). Seeded (--seed).
"""
import argparse
import json
import math
import os
import sys
import time

import numpy as np
import torch
import torch.nn.functional as F

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)
import data  # noqa: E402
import mobilenet_v3  # noqa: E402
import nets  # noqa: E402
import targets  # noqa: E402

MODELS = os.path.dirname(HERE)
TAPS = (3, 6, 8)


def log(*a):
    print(*a, flush=True)


def head_loss(c, r, rc, rr):
    """The distillation loss towards NanoTrack v2's head: the MSE of the cls logits `c` against the
    teacher's `rc` plus the MSE of the log reg maps `r` against `rr`."""
    return F.mse_loss(c, rc) + F.mse_loss(torch.log(r), torch.log(rr))


def train_keeping_bn_statistics(model):
    """Training mode, but every BatchNorm2d in eval mode: its running statistics stay the base's
    (normalised by them, not by the batch's), its affine parameters still learn."""
    model.train()
    for m in model.modules():
        if isinstance(m, torch.nn.BatchNorm2d):
            m.eval()


class Stage:
    """A resumable training loop: `step(i)` returns a dict of losses; checkpoints every `every` steps."""

    def __init__(self, name, work, modules, params, steps, lr, every=50):
        self.name, self.path, self.modules, self.steps = name, os.path.join(work, name + '.pt'), modules, steps
        self.opt = torch.optim.Adam(params, lr=lr)
        self.sched = torch.optim.lr_scheduler.LambdaLR(self.opt, lambda i: 0.5 * (1 + math.cos(math.pi * min(i, steps) / max(steps, 1))))
        self.start, self.every = 0, every
        if os.path.exists(self.path):
            ck = torch.load(self.path, map_location='cpu', weights_only=False)
            for k, m in modules.items():
                missing, unexpected = m.load_state_dict(ck['modules'][k], strict=False)
                # an RGB-only model resumes from a checkpoint whose (identity) fusion it drops
                assert not missing and all(u.startswith('fusion.') for u in unexpected), (missing, unexpected)
            if ck.get('steps') == steps and ck['step'] >= steps:
                self.start = steps  # finished: weights only
            elif ck.get('steps') == steps:
                try:
                    self.opt.load_state_dict(ck['opt'])
                except ValueError:  # parameter groups changed (e.g. the fusion dropped): fresh moments
                    log(f'{name}: optimiser state does not fit these parameters; resuming with fresh Adam moments')
                self.sched.load_state_dict(ck['sched'])
                self.start = ck['step']
                torch.set_rng_state(ck['torch_rng'])
                self.rng_state = ck['np_rng']
            log(f'{name}: resuming at step {self.start}/{steps}')

    def done(self):
        return self.start >= self.steps

    def save(self, step, rng):
        tmp = self.path + '.tmp'
        torch.save({'modules': {k: m.state_dict() for k, m in self.modules.items()}, 'opt': self.opt.state_dict(),
                    'sched': self.sched.state_dict(), 'step': step, 'steps': self.steps,
                    'torch_rng': torch.get_rng_state(), 'np_rng': rng.bit_generator.state}, tmp)
        os.replace(tmp, self.path)

    def run(self, step_fn, rng):
        if getattr(self, 'rng_state', None):
            rng.bit_generator.state = self.rng_state
        t0, avg = time.time(), {}
        for i in range(self.start, self.steps):
            losses = step_fn(i)
            self.sched.step()
            for k, v in losses.items():
                avg[k] = 0.9 * avg.get(k, v) + 0.1 * v
            if (i + 1) % 10 == 0 or i + 1 == self.steps:
                rate = (i + 1 - self.start) / (time.time() - t0)
                eta = (self.steps - i - 1) / max(rate, 1e-9)
                log(f'{self.name} {i + 1}/{self.steps} ' + ' '.join(f'{k} {v:.4f}' for k, v in avg.items())
                    + f' | {rate:.2f} steps/s, eta {eta / 60:.1f} min')
            if (i + 1) % self.every == 0 or i + 1 == self.steps:
                self.save(i + 1, rng)
        self.start = self.steps


def split_names(a):
    with open(os.path.join(MODELS, 'split.json')) as f:
        s = json.load(f)
    return s['train'], s['validation']


def cmd_cache(a):
    path = os.path.join(a.work, 'cache.npz')
    if os.path.exists(path):
        log(f'cache: {path} exists')
        return
    train, _ = split_names(a)
    # the training split of both folders (../shared/data/sequences and train_extra/sequences)
    seqs = [s for s in data.all_sequences(a.data) if s[0] in train]
    data.build_cache(seqs, path, step=1, limit=a.frames, log=log)


def teacher(a):
    return mobilenet_v3.load_teacher(os.path.join(a.weights, 'nanotrack', 'pretrained', 'nanotrackv2.pth'))


def distil_batches(a, pairs, rng):
    """Search and template crops from the train pairs, and random windows of the label-free videos."""
    frames = list(data.video_frames(a.data, every=4 if not a.smoke else 40, extra=True))

    def video_crop():
        f = frames[rng.integers(len(frames))]
        h, w = f.shape[:2]
        s = int(rng.uniform(0.25, 0.9) * min(h, w))
        y, x = rng.integers(0, h - s + 1), rng.integers(0, w - s + 1)
        import cv2
        return cv2.resize(f[y:y + s, x:x + s], (data.INSTANCE, data.INSTANCE))

    def batch(n):
        z, _, x, _, _, _ = pairs.sample(n // 2)
        v = np.stack([video_crop() for _ in range(n - n // 2)]).transpose(0, 3, 1, 2).astype(np.float32)
        return torch.from_numpy(np.concatenate([x, v])), torch.from_numpy(z)
    return batch


def cmd_distil(a):
    rng = np.random.default_rng(a.seed)
    torch.manual_seed(a.seed)
    pairs = data.Pairs(os.path.join(a.work, 'cache.npz'), seed=a.seed, grey=a.grey, dark=a.dark)
    t = teacher(a)
    s = mobilenet_v3.student_from_teacher(t)
    batch = distil_batches(a, pairs, rng)
    stage = Stage('distil', a.work, {'student': s}, s.parameters(), a.steps or (10 if a.smoke else 1500), 1e-3)
    if stage.done():
        return s
    if stage.start == 0:
        x, _ = batch(32)
        mobilenet_v3.fold_se_means(t, s, x)
    with torch.no_grad():
        xv, zv = batch(16)
        tv = t(xv, TAPS)

    def fidelity():
        s.eval()
        with torch.no_grad():
            ys = s(xv, TAPS)
        s.train()
        return [float(F.cosine_similarity(u.flatten(1), w.flatten(1)).mean()) for u, w in zip(ys, tv)]
    log('distil: student/teacher cosine at taps', TAPS, 'before:', ['%.3f' % c for c in fidelity()])
    s.train()

    def step(i):
        x, z = batch(a.batch)
        with torch.no_grad():
            tx, tz = t(x, TAPS), t(z, TAPS)
        sx, sz = s(x, TAPS), s(z, TAPS)
        loss = sum(F.mse_loss(u, w) / w.var() for u, w in zip(sx + sz, tx + tz)) / (2 * len(TAPS))
        stage.opt.zero_grad()
        loss.backward()
        stage.opt.step()
        return {'loss': loss.item()}
    stage.run(step, rng)
    log('distil: student/teacher cosine at taps', TAPS, 'after:', ['%.3f' % c for c in fidelity()])
    return s


def rpn_stage(a, name, model, cfg, steps, lr, train_backbone_from, train_fusion=True, levels=None):
    rng = np.random.default_rng(a.seed + 1)
    pairs = data.Pairs(os.path.join(a.work, 'cache.npz'), seed=a.seed + 1)
    anc = nets.anchors(cfg)
    S, A = nets.score_size(cfg), cfg['architecture']['head']['anchor_num']
    for p in getattr(model, 'fusion', torch.nn.Module()).parameters():
        p.requires_grad = train_fusion
    head = [p for n, p in model.named_parameters() if not n.startswith('backbone.') and p.requires_grad]
    bb = [p for n, p in model.named_parameters()
          if n.startswith('backbone.') and (int(n.split('.')[2]) >= train_backbone_from or (bool(levels) and n.endswith('.theta')))]
    for n, p in model.named_parameters():
        if n.startswith('backbone.'):
            # frozen blocks keep weights and BN statistics; their QCFS thresholds still learn
            p.requires_grad = int(n.split('.')[2]) >= train_backbone_from or (bool(levels) and n.endswith('.theta'))
    # QCFS thresholds learn faster than the weights (theta_lr x lr): they move by whole levels
    thetas = [p for n, p in model.named_parameters() if n.endswith('.theta') and p.requires_grad]
    ids = {id(p) for p in thetas}
    groups = [{'params': [p for p in head if id(p) not in ids]}, {'params': [p for p in bb if id(p) not in ids], 'lr': lr * 0.1}]
    if levels and thetas:
        groups.append({'params': thetas, 'lr': lr * a.theta_lr})
    stage = Stage(name, a.work, {'model': model}, groups, steps, lr)
    if stage.done():
        return model

    def step(i):
        model.train()
        for n, m in model.backbone.features.named_children():
            if int(n) < train_backbone_from:
                m.eval()  # frozen blocks keep their BN statistics
        z, zm, x, xm, boxes, pos = pairs.sample(a.batch)
        label, delta, weight = targets.batch_targets(anc, boxes, pos, S, data.INSTANCE, rng)
        cls, loc = nets.forward(model, *(torch.from_numpy(v) for v in (z, zm, x, xm)))
        loss, lc, ll = targets.rpn_loss(cls, loc, label, delta, weight, A)
        stage.opt.zero_grad()
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 10.0)
        stage.opt.step()
        return {'loss': float(loss), 'cls': lc, 'loc': ll}
    stage.run(step, rng)
    return model


def cmd_rpn(a):
    """RGB training of neck and head (and backbone blocks 6-8): the fusion module stays the identity."""
    s = cmd_distil(a)
    cfg = nets.config('rpn', fusion=True)
    torch.manual_seed(a.seed + 1)
    model = nets.build(cfg)
    nets.copy_backbone(model, s)
    rpn_stage(a, 'rpn', model, cfg, a.steps or (10 if a.smoke else 2000), 1e-3, train_backbone_from=6,
              train_fusion=False)
    return model, cfg


def cmd_fuse(a):
    """Adds the motion input: the fusion module learns with the neck and head on pairs with motion maps.
    Its channel attention starts at weight 0, bias 0.01 (mask = sigmoid(0.01 a) + sigmoid(0.01 r), about 1,
    with live ReLU gradients). With --no-fusion: the RPN model without its (identity) fusion."""
    model, cfg = cmd_rpn(a)
    if a.no_fusion:
        cfg = nets.config('rpn_rgb', fusion=False)
        rgb = nets.build(cfg)
        rgb.load_state_dict({k: v for k, v in model.state_dict().items() if not k.startswith('fusion.')})
        return rgb, cfg
    path = os.path.join(a.work, 'fuse.pt')
    if not os.path.exists(path):
        with torch.no_grad():
            model.fusion.channel.bias.fill_(0.01)
    rpn_stage(a, 'fuse', model, cfg, a.steps or (10 if a.smoke else 500), 1e-3, train_backbone_from=6)
    return model, cfg


def cmd_qcfs(a):
    model, cfg = cmd_fuse(a)
    suffix = '_rgb' if a.no_fusion else ''
    name = f'qcfs{a.levels}{suffix}'
    pairs = data.Pairs(os.path.join(a.work, 'cache.npz'), seed=a.seed + 2)
    if not os.path.exists(os.path.join(a.work, name + '.pt')):
        model.eval()

        def run():
            with torch.no_grad():
                for _ in range(2 if a.smoke else 8):
                    nets.forward(model, *(torch.from_numpy(v) for v in pairs.sample(8)[:4]))
        mobilenet_v3.calibrate(model, run)
    nets.set_levels(model, a.levels)
    cfg = nets.config('qcfs', fusion=not a.no_fusion, levels=a.levels)
    rpn_stage(a, name, model, cfg, a.steps or (10 if a.smoke else 800), 2e-4, train_backbone_from=6, levels=a.levels)
    return model, cfg


def cmd_export(a):
    model, _ = cmd_qcfs(a)
    train, val = split_names(a)
    tracker = {}
    if a.tracker:
        with open(a.tracker) as f:
            tracker = json.load(f)
    prov = {'script': 'models/train/train.py', 'teacher': 'NanoTrack v2 (HonglinChu/SiamTrackers, Apache-2.0), pretrained/nanotrackv2.pth',
            'data': 'train split of ../shared/data/sequences (models/split.json) + ../shared/data/videos (label-free, distillation)',
            'train': train, 'validation': val, 'seed': a.seed, 'smoke': bool(a.smoke),
            'hyper_parameters': 'tuned on the validation split by models/train/tune.py' if a.tracker else 'defaults'}
    cfg = nets.config(a.name, fusion=not a.no_fusion, levels=a.levels, tracker=tracker, provenance=prov)
    model.eval()
    nets.export(model, cfg, a.out)
    log(f'export: wrote {a.out}.safetensors and {a.out}.json')


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument('stage', choices=['cache', 'distil', 'rpn', 'fuse', 'qcfs', 'export', 'all'])
    ap.add_argument('--work', default=os.path.join(MODELS, '.cache', 'train'))
    ap.add_argument('--data', default=data.data_dir())
    ap.add_argument('--weights', default=os.path.join(MODELS, '..', '..', 'shared', 'weights'))
    ap.add_argument('--steps', type=int, default=0, help='steps of the stage (0: its default)')
    ap.add_argument('--batch', type=int, default=16)
    ap.add_argument('--levels', type=int, default=16, help='QCFS levels L (= the shipped T)')
    ap.add_argument('--no-fusion', action='store_true', help='the RGB-only ablation')
    ap.add_argument('--theta-lr', type=float, default=50.0, help='QCFS threshold learning rate / weight learning rate')
    ap.add_argument('--seed', type=int, default=0)
    ap.add_argument('--frames', type=int, default=None, help='frames per sequence in the cache (all)')
    ap.add_argument('--grey', type=float, default=0.0, help='probability of a grey pair (distil)')
    ap.add_argument('--dark', type=float, default=0.0, help='probability of a low-light pair (distil)')
    ap.add_argument('--smoke', action='store_true', help='a few frames and steps per stage')
    ap.add_argument('--tracker', help='JSON of tuned tracker hyper-parameters (export)')
    ap.add_argument('--name', default='spiketrack_nano')
    ap.add_argument('-o', '--out', default=os.path.join(MODELS, 'default'))
    ap.add_argument('--threads', type=int, default=2)
    a = ap.parse_args(argv)
    if a.smoke:
        a.frames = a.frames or 12
        a.batch = min(a.batch, 4)
    torch.set_num_threads(a.threads)
    os.makedirs(a.work, exist_ok=True)
    cmd_cache(a)
    {'cache': lambda a: None, 'distil': cmd_distil, 'rpn': cmd_rpn, 'fuse': cmd_fuse, 'qcfs': cmd_qcfs,
     'export': cmd_export, 'all': cmd_export}[a.stage](a)


if __name__ == '__main__':
    main()
