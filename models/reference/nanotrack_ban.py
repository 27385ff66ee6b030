"""NanoTrack v2's anchor-free head (`DepthwiseBAN` with pixel-wise correlation) in PyTorch, with the
state_dict layout of `pretrained/nanotrackv2.pth` (`ban_head.*`), written from the architecture as
NanoTrack's ban_v2 defines it and checked against NanoTrack's ONNX export (`check_onnx`).

Per branch (cls, reg): k = BN(conv1x1(z)), s = BN(conv1x1(x)); p[i] = sum_c k[c, i] s[c] over the
template cells i; channel attention p * sigmoid(fc2(relu(fc1(mean p)))); a tower of 6 x
(dw3x3, pw1x1, BN, ReLU6); a 1x1 prediction (cls: 2 channels; reg: exp of 4 channels = l, t, r, b).

`act` picks the tower activation: nn.ReLU6 (the teacher) or a factory such as QCFS (the student).
`on_off=True` adds ON/OFF pairs (mobilenet_v3.QCFS(signed=True), the identity until levels are set) at
the head's linear values: after conv_kernel and conv_search (`q_kernel`, `q_search`) and after each
tower depthwise conv (`cls_dw_q.i`, `bbox_dw_q.i`), so that every conv but the first depthwise of a
tower takes spikes in the SNN.
"""
import torch
import torch.nn as nn


class CA(nn.Module):
    def __init__(self, c=64):
        super().__init__()
        self.fc1 = nn.Conv2d(c, c, 1)
        self.fc2 = nn.Conv2d(c, c, 1)

    def forward(self, x):
        g = torch.sigmoid(self.fc2(torch.relu(self.fc1(x.mean((2, 3), keepdim=True)))))
        return x * g


def on_off_pair():
    from mobilenet_v3 import QCFS
    return QCFS(signed=True)


class PixelwiseXCorr(nn.Module):
    def __init__(self, c=48, cells=64, on_off=False):
        super().__init__()
        self.CA_layer = CA(cells)
        self.conv_kernel = nn.Sequential(nn.Conv2d(c, c, 1), nn.BatchNorm2d(c))
        self.conv_search = nn.Sequential(nn.Conv2d(c, c, 1), nn.BatchNorm2d(c))
        self.q_kernel = on_off_pair() if on_off else nn.Identity()
        self.q_search = on_off_pair() if on_off else nn.Identity()

    def forward(self, z, x):
        k, s = self.q_kernel(self.conv_kernel(z)), self.q_search(self.conv_search(x))
        b, c, h, w = s.shape
        p = torch.matmul(k.flatten(2).transpose(1, 2), s.flatten(2)).view(b, -1, h, w)
        return self.CA_layer(p)


def tower(cells, hidden, n, act):
    layers, cin = [], cells
    for _ in range(n):
        layers += [nn.Conv2d(cin, cin, 3, padding=1, groups=cin, bias=False), nn.Conv2d(cin, hidden, 1, bias=False),
                   nn.BatchNorm2d(hidden), act()]
        cin = hidden
    return nn.Sequential(*layers)


def run_tower(seq, pairs, x):
    """The tower, with ON/OFF pairs (a ModuleList, or None) after each depthwise conv."""
    if pairs is None:
        return seq(x)
    i = 0
    for m in seq:
        x = m(x)
        if isinstance(m, nn.Conv2d) and m.groups > 1:
            x = pairs[i](x)
            i += 1
    return x


class BanHead(nn.Module):
    def __init__(self, c=48, cells=64, hidden=96, num_convs=6, act=lambda: nn.ReLU6(), on_off=False):
        super().__init__()
        self.corr_pw_reg = PixelwiseXCorr(c, cells, on_off)
        self.corr_pw_cls = PixelwiseXCorr(c, cells, on_off)
        self.cls_pw_tower = tower(cells, hidden, num_convs, act)
        self.bbox_pw_tower = tower(cells, hidden, num_convs, act)
        self.cls_dw_q = nn.ModuleList([on_off_pair() for _ in range(num_convs)]) if on_off else None
        self.bbox_dw_q = nn.ModuleList([on_off_pair() for _ in range(num_convs)]) if on_off else None
        self.cls_pred = nn.Sequential(nn.Conv2d(hidden, 2, 1))
        self.bbox_pred = nn.Sequential(nn.Conv2d(hidden, 4, 1))

    def forward(self, zf, xf):
        cls = self.cls_pred(run_tower(self.cls_pw_tower, self.cls_dw_q, self.corr_pw_cls(zf, xf)))
        reg = torch.exp(self.bbox_pred(run_tower(self.bbox_pw_tower, self.bbox_dw_q, self.corr_pw_reg(zf, xf))))
        return cls, reg


def load_teacher_head(pth, act=lambda: nn.ReLU6()):
    """The head of NanoTrack v2 (`ban_head.*` of the checkpoint), in eval mode."""
    ck = torch.load(pth, map_location='cpu', weights_only=False)
    sd = ck.get('state_dict', ck)
    h = BanHead(act=act)
    own = h.state_dict()
    h.load_state_dict({k[len('ban_head.'):]: v for k, v in sd.items()
                       if k.startswith('ban_head.') and k[len('ban_head.'):] in own}, strict=False)
    missing = [k for k in own if 'ban_head.' + k not in sd and not k.endswith('theta')]
    assert not missing, missing
    return h.eval()


def check_onnx(weights_dir):
    """Max |difference| of cls and reg between this module and NanoTrack's ONNX head on random features."""
    import os
    import numpy as np
    import onnxruntime as ort
    h = load_teacher_head(os.path.join(weights_dir, 'pretrained', 'nanotrackv2.pth'))
    g = torch.Generator().manual_seed(0)
    z, x = torch.rand(1, 48, 8, 8, generator=g) * 2, torch.rand(1, 48, 16, 16, generator=g) * 2
    sess = ort.InferenceSession(os.path.join(weights_dir, 'nanotrackv2', 'nanotrack_head_sim.onnx'))
    oc, orr = sess.run(None, {'input1': z.numpy(), 'input2': x.numpy()})
    with torch.no_grad():
        c, r = h(z, x)
    return float(np.abs(c.numpy() - oc).max()), float(np.abs(r.numpy() - orr).max() / np.abs(orr).max())


if __name__ == '__main__':
    import sys
    e = check_onnx(sys.argv[1] if len(sys.argv) > 1 else '../shared/weights/nanotrack')
    print('BAN head vs NanoTrack v2 ONNX: max |cls - onnx| %.2e, max |reg - onnx| / max |reg| %.2e' % e)
    assert max(e) < 1e-4, e
