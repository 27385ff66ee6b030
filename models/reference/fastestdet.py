"""A PyTorch twin of FastestDet (dog-qiuqiu/FastestDet, commit 50473cd, BSD-3-Clause), written from
the architecture in ../shared/weights/fastestdet/README.md; `state_dict` keys are the author's.

Used by `make_fastestdet_fixture.py` (checked against the author's ONNX there) and by
`models/convert_fastestdet.py`. Preprocessing and decoding follow the README: BGR, INTER_AREA to
352x352, /255, CHW; score = obj^0.6 * max(cls)^0.4, centre with tanh, size with sigmoid.
"""
import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F

INPUT = 352


def conv_bn(cin, cout, k, s, groups=1, relu=True):
    layers = [nn.Conv2d(cin, cout, k, s, k // 2, groups=groups, bias=False), nn.BatchNorm2d(cout)]
    if relu:
        layers.append(nn.ReLU(inplace=True))
    return layers


class ShuffleV2Block(nn.Module):
    def __init__(self, inp, oup, mid, stride):
        super().__init__()
        self.stride = stride
        self.branch_main = nn.Sequential(
            *conv_bn(inp, mid, 1, 1), *conv_bn(mid, mid, 3, stride, mid, relu=False),
            *conv_bn(mid, oup - inp, 1, 1))
        if stride == 2:
            self.branch_proj = nn.Sequential(
                *conv_bn(inp, inp, 3, stride, inp, relu=False), *conv_bn(inp, inp, 1, 1))

    def forward(self, x):
        if self.stride == 1:
            # channel shuffle: even channels pass, odd channels go through the main branch
            return torch.cat((x[:, 0::2], self.branch_main(x[:, 1::2])), 1)
        return torch.cat((self.branch_proj(x), self.branch_main(x)), 1)


class ShuffleNetV2(nn.Module):
    def __init__(self, repeats=(4, 8, 4), channels=(24, 48, 96, 192)):
        super().__init__()
        self.first_conv = nn.Sequential(*conv_bn(3, channels[0], 3, 2))
        self.maxpool = nn.MaxPool2d(3, 2, 1)
        cin = channels[0]
        for s, (n, cout) in enumerate(zip(repeats, channels[1:])):
            blocks = []
            for i in range(n):
                blocks.append(ShuffleV2Block(cin if i == 0 else cin // 2, cout, cout // 2, 2 if i == 0 else 1))
                cin = cout
            setattr(self, f"stage{s + 2}", nn.Sequential(*blocks))

    def forward(self, x):
        x = self.maxpool(self.first_conv(x))
        p1 = self.stage2(x)
        p2 = self.stage3(p1)
        return p1, p2, self.stage4(p2)


class Conv1x1(nn.Module):
    def __init__(self, cin, cout):
        super().__init__()
        self.conv1x1 = nn.Sequential(*conv_bn(cin, cout, 1, 1))

    def forward(self, x):
        return self.conv1x1(x)


class Head(nn.Module):
    def __init__(self, c, cout):
        super().__init__()
        self.conv5x5 = nn.Sequential(*conv_bn(c, c, 5, 1, c), *conv_bn(c, cout, 1, 1, relu=False))

    def forward(self, x):
        return self.conv5x5(x)


class SPP(nn.Module):
    def __init__(self, cin, c):
        super().__init__()
        self.Conv1x1 = Conv1x1(cin, c)
        self.S1 = nn.Sequential(*conv_bn(c, c, 5, 1, c))
        self.S2 = nn.Sequential(*conv_bn(c, c, 5, 1, c), *conv_bn(c, c, 5, 1, c))
        self.S3 = nn.Sequential(*conv_bn(c, c, 5, 1, c), *conv_bn(c, c, 5, 1, c), *conv_bn(c, c, 5, 1, c))
        self.output = nn.Sequential(*conv_bn(3 * c, c, 1, 1, relu=False))

    def forward(self, x):
        x = self.Conv1x1(x)
        y = torch.cat((self.S1(x), self.S2(x), self.S3(x)), 1)
        return F.relu(x + self.output(y))


class DetectHead(nn.Module):
    def __init__(self, c, classes):
        super().__init__()
        self.conv1x1 = Conv1x1(c, c)
        self.obj_layers = Head(c, 1)
        self.reg_layers = Head(c, 4)
        self.cls_layers = Head(c, classes)

    def forward(self, x):
        x = self.conv1x1(x)
        return torch.cat((torch.sigmoid(self.obj_layers(x)), self.reg_layers(x),
                          torch.softmax(self.cls_layers(x), 1)), 1)


class FastestDet(nn.Module):
    def __init__(self, classes=80):
        super().__init__()
        self.backbone = ShuffleNetV2()
        self.SPP = SPP(48 + 96 + 192, 96)
        self.detect_head = DetectHead(96, classes)

    def forward(self, x):
        p1, p2, p3 = self.backbone(x)
        p = torch.cat((F.avg_pool2d(p1, 3, 2, 1), p2, F.interpolate(p3, scale_factor=2, mode="nearest")), 1)
        return self.detect_head(self.SPP(p))


def load(pth):
    m = FastestDet()
    m.load_state_dict(torch.load(pth, map_location="cpu"))
    return m.eval()


def preprocess(bgr):
    """u8 BGR HxWx3 -> (u8 352x352x3 BGR, float32 [1,3,352,352])."""
    import cv2
    r = cv2.resize(bgr, (INPUT, INPUT), interpolation=cv2.INTER_AREA)
    return r, (r.transpose(2, 0, 1)[None].astype(np.float32) / 255.0)


def decode(out, width, height, thresh=0.65, nms_iou=0.45):
    """The author's decoding of one [85, 22, 22] map: list of (x, y, w, h, score, class) in pixels
    (top-left corner), after per-class NMS."""
    c, gh, gw = out.shape
    obj = out[0]
    cls = out[5:]
    score = obj ** 0.6 * cls.max(0) ** 0.4
    label = cls.argmax(0)
    dets = []
    for h in range(gh):
        for w in range(gw):
            if score[h, w] <= thresh:
                continue
            cx = (w + np.tanh(out[1, h, w])) / gw
            cy = (h + np.tanh(out[2, h, w])) / gh
            bw = 1 / (1 + np.exp(-out[3, h, w]))
            bh = 1 / (1 + np.exp(-out[4, h, w]))
            x1, y1 = (cx - 0.5 * bw) * width, (cy - 0.5 * bh) * height
            x2, y2 = (cx + 0.5 * bw) * width, (cy + 0.5 * bh) * height
            dets.append((x1, y1, x2, y2, float(score[h, w]), int(label[h, w])))
    dets.sort(key=lambda d: -d[4])
    keep = []
    for d in dets:
        if all(k[5] != d[5] or iou(k, d) <= nms_iou for k in keep):
            keep.append(d)
    return [(d[0], d[1], d[2] - d[0], d[3] - d[1], d[4], d[5]) for d in keep]


def iou(a, b):
    iw = min(a[2], b[2]) - max(a[0], b[0])
    ih = min(a[3], b[3]) - max(a[1], b[1])
    if iw <= 0 or ih <= 0:
        return 0.0
    inter = iw * ih
    return inter / ((a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - inter)
