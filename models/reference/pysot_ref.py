"""Independent PyTorch reference of pysot's SiamRPN networks and tracking step.

Written from pysot's definitions (STVIR/pysot: models/backbone/{alexnet,resnet_atrous,mobile_v2}.py,
models/neck/neck.py, models/head/rpn.py, tracker/siamrpn_tracker.py, tracker/base_tracker.py), with
the same module names so `state_dict()` keys are pysot's. Two additions for small test models, both
defaulting to pysot's values: ResNet-50 `blocks` and `base_width`.

Used by make_fixtures.py to write the golden fixtures the Rust tests compare against.
"""
import math

import cv2
import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F


# ---------------------------------------------------------------- backbones
class AlexNetLegacy(nn.Module):
    def __init__(self, width_mult=1.0):
        super().__init__()
        c = [3] + [int(x * width_mult) for x in [96, 256, 384, 384, 256]]
        self.features = nn.Sequential(
            nn.Conv2d(c[0], c[1], 11, stride=2), nn.BatchNorm2d(c[1]), nn.MaxPool2d(3, 2), nn.ReLU(inplace=True),
            nn.Conv2d(c[1], c[2], 5), nn.BatchNorm2d(c[2]), nn.MaxPool2d(3, 2), nn.ReLU(inplace=True),
            nn.Conv2d(c[2], c[3], 3), nn.BatchNorm2d(c[3]), nn.ReLU(inplace=True),
            nn.Conv2d(c[3], c[4], 3), nn.BatchNorm2d(c[4]), nn.ReLU(inplace=True),
            nn.Conv2d(c[4], c[5], 3), nn.BatchNorm2d(c[5]))
        self.out_channels = [c[5]]

    def forward(self, x):
        return [self.features(x)]


class Bottleneck(nn.Module):
    def __init__(self, inplanes, planes, stride=1, downsample=None, dilation=1):
        super().__init__()
        self.conv1 = nn.Conv2d(inplanes, planes, 1, bias=False)
        self.bn1 = nn.BatchNorm2d(planes)
        padding = 2 - stride
        if downsample is not None and dilation > 1:
            dilation = dilation // 2
            padding = dilation
        if dilation > 1:
            padding = dilation
        self.conv2 = nn.Conv2d(planes, planes, 3, stride=stride, padding=padding, dilation=dilation, bias=False)
        self.bn2 = nn.BatchNorm2d(planes)
        self.conv3 = nn.Conv2d(planes, planes * 4, 1, bias=False)
        self.bn3 = nn.BatchNorm2d(planes * 4)
        self.relu = nn.ReLU(inplace=True)
        self.downsample = downsample

    def forward(self, x):
        out = self.relu(self.bn1(self.conv1(x)))
        out = self.relu(self.bn2(self.conv2(out)))
        out = self.bn3(self.conv3(out))
        res = x if self.downsample is None else self.downsample(x)
        return self.relu(out + res)


class ResNet50(nn.Module):
    def __init__(self, used_layers, blocks=(3, 4, 6, 3), base_width=64):
        super().__init__()
        self.inplanes = base_width
        self.conv1 = nn.Conv2d(3, base_width, 7, stride=2, padding=0, bias=False)
        self.bn1 = nn.BatchNorm2d(base_width)
        self.relu = nn.ReLU(inplace=True)
        self.maxpool = nn.MaxPool2d(3, 2, 1)
        self.layer1 = self._make_layer(base_width, blocks[0])
        self.layer2 = self._make_layer(base_width * 2, blocks[1], stride=2)
        self.used_layers = used_layers
        self.layer3 = self._make_layer(base_width * 4, blocks[2], dilation=2) if 3 in used_layers else None
        self.layer4 = self._make_layer(base_width * 8, blocks[3], dilation=4) if 4 in used_layers else None

    def _make_layer(self, planes, blocks, stride=1, dilation=1):
        downsample = None
        if stride != 1 or self.inplanes != planes * 4:
            if stride == 1 and dilation == 1:
                downsample = nn.Sequential(nn.Conv2d(self.inplanes, planes * 4, 1, stride=stride, bias=False), nn.BatchNorm2d(planes * 4))
            else:
                dd, pad = (dilation // 2, dilation // 2) if dilation > 1 else (1, 0)
                downsample = nn.Sequential(nn.Conv2d(self.inplanes, planes * 4, 3, stride=stride, padding=pad, dilation=dd, bias=False),
                                           nn.BatchNorm2d(planes * 4))
        layers = [Bottleneck(self.inplanes, planes, stride, downsample, dilation)]
        self.inplanes = planes * 4
        layers += [Bottleneck(self.inplanes, planes, dilation=dilation) for _ in range(1, blocks)]
        return nn.Sequential(*layers)

    def forward(self, x):
        x_ = self.relu(self.bn1(self.conv1(x)))
        p1 = self.layer1(self.maxpool(x_))
        p2 = self.layer2(p1)
        p3 = self.layer3(p2) if self.layer3 is not None else p2
        p4 = self.layer4(p3) if self.layer4 is not None else p3
        out = [x_, p1, p2, p3, p4]
        return [out[i] for i in self.used_layers]


def conv_bn(inp, oup, stride, padding=1):
    return nn.Sequential(nn.Conv2d(inp, oup, 3, stride, padding, bias=False), nn.BatchNorm2d(oup), nn.ReLU6(inplace=True))


class InvertedResidual(nn.Module):
    def __init__(self, inp, oup, stride, expand_ratio, dilation=1):
        super().__init__()
        self.use_res_connect = stride == 1 and inp == oup
        padding = dilation if dilation > 1 else 2 - stride
        h = inp * expand_ratio
        self.conv = nn.Sequential(
            nn.Conv2d(inp, h, 1, 1, 0, bias=False), nn.BatchNorm2d(h), nn.ReLU6(inplace=True),
            nn.Conv2d(h, h, 3, stride, padding, dilation=dilation, groups=h, bias=False), nn.BatchNorm2d(h), nn.ReLU6(inplace=True),
            nn.Conv2d(h, oup, 1, 1, 0, bias=False), nn.BatchNorm2d(oup))

    def forward(self, x):
        return x + self.conv(x) if self.use_res_connect else self.conv(x)


class MobileNetV2(nn.Sequential):
    SETTINGS = [[1, 16, 1, 1, 1], [6, 24, 2, 2, 1], [6, 32, 3, 2, 1], [6, 64, 4, 1, 2], [6, 96, 3, 1, 2], [6, 160, 3, 1, 4], [6, 320, 1, 1, 4]]

    def __init__(self, width_mult=1.0, used_layers=(3, 5, 7)):
        super().__init__()
        inp = int(32 * width_mult)
        self.add_module('layer0', conv_bn(3, inp, 2, 0))
        last_dilation = 1
        self.used_layers = used_layers
        self.channels = [inp]
        for idx, (t, c, n, s, d) in enumerate(self.SETTINGS, start=1):
            oup = int(c * width_mult)
            layers = []
            for i in range(n):
                if i == 0:
                    dd = d if d == last_dilation else max(d // 2, 1)
                    layers.append(InvertedResidual(inp, oup, s, t, dd))
                else:
                    layers.append(InvertedResidual(inp, oup, 1, t, d))
                inp = oup
            last_dilation = d
            self.channels.append(oup)
            self.add_module('layer%d' % idx, nn.Sequential(*layers))

    def forward(self, x):
        outs = []
        for i in range(8):
            x = getattr(self, 'layer%d' % i)(x)
            outs.append(x)
        return [outs[i] for i in self.used_layers]


# ---------------------------------------------------------------- neck and heads
class AdjustLayer(nn.Module):
    def __init__(self, cin, cout, center_size=7, crop=True):
        super().__init__()
        self.downsample = nn.Sequential(nn.Conv2d(cin, cout, 1, bias=False), nn.BatchNorm2d(cout))
        self.center_size = center_size
        self.crop = crop  # spiketrack's NeckConfig.crop (pysot always crops)

    def forward(self, x):
        x = self.downsample(x)
        if self.crop and x.size(3) < 20:
            l = (x.size(3) - self.center_size) // 2
            x = x[:, :, l:l + self.center_size, l:l + self.center_size]
        return x


class AdjustAllLayer(nn.Module):
    def __init__(self, cins, couts, center_size=7, crop=True):
        super().__init__()
        self.num = len(couts)
        if self.num == 1:
            self.downsample = AdjustLayer(cins[0], couts[0], center_size, crop)
        else:
            for i in range(self.num):
                self.add_module('downsample%d' % (i + 2), AdjustLayer(cins[i], couts[i], center_size, crop))

    def forward(self, feats):
        if self.num == 1:
            return [self.downsample(feats[0])]
        return [getattr(self, 'downsample%d' % (i + 2))(f) for i, f in enumerate(feats)]


def xcorr_depthwise(x, kernel):
    b, c = kernel.size(0), kernel.size(1)
    x = x.view(1, b * c, x.size(2), x.size(3))
    kernel = kernel.view(b * c, 1, kernel.size(2), kernel.size(3))
    out = F.conv2d(x, kernel, groups=b * c)
    return out.view(b, c, out.size(2), out.size(3))


class DepthwiseXCorr(nn.Module):
    def __init__(self, cin, hidden, cout, k=3):
        super().__init__()
        self.conv_kernel = nn.Sequential(nn.Conv2d(cin, hidden, k, bias=False), nn.BatchNorm2d(hidden), nn.ReLU(inplace=True))
        self.conv_search = nn.Sequential(nn.Conv2d(cin, hidden, k, bias=False), nn.BatchNorm2d(hidden), nn.ReLU(inplace=True))
        self.head = nn.Sequential(nn.Conv2d(hidden, hidden, 1, bias=False), nn.BatchNorm2d(hidden), nn.ReLU(inplace=True),
                                  nn.Conv2d(hidden, cout, 1))

    def forward(self, kernel, search):
        return self.head(xcorr_depthwise(self.conv_search(search), self.conv_kernel(kernel)))


class DepthwiseRPN(nn.Module):
    def __init__(self, anchor_num, cin, cout):
        super().__init__()
        self.cls = DepthwiseXCorr(cin, cout, 2 * anchor_num)
        self.loc = DepthwiseXCorr(cin, cout, 4 * anchor_num)

    def forward(self, z, x):
        return self.cls(z, x), self.loc(z, x)


class MultiRPN(nn.Module):
    def __init__(self, anchor_num, cins, weighted=False):
        super().__init__()
        self.weighted = weighted
        for i, c in enumerate(cins):
            self.add_module('rpn%d' % (i + 2), DepthwiseRPN(anchor_num, c, c))
        if weighted:
            self.cls_weight = nn.Parameter(torch.ones(len(cins)))
            self.loc_weight = nn.Parameter(torch.ones(len(cins)))

    def forward(self, zs, xs):
        cls, loc = [], []
        for i, (z, x) in enumerate(zip(zs, xs), start=2):
            c, l = getattr(self, 'rpn%d' % i)(z, x)
            cls.append(c)
            loc.append(l)
        if self.weighted:
            cw, lw = F.softmax(self.cls_weight, 0), F.softmax(self.loc_weight, 0)
            return sum(c * cw[i] for i, c in enumerate(cls)), sum(l * lw[i] for i, l in enumerate(loc))
        return sum(cls) / len(cls), sum(loc) / len(loc)


class ModelBuilder(nn.Module):
    """pysot's ModelBuilder for the architectures of spiketrack's model JSON."""

    def __init__(self, arch):
        super().__init__()
        b = arch['backbone']
        if b['type'] == 'alexnet_legacy':
            self.backbone = AlexNetLegacy(b.get('width_mult', 1.0))
        elif b['type'] == 'resnet50':
            self.backbone = ResNet50(b['used_layers'], tuple(b.get('blocks', (3, 4, 6, 3))), b.get('base_width', 64))
        elif b['type'] == 'mobilenet_v2':
            self.backbone = MobileNetV2(b['width_mult'], b['used_layers'])
        elif b['type'] == 'mobilenet_v3_small':  # spiketrack's default backbone (mobilenet_v3.py)
            from mobilenet_v3 import MobileNetV3Small
            self.backbone = MobileNetV3Small(on_off=b.get('on_off', False))
        else:
            raise ValueError(b['type'])
        n = arch.get('neck')
        if n:
            self.neck = AdjustAllLayer(n['in_channels'], n['out_channels'], n.get('center_size', 7), n.get('crop', True))
        if arch.get('fusion'):
            from fusion_ref import RgbDvsFusion
            self.fusion = RgbDvsFusion(arch['fusion']['size'])
        h = arch['head']
        if h['type'] == 'pixelwise_ban':  # NanoTrack v2's anchor-free head (nanotrack_ban.py)
            from nanotrack_ban import BanHead
            self.ban_head = BanHead(h['in_channels'], h['cells'], h['hidden'], h['num_convs'], on_off=h.get('on_off', False))
        elif h['type'] == 'depthwise_rpn':
            self.rpn_head = DepthwiseRPN(h['anchor_num'], h['in_channels'], h['out_channels'])
        else:
            self.rpn_head = MultiRPN(h['anchor_num'], h['in_channels'], h['weighted'])

    def features(self, x):
        f = self.backbone(x)
        f = f if isinstance(f, (list, tuple)) else [f]
        return self.neck(f) if hasattr(self, 'neck') else f

    def template(self, z):
        self.zf = self.features(z)

    def track(self, x):
        xf = self.features(x)
        if hasattr(self, 'ban_head'):
            cls, loc = self.ban_head(self.zf[0], xf[0])
            return {'cls': cls, 'loc': loc, 'xf': xf}
        zf, xf_ = (self.zf[0], xf[0]) if isinstance(self.rpn_head, DepthwiseRPN) else (self.zf, xf)
        cls, loc = self.rpn_head(zf, xf_)
        return {'cls': cls, 'loc': loc, 'xf': xf}


# ---------------------------------------------------------------- tracker (pysot's SiamRPNTracker)
def get_subwindow(im, pos, model_sz, original_sz, avg_chans):
    sz = original_sz
    c = (original_sz + 1) / 2
    xmin = np.floor(pos[0] - c + 0.5)
    xmax = xmin + sz - 1
    ymin = np.floor(pos[1] - c + 0.5)
    ymax = ymin + sz - 1
    lp, tp = int(max(0., -xmin)), int(max(0., -ymin))
    rp, bp = int(max(0., xmax - im.shape[1] + 1)), int(max(0., ymax - im.shape[0] + 1))
    xmin, xmax, ymin, ymax = xmin + lp, xmax + lp, ymin + tp, ymax + tp
    r, cc, k = im.shape
    if any([tp, bp, lp, rp]):
        te = np.zeros((r + tp + bp, cc + lp + rp, k), np.uint8)
        te[tp:tp + r, lp:lp + cc, :] = im
        if tp:
            te[0:tp, lp:lp + cc, :] = avg_chans
        if bp:
            te[r + tp:, lp:lp + cc, :] = avg_chans
        if lp:
            te[:, 0:lp, :] = avg_chans
        if rp:
            te[:, cc + lp:, :] = avg_chans
        patch = te[int(ymin):int(ymax + 1), int(xmin):int(xmax + 1), :]
    else:
        patch = im[int(ymin):int(ymax + 1), int(xmin):int(xmax + 1), :]
    if not np.array_equal(model_sz, original_sz):
        patch = cv2.resize(patch, (model_sz, model_sz))
    return patch  # HWC uint8 BGR


def to_tensor(patch):
    return torch.from_numpy(patch.transpose(2, 0, 1)[None].astype(np.float32))


def generate_anchor(stride, ratios, scales, score_size):
    """pysot's Anchors + the tracker's tiling: [A*S*S, 4] (cx, cy, w, h) relative to the crop centre."""
    anchor_num = len(ratios) * len(scales)
    size = stride * stride
    base = np.zeros((anchor_num, 4), dtype=np.float32)
    i = 0
    for r in ratios:
        ws = int(math.sqrt(size * 1. / r))
        hs = int(ws * r)
        for s in scales:
            w, h = ws * s, hs * s
            base[i] = [-w * 0.5, -h * 0.5, w * 0.5, h * 0.5]
            i += 1
    x1, y1, x2, y2 = base[:, 0], base[:, 1], base[:, 2], base[:, 3]
    anchor = np.stack([(x1 + x2) * 0.5, (y1 + y2) * 0.5, x2 - x1, y2 - y1], 1)
    S = score_size
    anchor = np.tile(anchor, S * S).reshape((-1, 4))
    ori = -(S // 2) * stride
    xx, yy = np.meshgrid([ori + stride * dx for dx in range(S)], [ori + stride * dy for dy in range(S)])
    xx = np.tile(xx.flatten(), (anchor_num, 1)).flatten()
    yy = np.tile(yy.flatten(), (anchor_num, 1)).flatten()
    anchor[:, 0], anchor[:, 1] = xx.astype(np.float32), yy.astype(np.float32)
    return anchor


class SiamRPNTracker:
    def __init__(self, model, cfg):
        t = cfg['tracker']
        self.t = t
        self.score_size = (t['instance_size'] - t['exemplar_size']) // t['anchor']['stride'] + 1 + t['base_size']
        stride = t['anchor']['stride']
        # an anchor-free head (no ratios/scales): NanoTrack's points, boxes from side distances
        self.points = 'ratios' not in t['anchor']
        if self.points:
            self.anchor_num = 1
            ori = -(self.score_size // 2) * stride
            g = ori + stride * np.arange(self.score_size, dtype=np.float32)
            px, py = np.meshgrid(g, g)
            self.anchors = np.stack([px.flatten(), py.flatten()], 1)
        else:
            ratios, scales = t['anchor']['ratios'], t['anchor']['scales']
            self.anchor_num = len(ratios) * len(scales)
            self.anchors = self.generate_anchor(stride, ratios, scales)
        han = np.hanning(self.score_size)
        self.window = np.tile(np.outer(han, han).flatten(), self.anchor_num)
        self.model = model.eval()

    def generate_anchor(self, stride, ratios, scales):
        return generate_anchor(stride, ratios, scales, self.score_size)

    def init(self, img, bbox):
        self.center_pos = np.array([bbox[0] + (bbox[2] - 1) / 2, bbox[1] + (bbox[3] - 1) / 2])
        self.size = np.array([bbox[2], bbox[3]])
        ca = self.t['context_amount']
        w_z = self.size[0] + ca * np.sum(self.size)
        h_z = self.size[1] + ca * np.sum(self.size)
        s_z = round(np.sqrt(w_z * h_z))
        self.channel_average = np.mean(img, axis=(0, 1))
        self.z_patch = get_subwindow(img, self.center_pos, self.t['exemplar_size'], s_z, self.channel_average)
        with torch.no_grad():
            self.model.template(to_tensor(self.z_patch))

    def track(self, img):
        ca = self.t['context_amount']
        w_z = self.size[0] + ca * np.sum(self.size)
        h_z = self.size[1] + ca * np.sum(self.size)
        s_z = np.sqrt(w_z * h_z)
        scale_z = self.t['exemplar_size'] / s_z
        s_x = s_z * (self.t['instance_size'] / self.t['exemplar_size'])
        self.x_patch = get_subwindow(img, self.center_pos, self.t['instance_size'], round(s_x), self.channel_average)
        with torch.no_grad():
            out = self.model.track(to_tensor(self.x_patch))
        self.last = out
        score = F.softmax(out['cls'].permute(1, 2, 3, 0).contiguous().view(2, -1).permute(1, 0), dim=1).data[:, 1].numpy()
        delta = out['loc'].permute(1, 2, 3, 0).contiguous().view(4, -1).data.numpy().copy()
        a = self.anchors
        if self.points:  # NanoTracker._convert_bbox: l, t, r, b -> centre and size
            x1, y1 = a[:, 0] - delta[0, :], a[:, 1] - delta[1, :]
            x2, y2 = a[:, 0] + delta[2, :], a[:, 1] + delta[3, :]
            delta = np.stack([(x1 + x2) / 2, (y1 + y2) / 2, x2 - x1, y2 - y1])
        else:
            delta[0, :] = delta[0, :] * a[:, 2] + a[:, 0]
            delta[1, :] = delta[1, :] * a[:, 3] + a[:, 1]
            delta[2, :] = np.exp(delta[2, :]) * a[:, 2]
            delta[3, :] = np.exp(delta[3, :]) * a[:, 3]
        pred = delta

        def change(r):
            return np.maximum(r, 1. / r)

        def sz(w, h):
            pad = (w + h) * 0.5
            return np.sqrt((w + pad) * (h + pad))

        s_c = change(sz(pred[2, :], pred[3, :]) / (sz(self.size[0] * scale_z, self.size[1] * scale_z)))
        r_c = change((self.size[0] / self.size[1]) / (pred[2, :] / pred[3, :]))
        penalty = np.exp(-(r_c * s_c - 1) * self.t['penalty_k'])
        pscore = penalty * score
        wi = self.t['window_influence']
        pscore = pscore * (1 - wi) + self.window * wi
        best = int(np.argmax(pscore))
        bbox = pred[:, best] / scale_z
        lr = penalty[best] * score[best] * self.t['lr']
        cx, cy = bbox[0] + self.center_pos[0], bbox[1] + self.center_pos[1]
        width = self.size[0] * (1 - lr) + bbox[2] * lr
        height = self.size[1] * (1 - lr) + bbox[3] * lr
        H, W = img.shape[:2]
        cx, cy = max(0, min(cx, W)), max(0, min(cy, H))
        width, height = max(10, min(width, W)), max(10, min(height, H))
        self.center_pos = np.array([cx, cy])
        self.size = np.array([width, height])
        return {'bbox': [float(cx - width / 2), float(cy - height / 2), float(width), float(height)],
                'best_score': float(score[best]), 'best_idx': best}
