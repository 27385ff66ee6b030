"""Quantisation-aware fine-tuning of the person detector FastestDet with QCFS activations, distilled
from its own float network, and export to the engine's format.

Network. The student is the PyTorch twin (models/reference/fastestdet.py, the author's state_dict keys)
with a QCFS activation at each of the engine's 68 firing sites (the `snn.threshold.*` keys of
models/detector/fastestdet.safetensors). With L levels and one threshold th_c = |theta_c| + 1e-3 per
channel (mobilenet_v3.QCFS, per_channel):

    q(x)      = th_c * clamp(floor(x L / th_c + 1/2), 0, L) / L                (in place of a ReLU)
    q_s(x)    = q(x) - q(-x) = sign(x) th_c clamp(floor(|x| L / th_c + 1/2) / L, 0, 1)   (signed site)

at these sites (the name is the conv the activation follows):
* `backbone.first_conv.0`: conv+BN, the 3x3/2 max pool, then q (relu o maxpool = maxpool o relu);
* each ShuffleV2Block: `branch_main.0` q, `branch_main.3` (depthwise+BN, linear) q_s, `branch_main.5` q;
  stride 2 also `branch_proj.0` (depthwise+BN) q_s and `branch_proj.2` q;
* `avg_pool`: q(avg_pool2d(p1, 3, 2, 1)) (count_include_pad: divides by 9);
* SPP: `Conv1x1.conv1x1.0`, `S1.0`, `S2.0`, `S2.3`, `S3.0`, `S3.3`, `S3.6` q; `SPP.output.0`:
  q(x + output(y)) in place of relu(x + output(y));
* head: `conv1x1.conv1x1.0` and `{obj,reg,cls}_layers.conv5x5.0` q; the prediction convs
  (`conv5x5.3` + BN) are analog, then sigmoid (objectness) / softmax (classes).
The gradient of floor is the straight-through identity (mobilenet_v3.Floor); thresholds start from the
shipped per-channel maxima (or the `snn.threshold.*` of $SPIKETRACK_DETECTOR_THRESHOLDS, a safetensors) (a channel that never fired there ships 1e6; it starts at the site's median).

Distillation. Teacher = the float twin (eval, frozen); student BN layers in eval mode (running
statistics frozen); conv weights, BN affine and thresholds are trained. On the [85, 22, 22] map, with
teacher objectness t = sigmoid(o_T), student logit o_S, box channels r, class logits c, sums over all
cells of the batch (S = sum t):

    loss = sum[(0.02 + t) BCE(sigmoid(o_S), t)] / S                  (--obj-loss focused, the default)
         + sum[t ||r_S - r_T||^2] / S
         + sum[t KL(softmax(c_T) || softmax(c_S))] / S

(--obj-loss mean, the first runs': mean_cells[(1 + 4 t) BCE] for the first term; it left the
objectness on object cells under-weighted against the box and class terms.) Adam, lr 2e-4
(--lr-w; weights, BN affine) and 1e-3 (thresholds), cosine decay to 5 % over the run.

Data. Frames of ../shared/data/sequences/*/ (img/ or VOT's flat layout) and
../shared/data/train_extra/sequences/*/img, every 3rd frame, EXCLUDING every sequence of
tests/detect/quality.py's EVAL and TUNE lists (asserted). Augmentation: a crop of 70-100 % of each side
at a random place, horizontal flip (p 0.5), gamma darkening x^g with g in [1, 2.5] (p 0.6), brightness
x0.7-1.1 (p 0.3), then the twin's preprocessing (INTER_AREA to 352x352, BGR), Gaussian noise of sigma
0-4 grey levels rounded back to u8 (p 0.5), /255. Held-out measure: the TUNE sequences' frames, every
10th, never trained on: mean |obj_S - obj_T| over the cells where obj_T > 0.3.

Parity. The engine's QCFS ANN (`spiketrack detect --mode ann`) equals this twin in float64 on a
352x352 input (`parity`); a float32 pass differs: at L = 16 a 1e-7 perturbation of the input already
flips levels that move scores by ~0.1, so compare in float64 and on already-resized inputs (the
engine's own JPEG decoding / resizing differs from cv2's by a grey level here and there).

Commands (from the repository root; W = $SPIKETRACK_DETECTOR_WORK, default
~/.cache/spiketrack/detector-qcfs; a chunk runs until --iters are done or --max-seconds pass, checkpoints to
W/ckpt_L{L}.pt every 50 iterations and resumes from it when run again; --init starts a
new level from another checkpoint). The runs behind the exported files:

    PY=python3; S=models/train/detector_qcfs.py; W=~/.cache/spiketrack/detector-qcfs
    $PY $S speed --levels 16                                   # seconds per iteration, batch 8
    $PY $S heldout --levels 16                                 # before: QCFS at the shipped thresholds
    $PY $S train --levels 16 --iters 3000 --obj-loss mean --lr-w 1e-4   # -> kept as ckpt_L16_3000it_mean.pt
    $PY $S train --levels 16 --iters 2000 --init $W/ckpt_L16_3000it_mean.pt
    $PY $S heldout --levels 16 --ckpt $W/ckpt_L16.pt
    $PY $S export --levels 16                                  # fastestdet_qcfs_L16.{safetensors,json}
    $PY $S parity --levels 16 --image crate/spiketrack/tests/fixtures/fastestdet/sample_3_input.png
    $PY $S train --levels 12 --iters 400 --init $W/ckpt_L16.pt    # lowering L step by step
    $PY $S train --levels 8 --iters 1200 --init $W/ckpt_L12.pt
    $PY $S heldout --levels 8 --ckpt $W/ckpt_L8.pt; $PY $S export --levels 8
    python3 tests/detect/quality.py --split tune --every 5 --model $W/fastestdet_qcfs_L16.json \
        --no-reference --timesteps 4 --layerwise ""
"""
import argparse
import glob
import json
import os
import sys
import time

import cv2
import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F
from safetensors.torch import load_file, save_file

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(os.path.dirname(HERE))
sys.path.insert(0, os.path.join(os.path.dirname(HERE), 'reference'))
sys.path.insert(0, os.path.join(ROOT, 'tests', 'detect'))
import fastestdet  # noqa: E402
from mobilenet_v3 import QCFS  # noqa: E402
from quality import EVAL, TUNE  # noqa: E402

DATA = os.environ.get('SPIKETRACK_DATA', os.path.join(ROOT, '..', 'shared', 'data'))
PTH = os.path.join(ROOT, '..', 'shared', 'weights', 'fastestdet', 'fastestdet_coco_ap05_0.253.pth')
# the thresholds the student starts from (default: the shipped file's, the calibration frames' maxima)
SHIPPED = os.environ.get('SPIKETRACK_DETECTOR_THRESHOLDS',
                         os.path.join(ROOT, 'models', 'detector', 'fastestdet.safetensors'))
CONFIG = os.path.join(ROOT, 'models', 'detector', 'fastestdet.json')
# the work folder: checkpoints, logs, exported files
OUT = os.environ.get('SPIKETRACK_DETECTOR_WORK', os.path.expanduser('~/.cache/spiketrack/detector-qcfs'))
BATCH = 8
LR_W, LR_T = 2e-4, 1e-3

torch.set_num_threads(2)


# ---------------------------------------------------------------- the student


def site_names(net):
    """The engine's 68 firing sites of FastestDet, in network order."""
    names = ['backbone.first_conv.0']
    for s in (2, 3, 4):
        for i, blk in enumerate(getattr(net.backbone, f'stage{s}')):
            p = f'backbone.stage{s}.{i}.'
            names += [p + 'branch_main.0', p + 'branch_main.3', p + 'branch_main.5']
            if blk.stride == 2:
                names += [p + 'branch_proj.0', p + 'branch_proj.2']
    names += ['avg_pool', 'SPP.Conv1x1.conv1x1.0', 'SPP.S1.0', 'SPP.S2.0', 'SPP.S2.3', 'SPP.S3.0',
              'SPP.S3.3', 'SPP.S3.6', 'SPP.output.0', 'detect_head.conv1x1.conv1x1.0']
    names += [f'detect_head.{h}_layers.conv5x5.0' for h in ('obj', 'reg', 'cls')]
    return names


def key(site):
    return site.replace('.', '__')


def channels(net, site):
    """Output channels of a site (its conv's; avg_pool: stage2's output)."""
    if site == 'avg_pool':
        return 48
    return net.get_submodule(site).out_channels


def shipped_thresholds():
    """{site: per-channel threshold} of the shipped detector; never-fired channels (>= 1e3) get the
    site's median."""
    d = load_file(SHIPPED)
    out = {}
    for k, v in d.items():
        if k.startswith('snn.threshold.'):
            v = v.float().clone()
            big = v >= 1e3
            if big.any():
                v[big] = v[~big].median()
            out[k[len('snn.threshold.'):]] = v
    return out


def hook_output(q):
    return lambda mod, inp, out: q(out)


def hook_input(q):
    return lambda mod, inp, out: q(inp[0])


def attach(net, levels):
    """Adds `net.q` (a ModuleDict of QCFS per site) and the forward hooks that put them where the engine
    fires; returns net. avg_pool and SPP.output.0 are applied in `logits`."""
    th = shipped_thresholds()
    q = nn.ModuleDict()
    for site in site_names(net):
        seq_name, idx = site.rsplit('.', 1) if site != 'avg_pool' else (None, None)
        signed = False
        if seq_name is not None and site != 'SPP.output.0':
            seq = net.get_submodule(seq_name)
            k = int(idx)
            signed = not (len(seq) > k + 2 and isinstance(seq[k + 2], nn.ReLU))
        m = QCFS(levels, signed=signed).per_channel(channels(net, site))
        with torch.no_grad():
            m.theta.copy_(torch.clamp(th[site] - 1e-3, min=1e-4))
        q[key(site)] = m
        if seq_name is None or site == 'SPP.output.0':
            continue
        if site == 'backbone.first_conv.0':
            seq[2].inplace = False
            seq[2].register_forward_hook(lambda mod, inp, out: inp[0])  # the ReLU becomes the identity
            net.backbone.maxpool.register_forward_hook(hook_output(m))
        elif signed:
            seq[k + 1].register_forward_hook(hook_output(m))  # after the BN
        else:
            seq[k + 2].inplace = False
            seq[k + 2].register_forward_hook(hook_input(m))  # q of the ReLU's input
    net.q = q
    assert set(site_names(net)) == set(th), 'sites differ from the shipped snn.threshold.* keys'
    return net


def set_levels(net, levels):
    for m in net.q.values():
        m.levels = levels


def logits(net, x):
    """(objectness logit [N,1,22,22], box [N,4,22,22], class logits [N,80,22,22]) of the twin; with
    `net.q` (a student) avg_pool and SPP.output.0 are quantised, the rest by the hooks."""
    q = getattr(net, 'q', None)
    b = net.backbone
    x = b.maxpool(b.first_conv(x))
    p1 = b.stage2(x)
    p2 = b.stage3(p1)
    p3 = b.stage4(p2)
    a = F.avg_pool2d(p1, 3, 2, 1)
    if q is not None:
        a = q['avg_pool'](a)
    p = torch.cat((a, p2, F.interpolate(p3, scale_factor=2, mode='nearest')), 1)
    s = net.SPP
    x = s.Conv1x1(p)
    z = x + s.output(torch.cat((s.S1(x), s.S2(x), s.S3(x)), 1))
    z = q[key('SPP.output.0')](z) if q is not None else F.relu(z)
    h = net.detect_head
    x = h.conv1x1(z)
    return h.obj_layers(x), h.reg_layers(x), h.cls_layers(x)


def output_map(o, r, c):
    """The twin's [N, 85, 22, 22] output from `logits`."""
    return torch.cat((torch.sigmoid(o), r, torch.softmax(c, 1)), 1)


def teacher():
    net = fastestdet.load(PTH)
    for p in net.parameters():
        p.requires_grad_(False)
    return net


def student(levels, ckpt=None):
    """The QCFS student (eval mode: BN statistics frozen), from the author's weights or a checkpoint."""
    net = attach(fastestdet.load(PTH), levels)
    if ckpt:
        net.load_state_dict(torch.load(ckpt, map_location='cpu', weights_only=False)['model'])
        set_levels(net, levels)
    return net.eval()


# ---------------------------------------------------------------- data


def sequence_dirs():
    """Training frame folders: every sequence except EVAL and TUNE (asserted)."""
    banned = set(EVAL) | set(TUNE)
    out = []
    for base in (os.path.join(DATA, 'sequences'), os.path.join(DATA, 'train_extra', 'sequences')):
        for d in sorted(glob.glob(os.path.join(base, '*'))):
            if not os.path.isdir(d) or os.path.basename(d) in banned:
                continue
            img = os.path.join(d, 'img')
            out.append(img if os.path.isdir(img) else d)
    assert not any(os.path.basename(os.path.dirname(p) if p.endswith('img') else p) in banned for p in out)
    return out


def frame_list(dirs, every):
    files = []
    for d in dirs:
        f = sorted(x for x in os.listdir(d) if x.lower().endswith(('.jpg', '.png')))
        files += [os.path.join(d, x) for x in f[::every]]
    return files


def train_frames():
    files = frame_list(sequence_dirs(), 3)
    banned = set(EVAL) | set(TUNE)
    assert not any(part in banned for f in files for part in f.split(os.sep))
    return files


def heldout_frames():
    return frame_list([os.path.join(DATA, 'train_extra', 'sequences', s, 'img') for s in TUNE], 10)


def augment(bgr, rng):
    """Crop jitter, flip, darkening, then the twin's preprocessing and noise: float32 [3, 352, 352]."""
    h, w = bgr.shape[:2]
    ch, cw = int(h * rng.uniform(0.7, 1.0)), int(w * rng.uniform(0.7, 1.0))
    y, x = rng.integers(0, h - ch + 1), rng.integers(0, w - cw + 1)
    img = bgr[y:y + ch, x:x + cw]
    if rng.random() < 0.5:
        img = img[:, ::-1]
    img = np.ascontiguousarray(img).astype(np.float32) / 255.0
    if rng.random() < 0.6:
        img = img ** rng.uniform(1.0, 2.5)
    if rng.random() < 0.3:
        img = img * rng.uniform(0.7, 1.1)
    img = np.clip(img * 255.0 + 0.5, 0, 255).astype(np.uint8)
    r, _ = fastestdet.preprocess(img)
    if rng.random() < 0.5:
        r = np.clip(r + rng.normal(0, rng.uniform(0, 4), r.shape) + 0.5, 0, 255).astype(np.uint8)
    return r.transpose(2, 0, 1).astype(np.float32) / 255.0


def batch(files, rng, n=BATCH):
    return torch.from_numpy(np.stack([augment(cv2.imread(files[i], cv2.IMREAD_COLOR), rng)
                                      for i in rng.integers(0, len(files), n)]))


# ---------------------------------------------------------------- loss and training


OBJ_LOSS = 'focused'  # 'mean': the first runs' objectness term (see the module docstring)


def distill_loss(s, t):
    """The loss of the module docstring; s, t: `logits` of student and teacher. Returns (total, parts)."""
    to = torch.sigmoid(t[0])
    wsum = to.sum().clamp(min=1e-6)
    bce = F.binary_cross_entropy_with_logits(s[0], to, reduction='none')
    if OBJ_LOSS == 'mean':
        l_obj = ((1 + 4 * to) * bce).mean()
    else:  # normalised like the box and class terms: object cells weigh ~20x more than in 'mean'
        l_obj = ((0.02 + to) * bce).sum() / wsum
    l_box = (to * (s[1] - t[1]).pow(2).sum(1, keepdim=True)).sum() / wsum
    kl = (torch.softmax(t[2], 1) * (torch.log_softmax(t[2], 1) - torch.log_softmax(s[2], 1))).sum(1, keepdim=True)
    l_cls = (to * kl).sum() / wsum
    return l_obj + l_box + l_cls, (l_obj.item(), l_box.item(), l_cls.item())


def optimiser(net):
    th = [p for n, p in net.named_parameters() if n.endswith('theta')]
    w = [p for n, p in net.named_parameters() if not n.endswith('theta')]
    return torch.optim.Adam([{'params': w, 'lr': LR_W}, {'params': th, 'lr': LR_T}])


def lr_factor(it, total):
    """Cosine from 1 to 0.05 over `total` iterations."""
    return 0.05 + 0.95 * 0.5 * (1 + np.cos(np.pi * min(it, total) / total))


def step(net, tnet, opt, x):
    with torch.no_grad():
        t = logits(tnet, x)
    loss, parts = distill_loss(logits(net, x), t)
    opt.zero_grad()
    loss.backward()
    opt.step()
    return loss.item(), parts


def ckpt_path(levels):
    return os.path.join(OUT, f'ckpt_L{levels}.pt')


def train(args):
    """One resumable chunk: runs until args.iters iterations are done or args.max_seconds pass."""
    os.makedirs(OUT, exist_ok=True)
    path = ckpt_path(args.levels)
    tnet = teacher()
    state = torch.load(path, map_location='cpu', weights_only=False) if os.path.exists(path) else None
    init = None if state else args.init
    net = student(args.levels, init)
    opt = optimiser(net)
    it, log = 0, []
    if state:
        net.load_state_dict(state['model'])
        opt.load_state_dict(state['opt'])
        it, log = state['it'], state['log']
        print(f'resumed {path} at iteration {it}')
    files = train_frames()
    rng = np.random.default_rng(1000 * args.levels + it)
    print(f'{len(files)} training frames, L = {args.levels}, {args.iters} iterations')
    t0, last = time.time(), time.time()
    run = []
    while it < args.iters and time.time() - t0 < args.max_seconds:
        for g, base in zip(opt.param_groups, (LR_W, LR_T)):
            g['lr'] = base * lr_factor(it, args.iters)
        loss, parts = step(net, tnet, opt, batch(files, rng))
        it += 1
        run.append((loss,) + parts)
        if it % 25 == 0 or it == args.iters:
            m = np.mean(run, 0)
            log.append({'it': it, 'loss': float(m[0]), 'obj': float(m[1]), 'box': float(m[2]),
                        'cls': float(m[3]), 's_per_it': (time.time() - last) / len(run)})
            print(json.dumps(log[-1]), flush=True)
            run, last = [], time.time()
        if it % 50 == 0 or it == args.iters:
            save_ckpt(path, net, opt, it, log, args)
    save_ckpt(path, net, opt, it, log, args)
    print('done' if it >= args.iters else f'chunk ended at {it}/{args.iters}: run again to resume')


def save_ckpt(path, net, opt, it, log, args):
    tmp = path + '.tmp'
    torch.save({'model': net.state_dict(), 'opt': opt.state_dict(), 'it': it, 'log': log,
                'levels': args.levels, 'iters': args.iters, 'init': args.init,
                'obj_loss': OBJ_LOSS, 'lr_w': LR_W}, tmp)
    os.replace(tmp, path)


def speed(args):
    tnet, net = teacher(), student(args.levels)
    opt = optimiser(net)
    files = train_frames()
    rng = np.random.default_rng(0)
    times = []
    for i in range(6):
        t0 = time.time()
        x = batch(files, rng)
        t1 = time.time()
        step(net, tnet, opt, x)
        times.append((t1 - t0, time.time() - t1))
    d, s = np.mean(times[1:], 0)
    print(f'{len(files)} frames; batch {BATCH}: data {d:.3f} s + step {s:.3f} s = {d + s:.3f} s per iteration')


# ---------------------------------------------------------------- measurement and export


def heldout(args):
    """Mean |obj_S - obj_T| over held-out cells with obj_T > 0.3 (and over all cells)."""
    tnet, net = teacher(), student(args.levels, args.ckpt)
    files = heldout_frames()
    errs, allerr = [], []
    with torch.no_grad():
        for f in files:
            _, x = fastestdet.preprocess(cv2.imread(f, cv2.IMREAD_COLOR))
            x = torch.from_numpy(x)
            to = torch.sigmoid(logits(tnet, x)[0])
            so = torch.sigmoid(logits(net, x)[0])
            d = (so - to).abs()
            errs.append(d[to > 0.3])
            allerr.append(d.flatten())
    e = torch.cat(errs)
    print(json.dumps({'levels': args.levels, 'ckpt': args.ckpt or 'init (shipped thresholds)',
                      'frames': len(files), 'cells_obj_gt_0.3': int(e.numel()),
                      'mean_abs_obj_err_gt_0.3': float(e.mean()), 'max_abs_obj_err_gt_0.3': float(e.max()),
                      'mean_abs_obj_err_all': float(torch.cat(allerr).mean())}))


def export(args):
    """fastestdet_qcfs_L{L}.safetensors (author's keys, BN not folded, + snn.threshold.<site>) and .json."""
    path = args.ckpt or ckpt_path(args.levels)
    state = torch.load(path, map_location='cpu', weights_only=False)
    net = student(args.levels, path)
    sd = {k: v.detach().float().contiguous() for k, v in net.state_dict().items()
          if not k.startswith('q.') and not k.endswith('num_batches_tracked')}
    author = {k for k in torch.load(PTH, map_location='cpu') if not k.endswith('num_batches_tracked')}
    assert set(sd) == author
    for site in site_names(net):
        th = net.q[key(site)].theta.detach().abs().float() + 1e-3  # as QCFS.forward
        assert th.numel() == channels(net, site) and (th > 0).all()
        sd['snn.threshold.' + site] = th.contiguous()
    base = os.path.join(OUT, f'fastestdet_qcfs_L{args.levels}')
    save_file(sd, base + '.safetensors')
    cfg = json.load(open(CONFIG))
    cfg['name'] = f'fastestdet_qcfs_L{args.levels}'
    cfg['snn']['qcfs_levels'] = args.levels
    cfg['snn']['timesteps'] = 4
    cfg['snn']['neuron'] = 'burst'
    cfg['snn'].pop('burst_levels', None)
    # the shipped file's per-site burst levels are not this network's: every site has L QCFS levels
    cfg['snn'].pop('site_levels', None)
    cfg['provenance']['qcfs_finetune'] = {
        'script': 'models/train/detector_qcfs.py (train, then export)',
        'levels': args.levels, 'iterations': state['it'], 'batch': BATCH, 'init': state.get('init') or PTH,
        'loss': 'distillation from the float twin (t = teacher objectness, S = sum of t over the batch): '
                + ('mean_cells (1 + 4 t) BCE(obj_S, t)' if state.get('obj_loss') == 'mean'
                   else 'sum (0.02 + t) BCE(obj_S, t) / S')
                + ' + sum t |box_S - box_T|^2 / S + sum t KL(cls_T || cls_S) / S',
        'optimiser': f'Adam, lr {state.get("lr_w", LR_W)} (weights, BN affine) / {LR_T} (thresholds), cosine to '
                     '5 %, BN statistics frozen',
        'data': '../shared/data/sequences and train_extra/sequences, every 3rd frame, all sequences except '
                'tests/detect/quality.py EVAL and TUNE; crop/flip/gamma/brightness/noise augmentation',
        'thresholds': 'learned per channel (|theta| + 1e-3), from the shipped calibration thresholds',
        'final_log': state['log'][-1] if state['log'] else None}
    json.dump(cfg, open(base + '.json', 'w'), indent=1)
    print('wrote', base + '.safetensors', base + '.json', f'({state["it"]} iterations)')


def parity(args):
    """The student's decoded detections on one image (a 352x352 input is used as it is), in float64
    unless --float32: a float32 pass rounds a few pre-activations across a level boundary that float64
    (and the engine) do not, and at L = 16 such flips move scores by up to ~0.1."""
    net = student(args.levels, args.ckpt or ckpt_path(args.levels))
    dt = torch.float32 if args.float32 else torch.float64
    net = net.to(dt)
    bgr = cv2.imread(args.image, cv2.IMREAD_COLOR)
    h, w = bgr.shape[:2]
    _, x = fastestdet.preprocess(bgr)
    with torch.no_grad():
        out = output_map(*logits(net, torch.from_numpy(x).to(dt)))[0].numpy()
    dets = fastestdet.decode(out, w, h, thresh=args.thresh)
    print(json.dumps([{'box': [round(float(v), 2) for v in d[:4]], 'score': round(float(d[4]), 5),
                       'class': int(d[5])} for d in dets]))


def main():
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument('cmd', choices=['speed', 'train', 'heldout', 'export', 'parity'])
    ap.add_argument('--levels', type=int, default=16)
    ap.add_argument('--iters', type=int, default=900)
    ap.add_argument('--max-seconds', type=float, default=560)
    ap.add_argument('--init', default=None, help='checkpoint to start a new run from')
    ap.add_argument('--ckpt', default=None)
    ap.add_argument('--image', default=None)
    ap.add_argument('--thresh', type=float, default=0.65, help='parity: score threshold of the decoding')
    ap.add_argument('--float32', action='store_true', help='parity: run the twin in float32')
    ap.add_argument('--obj-loss', default='focused', choices=['focused', 'mean'])
    ap.add_argument('--lr-w', type=float, default=2e-4, help='Adam lr of weights and BN affine')
    args = ap.parse_args()
    global OBJ_LOSS, LR_W
    OBJ_LOSS, LR_W = args.obj_loss, args.lr_w
    {'speed': speed, 'train': train, 'heldout': heldout, 'export': export, 'parity': parity}[args.cmd](args)


if __name__ == '__main__':
    main()
