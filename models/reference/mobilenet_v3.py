"""MobileNetV3-small features as NanoTrack v2 builds them (the teacher), and spiketrack's spiking student.

Both share NanoTrack's state_dict layout (`backbone.features.N.conv.M`) so the student starts from the
teacher's convolutions. Block settings `(kernel, expansion, out, SE, HardSwish, stride)`, features.1-8
(features.0 = conv3x3/2 16 + BN + HardSwish); total stride 16, 255 -> 16x16, 127 -> 8x8, 48 channels:

    (3, 16, 16, SE, -, 2) (3, 72, 24, -, -, 2) (3, 88, 24, -, -, 1) (5, 96, 40, SE, HS, 2)
    (5, 240, 40, SE, HS, 1) (5, 240, 40, SE, HS, 1) (5, 120, 48, SE, HS, 1) (5, 144, 48, SE, HS, 1)

A block is `[expand 1x1 + BN + act] -> depthwise kxk/s + BN -> [SE] -> act -> project 1x1 + BN`, plus
the input when stride is 1 and channels match (features.1 has no expansion and puts SE after its act).

The student keeps every convolution and replaces what does not convert to integrate-and-fire neurons:
HardSwish -> ReLU (or QCFS), and each SE gate -> nothing (its mean gate over data is folded into the BN
before it at initialisation, `fold_se_means`). Its activations are ReLU, or QCFS with L levels and one
learned threshold per layer (Bu et al. 2022), so the converted SNN is lossless at T = L.
"""
import math

import torch
import torch.nn as nn
import torch.nn.functional as F

SETTINGS = [(3, 16, 16, True, False, 2), (3, 72, 24, False, False, 2), (3, 88, 24, False, False, 1),
            (5, 96, 40, True, True, 2), (5, 240, 40, True, True, 1), (5, 240, 40, True, True, 1),
            (5, 120, 48, True, True, 1), (5, 144, 48, True, True, 1)]


def make_divisible(v, divisor=8):
    n = max(divisor, int(v + divisor / 2) // divisor * divisor)
    return n + divisor if n < 0.9 * v else n


class HSigmoid(nn.Module):
    def forward(self, x):
        return F.relu6(x + 3) / 6


class HSwish(nn.Module):
    def forward(self, x):
        return x * F.relu6(x + 3) / 6


class SELayer(nn.Module):
    def __init__(self, c):
        super().__init__()
        h = make_divisible(c // 4)
        self.fc = nn.Sequential(nn.Linear(c, h), nn.ReLU(inplace=True), nn.Linear(h, c), HSigmoid())

    def gate(self, x):
        return self.fc(x.mean((2, 3)))[:, :, None, None]

    def forward(self, x):
        return x * self.gate(x)


class Floor(torch.autograd.Function):
    """floor with a straight-through gradient."""

    @staticmethod
    def forward(ctx, x):
        return torch.floor(x)

    @staticmethod
    def backward(ctx, g):
        return g


class QCFS(nn.Module):
    """ReLU (ReLU6 with cap=6) when `levels` is None; else theta * clamp(floor(x L / theta + 1/2) / L, 0, 1)
    (QCFS), theta learned.

    `signed=True` is an ON/OFF pair of QCFS neurons on a linear value (the identity when `levels` is
    None): `q(x) - q(-x) = sign(x) theta clamp(floor(|x| L / theta + 1/2) / L, 0, 1)`; the engine fires
    it as two IF populations, one driven by x, the other by -x (`Runner::fire_on_off`).

    `theta` starts at the layer's activation scale (set by `calibrate`), one value per layer."""

    def __init__(self, levels=None, cap=None, signed=False):
        super().__init__()
        self.levels = levels
        self.cap = cap
        self.signed = signed
        self.theta = nn.Parameter(torch.tensor(6.0))
        self.record = None  # a list while calibrating

    def forward(self, x):
        if self.record is not None:
            self.record.append((x.abs() if self.signed else x).detach().flatten()[::97].clone())
        if self.levels is None:
            if self.signed:
                return x
            return F.relu(x) if self.cap is None else torch.clamp(x, 0, self.cap)
        L, t = self.levels, self.theta.abs() + 1e-3
        if t.dim() == 1:  # one threshold per channel (per_channel)
            t = t.view(1, -1, 1, 1)
        if self.signed:
            return torch.sign(x) * t * torch.clamp(Floor.apply(x.abs() * L / t + 0.5) / L, 0, 1)
        return t * torch.clamp(Floor.apply(x * L / t + 0.5) / L, 0, 1)

    def per_channel(self, c):
        """Turns theta into one learned threshold per channel (all starting at the layer's value)."""
        self.theta = nn.Parameter(self.theta.detach().reshape(1).repeat(c).clone())
        return self


def conv_bn(cin, cout, k, s, groups=1):
    return [nn.Conv2d(cin, cout, k, s, (k - 1) // 2, groups=groups, bias=False), nn.BatchNorm2d(cout)]


class Block(nn.Module):
    """An inverted residual in NanoTrack's layout; `teacher` keeps HardSwish and SE."""

    def __init__(self, cin, k, exp, cout, se, hs, s, teacher, levels=None, on_off=False):
        super().__init__()
        self.residual = s == 1 and cin == cout
        # on_off: the block's (linear) output fires as ON/OFF pairs, so the next layer gets spikes
        self.out = QCFS(levels, signed=True) if on_off else nn.Identity()
        act = (lambda: HSwish() if hs else nn.ReLU(inplace=True)) if teacher else (lambda: QCFS(levels))
        gate = (lambda: SELayer(exp) if se else nn.Identity()) if teacher else nn.Identity
        if cin == exp:
            layers = conv_bn(exp, exp, k, s, exp) + [act(), gate()] + conv_bn(exp, cout, 1, 1)
        else:
            layers = conv_bn(cin, exp, 1, 1) + [act()] + conv_bn(exp, exp, k, s, exp) + [gate(), act()] \
                + conv_bn(exp, cout, 1, 1)
        self.conv = nn.Sequential(*layers)

    def forward(self, x):
        y = self.conv(x)
        return self.out(x + y if self.residual else y)


class MobileNetV3Small(nn.Module):
    """features.0-8; returns the outputs of the blocks in `taps` (default: the last, 48 channels)."""

    def __init__(self, teacher=False, levels=None, on_off=False):
        super().__init__()
        stem = conv_bn(3, 16, 3, 2) + [HSwish() if teacher else QCFS(levels)]
        blocks, cin = [nn.Sequential(*stem)], 16
        for k, exp, cout, se, hs, s in SETTINGS:
            blocks.append(Block(cin, k, exp, cout, se, hs, s, teacher, levels, on_off))
            cin = cout
        self.features = nn.Sequential(*blocks)

    def forward(self, x, taps=(8,)):
        outs = []
        for i, f in enumerate(self.features):
            x = f(x)
            if i in taps:
                outs.append(x)
        return outs if len(taps) > 1 else outs[0]


def load_teacher(path):
    """NanoTrack v2's backbone with its weights (`pretrained/nanotrackv2.pth`), in eval mode."""
    ckpt = torch.load(path, map_location='cpu', weights_only=False)
    sd = ckpt.get('state_dict', ckpt)
    t = MobileNetV3Small(teacher=True)
    t.load_state_dict({k[len('backbone.'):]: v for k, v in sd.items() if k.startswith('backbone.')})
    return t.eval()


def student_from_teacher(teacher, levels=None):
    """A student with every convolution and BN copied from `teacher` (SE and HardSwish dropped)."""
    s = MobileNetV3Small(teacher=False, levels=levels)
    own = s.state_dict()
    s.load_state_dict({k: v for k, v in teacher.state_dict().items() if k in own}, strict=False)
    missing = [k for k in own if k not in teacher.state_dict() and not k.endswith('theta')]
    assert not missing, missing
    return s


@torch.no_grad()
def fold_se_means(teacher, student, crops):
    """Scales the BN before each SE gate by the gate's mean over `crops` (a [B,3,H,W] batch): since the
    gate g > 0 is per channel, act(g * bn(x)) = act(bn'(x)) with bn' = g * bn for ReLU."""
    gates = {}

    def hook(name):
        def f(mod, inp, out):
            gates[name] = mod.gate(inp[0]).mean(0).flatten()
        return f
    hs = [m.register_forward_hook(hook(n)) for n, m in teacher.named_modules() if isinstance(m, SELayer)]
    teacher(crops)
    for h in hs:
        h.remove()
    mods = dict(student.named_modules())
    for name, g in gates.items():
        # features.N.conv.I is the SE; the BN before it is conv.(I-1) in features.1 (after act: I-2) or conv.(I-1)
        blk, idx = name.rsplit('.', 1)
        idx = int(idx)
        bn = mods[f'{blk}.{idx - 2}'] if isinstance(mods.get(f'{blk}.{idx - 1}'), QCFS) else mods[f'{blk}.{idx - 1}']
        bn.weight.mul_(g)
        bn.bias.mul_(g)


def qcfs_modules(model):
    return [(n, m) for n, m in model.named_modules() if isinstance(m, QCFS)]


def set_levels(model, levels):
    for _, m in qcfs_modules(model):
        m.levels = levels


@torch.no_grad()
def calibrate_per_channel(model, run, pct=99.9, only=None):
    """Sets each QCFS's per-channel thetas (see QCFS.per_channel) to the `pct` percentile of the
    positive part of its input (of |input| for an ON/OFF pair), channel by channel, over `run()`; a
    channel that never activates keeps the layer's percentile. `only(name, module)` picks the
    modules to calibrate (default: all)."""
    mods = [(n, m) for n, m in qcfs_modules(model) if only is None or only(n, m)]
    hooks, rec = [], {}
    for n, m in mods:
        def hook(mod, inp, out, n=n):
            x = inp[0].detach().transpose(0, 1).flatten(1)
            if mod.signed:
                x = x.abs()
            rec.setdefault(n, []).append(x[:, ::7].clone())
        hooks.append(m.register_forward_hook(hook))
    run()
    for h in hooks:
        h.remove()
    for n, m in mods:
        v = torch.cat(rec[n], 1)
        layer = v[v > 0]
        fallback = float(torch.quantile(layer[:1_000_000], pct / 100)) if layer.numel() else 1.0
        th = []
        for row in v:
            p = row[row > 0]
            th.append(float(torch.quantile(p, pct / 100)) if p.numel() >= 16 else fallback)
        m.theta = nn.Parameter(torch.tensor(th))


@torch.no_grad()
def calibrate(model, run, pct=99.9):
    """Sets each QCFS theta to the `pct` percentile of its input over `run()` (positive part)."""
    mods = qcfs_modules(model)
    for _, m in mods:
        m.record = []
    run()
    for _, m in mods:
        v = torch.cat(m.record)
        v = v[v > 0]
        m.theta.fill_(float(torch.quantile(v[:1_000_000], pct / 100)) if v.numel() else 1.0)
        m.record = None


def macs(model, size):
    """Dense MACs of the convolutions for one `size` x `size` input."""
    total = 0

    def hook(m, i, o):
        nonlocal total
        total += o.numel() // o.shape[0] * (m.in_channels // m.groups) * m.kernel_size[0] * m.kernel_size[1]
    hs = [m.register_forward_hook(hook) for m in model.modules() if isinstance(m, nn.Conv2d)]
    with torch.no_grad():
        model(torch.zeros(1, 3, size, size))
    for h in hs:
        h.remove()
    return total


if __name__ == '__main__':  # python models/reference/mobilenet_v3.py: teacher vs its ONNX export
    import os
    import sys
    import numpy as np
    w = sys.argv[1] if len(sys.argv) > 1 else os.path.join(os.path.dirname(__file__), '../../../shared/weights')
    t = load_teacher(os.path.join(w, 'nanotrack/pretrained/nanotrackv2.pth'))
    x = torch.rand(1, 3, 255, 255) * 255
    y = t(x)
    import onnxruntime as ort
    sess = ort.InferenceSession(os.path.join(w, 'nanotrack/nanotrackv2/nanotrack_backbone_sim.onnx'))
    o = sess.run(None, {sess.get_inputs()[0].name: x.numpy()})[0]
    print('teacher vs onnx max abs diff', float(np.abs(o - y.detach().numpy()).max()), 'scale', float(np.abs(o).max()))
    print('MACs at 255: teacher', macs(t, 255), 'student', macs(student_from_teacher(t), 255))
