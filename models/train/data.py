"""Training data from the OTB/VOT layouts: sequences, the train/validation split, pysot-style pre-crops
with their motion maps, and SiamRPN pair sampling with augmentation.

Pre-crops (pysot's `par_crop.py`): each frame is cropped once around its ground-truth box so that the
target has the template scale (s_z -> 127) and the crop is `CROP` pixels wide, mean-padded; the motion
map of the frame (Algorithm 1 on the frame and the one before it, `motion_ref.mfe`) is cropped with
the same window (0-padded). Pairs are then cut from these: the template at the centre with a small
jitter, the search crop shifted by up to 64 px and rescaled by up to 18 %, as pysot's SiamRPN++
config (`DATASET.TEMPLATE/SEARCH`). Negatives (20 %) take the search crop from another sequence.
"""
import json
import math
import os
import re
import sys

import cv2
import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.join(os.path.dirname(HERE), 'reference'))

EXEMPLAR, INSTANCE, CROP = 127, 255, 383
CONTEXT = 0.5
MFE_THRESHOLD = 25.0  # the engine's motion::mfe::DEFAULT_THRESHOLD


def data_dir():
    return os.environ.get('SPIKETRACK_DATA', os.path.join(HERE, '..', '..', '..', 'shared', 'data'))


def read_boxes(path):
    """x, y, w, h per line; VOT's 8-value polygons become pysot's area-preserving axis-aligned box."""
    out = []
    with open(path) as f:
        for line in f:
            v = [float(t) for t in re.split(r'[,\t ]+', line.strip()) if t]
            if len(v) == 4:
                out.append(v)
            elif len(v) == 8:
                xs, ys = np.array(v[0::2]), np.array(v[1::2])
                cx, cy = xs.mean(), ys.mean()
                x1, x2, y1, y2 = xs.min(), xs.max(), ys.min(), ys.max()
                a1 = np.linalg.norm(np.array(v[0:2]) - v[2:4]) * np.linalg.norm(np.array(v[2:4]) - v[4:6])
                a2 = (x2 - x1) * (y2 - y1)
                s = math.sqrt(a1 / a2) if a2 > 0 else 1.0
                w, h = s * (x2 - x1) + 1, s * (y2 - y1) + 1
                out.append([cx - w / 2, cy - h / 2, w, h])
            else:
                raise ValueError(f'{path}: line {len(out) + 1} has {len(v)} values')
    return np.array(out, np.float64)


def sequences(root=None):
    """[(name, frame paths, boxes)] of every sequence in `root/sequences` (OTB or VOT layout)."""
    root = os.path.join(root or data_dir(), 'sequences')
    out = []
    for name in sorted(os.listdir(root)):
        d = os.path.join(root, name)
        if not os.path.isdir(d):
            continue
        img = os.path.join(d, 'img') if os.path.isdir(os.path.join(d, 'img')) else d
        frames = sorted(os.path.join(img, f) for f in os.listdir(img) if f.lower().endswith(('.jpg', '.png')))
        gt = os.path.join(d, 'groundtruth_rect.txt')
        gt = gt if os.path.exists(gt) else os.path.join(d, 'groundtruth.txt')
        boxes = read_boxes(gt)
        n = min(len(frames), len(boxes))
        out.append((name, frames[:n], boxes[:n]))
    return out


def all_sequences(root=None):
    """sequences() of `root` and of `root/train_extra` (the 35 extra training sequences)."""
    root = root or data_dir()
    extra = os.path.join(root, 'train_extra')
    return sequences(root) + (sequences(extra) if os.path.isdir(os.path.join(extra, 'sequences')) else [])


def split(names):
    """The written-down split (models/split.json): validation = every third sequence in name order,
    starting with the second; the rest train. Chosen by rule, not by result."""
    names = sorted(names)
    val = [n for i, n in enumerate(names) if i % 3 == 1]
    return [n for n in names if n not in val], val


def catalogue(root=None):
    """{name: entry} of `root/sequences.json` and `root/train_extra/sequences.json` (source_repo, frames, ...)."""
    root = root or data_dir()
    out = {}
    for f in (os.path.join(root, 'sequences.json'), os.path.join(root, 'train_extra', 'sequences.json')):
        if os.path.exists(f):
            out.update({e['name']: e for e in json.load(open(f))})
    return out


def test_split(split, root=None):
    """The test split's rule (models/split.json `test_rule`), recomputed: the source repositories outside
    `validation_repositories`, in the order of the sha256 hex digest of their name, taken whole until
    the split holds >= 8 sequences and >= 750 frames. Returns (repositories, sorted sequence names)."""
    import hashlib
    cat = catalogue(root)
    held = set(split['validation_repositories'])
    repos = sorted({e['source_repo'] for e in cat.values()} - held, key=lambda r: hashlib.sha256(r.encode()).hexdigest())
    taken, names = [], []
    for r in repos:
        if len(names) >= 8 and sum(cat[n]['frames'] for n in names) >= 750:
            break
        taken.append(r)
        names += [n for n, e in cat.items() if e['source_repo'] == r]
    return taken, sorted(names)


def precrop(img, box, size=CROP, motion=None):
    """The pysot pre-crop of `img` (BGR) around `box` at template scale, and the same window of `motion`."""
    import pysot_ref  # the reference crop (needs torch; the sequence readers above do not)
    x, y, w, h = box
    pos = np.array([x + (w - 1) / 2, y + (h - 1) / 2])
    wz, hz = w + CONTEXT * (w + h), h + CONTEXT * (w + h)
    s_z = math.sqrt(max(wz * hz, 1.0))
    s_x = s_z * size / EXEMPLAR
    avg = img.mean(axis=(0, 1))
    crop = pysot_ref.get_subwindow(img, pos, size, round(s_x), avg)
    m = None
    if motion is not None:
        m = pysot_ref.get_subwindow(motion[:, :, None], pos, size, round(s_x), np.zeros(1)).reshape(size, size)
    scale = EXEMPLAR / s_z
    return crop, m, (w * scale, h * scale)


def build_cache(seqs, out, step=1, limit=None, log=print):
    """Writes `out`.npz: pre-crops (N, CROP, CROP, 3) u8, motion (N, CROP, CROP) u8, target sizes
    (N, 2) in crop pixels, sequence index and frame index of each."""
    import motion_ref
    crops, motions, sizes, sidx, fidx = [], [], [], [], []
    for si, (name, frames, boxes) in enumerate(seqs):
        prev = None
        for fi, path in enumerate(frames[:limit]):
            img = cv2.imread(path, cv2.IMREAD_COLOR)
            g = motion_ref.grey(img)
            if fi % step == 0 and boxes[fi][2] > 1 and boxes[fi][3] > 1:
                m = np.zeros_like(g) if prev is None else motion_ref.mfe(prev, g, MFE_THRESHOLD, -MFE_THRESHOLD)[0]
                c, mc, wh = precrop(img, boxes[fi], motion=m)
                crops.append(c)
                motions.append(mc)
                sizes.append(wh)
                sidx.append(si)
                fidx.append(fi)
            prev = g
        log(f'cache: {name}: {len(frames[:limit])} frames')
    np.savez(out, crops=np.stack(crops), motion=np.stack(motions), sizes=np.array(sizes, np.float32),
             seq=np.array(sidx), frame=np.array(fidx))


def video_frames(root=None, every=4, extra=False):
    """Label-free frames (BGR) of `root/videos` (and, with `extra`, of `root/train_extra/videos`) for
    distillation: every `every`-th frame."""
    root = root or data_dir()
    dirs = [os.path.join(root, 'videos')] + ([os.path.join(root, 'train_extra', 'videos')] if extra else [])
    for d in dirs:
        if not os.path.isdir(d):
            continue
        for name in sorted(os.listdir(d)):
            p = os.path.join(d, name)
            if os.path.isdir(p):
                for i, f in enumerate(sorted(os.listdir(p))):
                    if i % every == 0:
                        yield cv2.imread(os.path.join(p, f), cv2.IMREAD_COLOR)
                continue
            if not name.lower().endswith(('.avi', '.mp4', '.mkv', '.mov', '.y4m')):
                continue
            cap = cv2.VideoCapture(p)
            i = 0
            while True:
                ok, fr = cap.read()
                if not ok:
                    break
                if i % every == 0:
                    yield fr
                i += 1


def low_light(img, gamma, sigma, rng):
    """A low-light camera's view of `img` (u8): 255 (img / 255)^gamma plus Gaussian noise of std `sigma`."""
    dark = 255.0 * (img.astype(np.float32) / 255.0) ** gamma
    return np.clip(dark + rng.normal(0.0, sigma, img.shape), 0, 255).astype(np.uint8)


class Pairs:
    """SiamRPN training pairs from a pre-crop cache (pysot's TrkDataset + Augmentation)."""

    def __init__(self, cache, frame_range=100, neg=0.2, seed=0, grey=0.0, dark=0.0):
        """`grey`: the probability that a pair is turned grey (pysot's GRAY); `dark`: that a pair is
        darkened like a low-light camera (both crops: gamma 1.5-3, then Gaussian sensor noise of
        sigma 2-8 grey levels). Both 0 (the default) draw no random numbers, so a seed gives the same
        pairs as before they existed."""
        z = np.load(cache)
        self.grey, self.dark = grey, dark
        self.crops, self.motion, self.sizes = z['crops'], z['motion'], z['sizes']
        self.seq, self.frame = z['seq'], z['frame']
        self.by_seq = {s: np.nonzero(self.seq == s)[0] for s in np.unique(self.seq)}
        self.frame_range, self.neg = frame_range, neg
        self.rng = np.random.default_rng(seed)

    def _window(self, i, out, shift, scale):
        """The jittered window of a crop of side `out` from pre-crop i (centre shifted, side
        rescaled): the affine map into it and the target box (x1, y1, x2, y2) there."""
        r = self.rng
        s = out * (1 + r.uniform(-scale, scale))
        sw = s * (1 + r.uniform(-scale, scale) * 0.5)
        sh = s * (1 + r.uniform(-scale, scale) * 0.5)
        dx, dy = r.uniform(-shift, shift), r.uniform(-shift, shift)
        c = (CROP - 1) / 2
        x1, y1 = c + dx - sw / 2, c + dy - sh / 2
        a, b = out / sw, out / sh
        m = np.array([[a, 0, -a * x1], [0, b, -b * y1]], np.float32)
        w, h = self.sizes[i]
        box = np.array([(c - w / 2 - x1) * a, (c - h / 2 - y1) * b, (c + w / 2 - x1) * a, (c + h / 2 - y1) * b])
        return m, box

    def _cut(self, i, out, shift, scale, blur, colour):
        """A crop of side `out` from pre-crop i: centre shifted, side rescaled; returns image, motion,
        target box (x1, y1, x2, y2) in the new crop."""
        r = self.rng
        m, box = self._window(i, out, shift, scale)
        img = cv2.warpAffine(self.crops[i], m, (out, out), borderMode=cv2.BORDER_REPLICATE)
        mot = cv2.warpAffine(self.motion[i], m, (out, out), flags=cv2.INTER_NEAREST, borderValue=0)
        if blur and r.random() < blur:
            k = int(r.choice([3, 5, 7]))
            img = cv2.GaussianBlur(img, (k, k), 0)
        if colour:
            img = np.clip(img.astype(np.float32) * r.uniform(0.8, 1.2, 3) + r.uniform(-15, 15, 3), 0, 255).astype(np.uint8)
        return img, mot, box

    def sample(self, batch):
        """A batch: template [B,3,127,127], template motion [B,1,127,127], search, search motion,
        search target boxes [B,4] (crop pixels) and a positive flag [B]."""
        r = self.rng
        zs, zm, xs, xm, boxes, pos = [], [], [], [], [], []
        seqs = list(self.by_seq)
        for _ in range(batch):
            s = seqs[r.integers(len(seqs))]
            idx = self.by_seq[s]
            i = idx[r.integers(len(idx))]
            negative = r.random() < self.neg and len(seqs) > 1
            if negative:
                o = seqs[r.integers(len(seqs))]
                while o == s:
                    o = seqs[r.integers(len(seqs))]
                j = self.by_seq[o][r.integers(len(self.by_seq[o]))]
            else:
                near = idx[np.abs(self.frame[idx] - self.frame[i]) <= self.frame_range]
                j = near[r.integers(len(near))]
            z, m1, _ = self._cut(i, EXEMPLAR, 4, 0.05, 0, True)
            x, m2, b = self._cut(j, INSTANCE, 64, 0.18, 0.2, True)
            if self.grey and r.random() < self.grey:
                z, x = (cv2.cvtColor(cv2.cvtColor(c, cv2.COLOR_BGR2GRAY), cv2.COLOR_GRAY2BGR) for c in (z, x))
            if self.dark and r.random() < self.dark:
                gamma, sigma = r.uniform(1.5, 3.0), r.uniform(2.0, 8.0)
                z, x = (low_light(c, gamma, sigma, r) for c in (z, x))
            zs.append(z), zm.append(m1), xs.append(x), xm.append(m2), boxes.append(b), pos.append(not negative)
        f = lambda a: np.ascontiguousarray(np.stack(a).transpose(0, 3, 1, 2), np.float32)  # noqa: E731
        g = lambda a: np.stack(a)[:, None].astype(np.float32)  # noqa: E731
        return f(zs), g(zm), f(xs), g(xm), np.array(boxes, np.float32), np.array(pos)


def build_degraded_cache(seqs, clean, out, names, log=print):
    """Writes `out`.npz: for the cached frames of the sequences `names` (rows `index` of the clean
    cache `clean`, built from `seqs` by build_cache), the same pre-crop windows of the frames made
    harder (degrade.py: per sequence one of dark, blur or both, gamma 1.5-3 and sensor noise 2-8, both
    drawn from the sequence's seed) and Algorithm 1's map of those degraded frames (the degraded
    frame before it differenced with it, on whole frames, as the engine does): crops, motion, index,
    and per sequence the kinds, gamma and sigma drawn."""
    import degrade
    import motion_ref
    z = np.load(clean)
    where = {(int(s), int(f)): k for k, (s, f) in enumerate(zip(z['seq'], z['frame']))}
    crops, motions, index, drawn = [], [], [], {}
    for si, (name, frames, boxes) in enumerate(seqs):
        if name not in names:
            continue
        rows = [k for (s, f), k in where.items() if s == si]
        if not rows:
            continue
        last = max(int(z['frame'][k]) for k in rows)
        rng = np.random.default_rng(degrade.seed(name) + 1)
        kinds = [['dark'], ['blur'], ['dark', 'blur']][int(rng.integers(3))]
        gamma, sigma = float(rng.uniform(1.5, 3.0)), float(rng.uniform(2.0, 8.0))
        drawn[name] = {'kinds': kinds, 'gamma': gamma, 'sigma': sigma}
        prev = None
        for fi in range(last + 1):
            img = degrade.degrade(cv2.imread(frames[fi], cv2.IMREAD_COLOR), kinds, degrade.velocity(boxes, fi), rng,
                                  gamma, sigma)
            g = motion_ref.grey(img)
            k = where.get((si, fi))
            if k is not None:
                m = np.zeros_like(g) if prev is None else motion_ref.mfe(prev, g, MFE_THRESHOLD, -MFE_THRESHOLD)[0]
                c, mc, _ = precrop(img, boxes[fi], motion=m)
                crops.append(c)
                motions.append(mc)
                index.append(k)
            prev = g
        log(f'degraded cache: {name}: {len(rows)} frames, {drawn[name]}')
    np.savez(out, crops=np.stack(crops), motion=np.stack(motions), index=np.array(index), drawn=json.dumps(drawn))


class MotionPairs(Pairs):
    """Pairs for the motion branch: with probability `degraded` both crops of a pair come from the
    degraded cache (frames and their motion maps made harder, build_degraded_cache) and the teacher's
    crops are the clean frames cut with the same window, colour jitter and blur; sequences of the
    degraded cache (the hard ones) are drawn `hard_weight` times as often. No crop-level darkening:
    it would leave the motion map the clean frames'. sample() returns the student's template, its
    motion, search, its motion, the teacher's template and search, boxes and the positive flag."""

    def __init__(self, cache, degraded_cache, degraded=0.5, hard_weight=3.0, seed=0, grey=0.0, **kw):
        super().__init__(cache, seed=seed, grey=grey, **kw)
        d = np.load(degraded_cache)
        self.row = {int(k): r for r, k in enumerate(d['index'])}
        self.dcrops, self.dmotion, self.degraded = d['crops'], d['motion'], degraded
        hard = {int(self.seq[k]) for k in self.row}
        self.seqs = list(self.by_seq)
        w = np.array([hard_weight if s in hard else 1.0 for s in self.seqs])
        self.weights = w / w.sum()

    def _cut_both(self, i, deg, out, shift, scale, blur, colour):
        """Pairs._cut of pre-crop i, from the degraded cache when `deg`, and the clean crop cut alike."""
        r = self.rng
        m, box = self._window(i, out, shift, scale)
        src, mot = (self.dcrops[self.row[i]], self.dmotion[self.row[i]]) if deg else (self.crops[i], self.motion[i])
        warp = lambda im: cv2.warpAffine(im, m, (out, out), borderMode=cv2.BORDER_REPLICATE)  # noqa: E731
        img, clean = warp(src), warp(self.crops[i])
        mot = cv2.warpAffine(mot, m, (out, out), flags=cv2.INTER_NEAREST, borderValue=0)
        if blur and r.random() < blur:
            k = int(r.choice([3, 5, 7]))
            img, clean = cv2.GaussianBlur(img, (k, k), 0), cv2.GaussianBlur(clean, (k, k), 0)
        if colour:
            g, o = r.uniform(0.8, 1.2, 3), r.uniform(-15, 15, 3)
            img, clean = (np.clip(v.astype(np.float32) * g + o, 0, 255).astype(np.uint8) for v in (img, clean))
        return img, mot, box, clean

    def sample(self, batch):
        r = self.rng
        out = [[] for _ in range(8)]
        for _ in range(batch):
            s = self.seqs[r.choice(len(self.seqs), p=self.weights)]
            idx = self.by_seq[s]
            i = idx[r.integers(len(idx))]
            negative = r.random() < self.neg and len(self.seqs) > 1
            if negative:
                o = self.seqs[r.integers(len(self.seqs))]
                while o == s:
                    o = self.seqs[r.integers(len(self.seqs))]
                j = self.by_seq[o][r.integers(len(self.by_seq[o]))]
            else:
                near = idx[np.abs(self.frame[idx] - self.frame[i]) <= self.frame_range]
                j = near[r.integers(len(near))]
            deg = i in self.row and r.random() < self.degraded
            z, m1, _, zt = self._cut_both(i, deg, EXEMPLAR, 4, 0.05, 0, True)
            x, m2, b, xt = self._cut_both(j, deg and j in self.row, INSTANCE, 64, 0.18, 0.2, True)
            if self.grey and r.random() < self.grey:
                z, x, zt, xt = (cv2.cvtColor(cv2.cvtColor(c, cv2.COLOR_BGR2GRAY), cv2.COLOR_GRAY2BGR) for c in (z, x, zt, xt))
            for lst, v in zip(out, (z, m1, x, m2, zt, xt, b, not negative)):
                lst.append(v)
        f = lambda a: np.ascontiguousarray(np.stack(a).transpose(0, 3, 1, 2), np.float32)  # noqa: E731
        g = lambda a: np.stack(a)[:, None].astype(np.float32)  # noqa: E731
        return (f(out[0]), g(out[1]), f(out[2]), g(out[3]), f(out[4]), f(out[5]), np.array(out[6], np.float32),
                np.array(out[7]))
