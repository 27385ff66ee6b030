"""pysot's AnchorTarget and SiamRPN losses (datasets/anchor_target.py, models/loss.py).

Anchors (cx, cy, w, h) are relative to the search crop's centre; a target box (x1, y1, x2, y2) in
crop pixels is moved to the same frame. Positives: IoU > 0.6 (at most 16 sampled); negatives:
IoU < 0.3 (64 - positives sampled); negative pairs label only anchors within 3 cells of the centre as
negatives. Regression targets: dx = (tx - ax) / aw, dy = (ty - ay) / ah, dw = log(tw / aw),
dh = log(th / ah), weighted 1 / #positives. Loss = 0.5 (CE_pos + CE_neg) + 1.2 L1_weighted.
"""
import numpy as np
import torch
import torch.nn.functional as F


def iou(anchors, box):
    ax1, ay1 = anchors[:, 0] - anchors[:, 2] / 2, anchors[:, 1] - anchors[:, 3] / 2
    ax2, ay2 = anchors[:, 0] + anchors[:, 2] / 2, anchors[:, 1] + anchors[:, 3] / 2
    iw = np.clip(np.minimum(ax2, box[2]) - np.maximum(ax1, box[0]), 0, None)
    ih = np.clip(np.minimum(ay2, box[3]) - np.maximum(ay1, box[1]), 0, None)
    inter = iw * ih
    return inter / (anchors[:, 2] * anchors[:, 3] + (box[2] - box[0]) * (box[3] - box[1]) - inter)


def anchor_target(anchors, box, positive, score_size, instance, rng, pos_num=16, total=64):
    """cls (A*S*S: 1 pos, 0 neg, -1 ignore), delta (4, A*S*S), delta weight (A*S*S)."""
    n = len(anchors)
    a = len(anchors) // (score_size * score_size)
    cls = -np.ones(n, np.int64)
    delta = np.zeros((4, n), np.float32)
    weight = np.zeros(n, np.float32)
    c = (instance - 1) / 2
    b = box - c
    if not positive:
        cell = np.arange(n) % (score_size * score_size)
        y, x = cell // score_size, cell % score_size
        mid = score_size // 2
        near = np.nonzero((np.abs(y - mid) <= 3) & (np.abs(x - mid) <= 3))[0]
        cls[rng.choice(near, min(len(near), total), replace=False)] = 0
        return cls, delta, weight
    tcx, tcy, tw, th = (b[0] + b[2]) / 2, (b[1] + b[3]) / 2, b[2] - b[0], b[3] - b[1]
    delta[0] = (tcx - anchors[:, 0]) / anchors[:, 2]
    delta[1] = (tcy - anchors[:, 1]) / anchors[:, 3]
    delta[2] = np.log(max(tw, 1e-3) / anchors[:, 2])
    delta[3] = np.log(max(th, 1e-3) / anchors[:, 3])
    o = iou(anchors, b)
    pos = np.nonzero(o > 0.6)[0]
    neg = np.nonzero(o < 0.3)[0]
    if len(pos) > pos_num:
        pos = rng.choice(pos, pos_num, replace=False)
    if len(neg) > total - len(pos):
        neg = rng.choice(neg, total - len(pos), replace=False)
    cls[pos] = 1
    cls[neg] = 0
    if len(pos):
        weight[pos] = 1.0 / len(pos)
    del a
    return cls, delta, weight


def batch_targets(anchors, boxes, positive, score_size, instance, rng):
    out = [anchor_target(anchors, b, p, score_size, instance, rng) for b, p in zip(boxes, positive)]
    return tuple(torch.from_numpy(np.stack(v)) for v in zip(*out))


def rpn_loss(cls_out, loc_out, label, delta, weight, anchor_num):
    """cls_out [B, 2A, S, S] (channels 0..A background, A..2A foreground, as the engine decodes),
    loc_out [B, 4A, S, S]; label/weight [B, A*S*S] in the anchors' (a, y, x) order; delta [B, 4, A*S*S]."""
    b, _, s, _ = cls_out.shape
    logits = torch.stack([cls_out[:, :anchor_num], cls_out[:, anchor_num:]], -1).reshape(b, -1, 2)
    logp = F.log_softmax(logits, -1)
    pos, neg = label == 1, label == 0
    lp = F.nll_loss(logp[pos], label[pos]) if pos.any() else logp.sum() * 0
    ln = F.nll_loss(logp[neg], label[neg]) if neg.any() else logp.sum() * 0
    loc = loc_out.reshape(b, 4, anchor_num * s * s)
    l1 = ((loc - delta).abs().sum(1) * weight).sum() / b
    return 0.5 * (lp + ln) + 1.2 * l1, float(lp + ln), float(l1)
