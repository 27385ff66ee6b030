"""The shipped spiking tracker: the distilled spiking MobileNetV3 student (train.py's `distil` stage) under
NanoTrack v2's own head (`ban_head.*` of pretrained/nanotrackv2.pth), behind the RGB-DVS fusion of
train.py's `fuse` stage, exported in the engine's format.

    python models/train/compose_ban.py --work models/.cache/train_fused --levels 16 --steps 600 --batch 16 -o models/default

With --levels L every ReLU of the student and every ReLU6 of the head becomes a QCFS activation with L
levels and one threshold per channel, calibrated to the 99.9th percentile of that channel's input over
training pairs (the head's capped at 6, where its ReLU6 clips) and, with --steps N, fine-tuned for N steps so that the QCFS
network's cls/reg maps match NanoTrack v2's own on training pairs (blocks 0-5 frozen, thresholds free), or with
--target float those of the float network it quantises (the same student and head, ReLU / ReLU6).
Without --levels the export is the plain ReLU/ReLU6 network (ANN only; the engine calibrates SNN
thresholds at init)."""
import argparse
import copy
import fnmatch
import os
import sys

import torch
import torch.nn as nn
from safetensors.torch import load_file

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)
sys.path.insert(0, os.path.join(os.path.dirname(HERE), 'reference'))
import data  # noqa: E402
import mobilenet_v3  # noqa: E402
import nanotrack_ban  # noqa: E402
import nets  # noqa: E402
import train  # noqa: E402
from mobilenet_v3 import QCFS  # noqa: E402

# NanoTrack v2's tracking hyper-parameters (its configv2.yaml): the head was trained for them
TRACK = {'penalty_k': 0.148, 'window_influence': 0.462, 'lr': 0.39, 'context_amount': 0.5,
         'exemplar_size': 127, 'instance_size': 255, 'base_size': 7, 'anchor': {'stride': 16}}


class BanModel(nn.Module):
    def __init__(self, student, head):
        super().__init__()
        self.backbone = student
        self.ban_head = head

    def forward(self, z, x):
        return self.ban_head(self.backbone(z), self.backbone(x))


def config(name, levels, tracker=None, provenance=None):
    t = dict(TRACK)
    t.update(tracker or {})
    c = {'name': name,
         'architecture': {'backbone': {'type': 'mobilenet_v3_small'},
                          'head': {'type': 'pixelwise_ban', 'in_channels': 48, 'cells': 64, 'hidden': 96, 'num_convs': 6},
                          'fusion': {'size': 127}},
         'tracker': t,
         'snn': {'timesteps': levels or 32, 'normalisation': {'method': 'max'}, 'v_init': 0.5},
         'provenance': provenance or {}}
    if levels:
        c['snn']['qcfs_levels'] = levels
    return c


def build(a, levels=None):
    """The distilled student (<work>/distil.pt) under NanoTrack v2's head; with `levels` (default
    a.levels; 0: none, the float network) the head's ReLU6 are QCFS(cap=6) modules (ReLU6 until
    levels are set)."""
    student = mobilenet_v3.MobileNetV3Small(teacher=False)
    ck = torch.load(os.path.join(a.work, 'distil.pt'), map_location='cpu', weights_only=False)
    student.load_state_dict(ck['modules']['student'])
    levels = a.levels if levels is None else levels
    head = nanotrack_ban.load_teacher_head(os.path.join(a.weights, 'nanotrack', 'pretrained', 'nanotrackv2.pth'),
                                           act=(lambda: QCFS(cap=6.0)) if levels else (lambda: nn.ReLU6()))
    return BanModel(student, head).eval()


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument('--work', default=os.path.join(HERE, '..', '.cache', 'train_fused'))
    ap.add_argument('--weights', default=os.path.join(HERE, '..', '..', '..', 'shared', 'weights'))
    ap.add_argument('--fusion-from', default=None,
                    help="where the trained fusion.* tensors come from: a .safetensors, or a train.py checkpoint "
                         "(default: <work>/fuse.pt, train.py's fuse stage)")
    ap.add_argument('--no-fusion', action='store_true', help='RGB only: no fusion tensors (the default since 2026-12-18)')
    ap.add_argument('--grey', type=float, default=0.0, help='probability of a grey training pair')
    ap.add_argument('--dark', type=float, default=0.0, help='probability of a low-light training pair')
    ap.add_argument('--levels', type=int, default=None)
    ap.add_argument('--site-levels', action='append', default=[], metavar='PATTERN=L',
                    help='QCFS levels of the sites whose module names match the fnmatch PATTERN (with --levels; '
                         'as on_off.py\'s: the JSON\'s snn.site_levels, by engine site name)')
    ap.add_argument('--steps', type=int, default=0, help='QCFS fine-tuning steps (with --levels)')
    ap.add_argument('--batch', type=int, default=8)
    ap.add_argument('--target', choices=TARGETS, default='teacher',
                    help='what the QCFS fine-tuning matches: NanoTrack v2, or the float student under its head')
    ap.add_argument('--seed', type=int, default=0)
    ap.add_argument('--threads', type=int, default=2)
    ap.add_argument('--name', default='spiketrack_nanoban')
    ap.add_argument('-o', '--out', required=True)
    a = ap.parse_args()
    torch.set_num_threads(a.threads)
    torch.manual_seed(a.seed)
    model = build(a)
    src = a.fusion_from or os.path.join(a.work, 'fuse.pt')
    if a.no_fusion:
        fusion = {}
    elif src.endswith('.safetensors'):
        fusion = {k: v for k, v in load_file(src).items() if k.startswith('fusion.')}
    else:
        sd = torch.load(src, map_location='cpu', weights_only=False)['modules']['model']
        fusion = {k: v.float() for k, v in sd.items() if k.startswith('fusion.')}
    assert fusion or a.no_fusion, 'no fusion.* tensors in ' + src
    own = {}
    if a.levels:
        pairs = data.Pairs(os.path.join(a.work, 'cache.npz'), seed=a.seed + 3, grey=a.grey, dark=a.dark)
        calibrate(model, pairs)
        nets.set_levels(model, a.levels)
        own = site_levels(model, a.site_levels)
        if a.steps:
            fine_tune(a, model, target(a), pairs)
    provenance = {'backbone': 'spiking MobileNetV3-small student distilled from NanoTrack v2 (models/train/train.py distil)',
                  'head': 'NanoTrack v2 ban_head (pretrained/nanotrackv2.pth, Apache-2.0)',
                  'fusion': 'none (RGB only)' if a.no_fusion else
                  'RGB-DVS fusion trained in models/train/train.py fuse (' + os.path.basename(src) + ')',
                  'script': 'models/train/compose_ban.py ' + ' '.join(sys.argv[1:])}
    cfg = config(a.name, a.levels, provenance=provenance)
    if own:
        cfg['snn']['site_levels'] = own
    if a.no_fusion:
        del cfg['architecture']['fusion']
    nets.export(model, cfg, a.out, extra=fusion)
    print('wrote', a.out + '.json', a.out + '.safetensors')


def calibrate(model, pairs):
    """Each QCFS site's per-channel thresholds at the 99.9th percentile of its input over 8 batches of 8
    of `pairs` (mobilenet_v3.calibrate_per_channel), the head's capped at 6 (where its ReLU6 clips)."""
    def run():
        with torch.no_grad():
            for _ in range(8):
                z, _, x, _ = (torch.from_numpy(v) for v in pairs.sample(8)[:4])
                model(z, x)
    mobilenet_v3.calibrate_per_channel(model, run)
    for _, m in model.ban_head.named_modules():
        if isinstance(m, QCFS):
            m.theta.data.clamp_(max=6.0)


def site_levels(model, specs, own=None):
    """Sets the levels of the QCFS modules whose names match a `PATTERN=L` of `specs` (fnmatch), and of
    the sites already in `own` (engine site name -> L); returns `own` with the new ones added."""
    own = dict(own or {})
    mods = dict(model.named_modules())
    for q, site in nets.all_sites(model).items():
        for spec in specs:
            pat, lv = spec.rsplit('=', 1)
            if fnmatch.fnmatch(q, pat):
                own[site] = int(lv)
        if site in own:
            mods[q].levels = own[site]
    return own


def teacher(a):
    """NanoTrack v2 itself (its MobileNetV3 with SE and HardSwish, and its head)."""
    ck = os.path.join(a.weights, 'nanotrack', 'pretrained', 'nanotrackv2.pth')
    return BanModel(mobilenet_v3.load_teacher(ck), nanotrack_ban.load_teacher_head(ck)).eval()


TARGETS = ('teacher', 'float')


def target(a):
    """The network whose cls / reg maps the fine-tuning matches (`a.target`): NanoTrack v2 itself
    ('teacher'), or the float network being converted ('float': the distilled ReLU student of
    <work>/distil.pt under NanoTrack v2's head with its ReLU6, no QCFS, no fusion; frozen)."""
    if a.target == 'teacher':
        return teacher(a)
    net = build(a, levels=0)
    for p in net.parameters():
        p.requires_grad = False
    return net


def own_ann(model):
    """A frozen copy of `model` run as its QCFS ANN: z, x -> (cls logits, reg distances), the target
    of self-distillation (hybrid.py and sparsify.py with --target ann)."""
    ann = copy.deepcopy(model).eval()
    for p in ann.parameters():
        p.requires_grad = False
    return lambda z, x: ann.ban_head(ann.backbone(z), ann.backbone(x))


def fine_tune(a, model, ref, pairs):
    """Matches the QCFS network's maps to NanoTrack v2's on training pairs: cls logits and log reg (MSE)."""
    for i, blk in enumerate(model.backbone.features):
        for p in blk.parameters():
            p.requires_grad = i >= 6 or False
    for n, p in model.named_parameters():
        if n.endswith('.theta'):
            p.requires_grad = True
    thetas = [p for n, p in model.named_parameters() if n.endswith('.theta')]
    rest = [p for n, p in model.named_parameters() if p.requires_grad and not n.endswith('.theta')]
    opt = torch.optim.Adam([{'params': rest, 'lr': 1e-4}, {'params': thetas, 'lr': 5e-3}])
    train.train_keeping_bn_statistics(model)
    for step in range(a.steps):
        z, _, x, _ = (torch.from_numpy(v) for v in pairs.sample(a.batch)[:4])
        with torch.no_grad():
            rc, rr = ref(z, x)
        c, r = model(z, x)
        loss = train.head_loss(c, r, rc, rr)
        opt.zero_grad()
        loss.backward()
        opt.step()
        if step % 20 == 0 or step == a.steps - 1:
            print(f'fine-tune {step}/{a.steps}: loss {loss.item():.4f}', flush=True)
    model.eval()


if __name__ == '__main__':
    main()
