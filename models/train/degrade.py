"""The paper's hard cases made on purpose: frames darkened like a low-light camera (gamma and sensor
noise) and motion-blurred along the target's measured velocity, applied to whole frames *before* the
Motion Feature Extractor differences them, so the motion map sees what such a camera would have seen.

    python models/train/degrade.py SRC_SEQUENCE DST --kinds dark,blur    # one sequence, OTB layout

Per frame k (boxes from the ground truth; v_k = centre(k) - centre(k - 1), 0 on the first frame):
  blur  a line kernel of length |v_k| pixels (capped at BLUR_CAP) along v_k: the target moved that far
        during the frame interval and the exposure lasted all of it (the whole frame is blurred: a
        camera following or shaking, the paper's fast-motion case);
  dark  255 (I / 255)^gamma + N(0, sigma) per pixel and channel, clipped (gamma, then sensor noise:
        data.low_light), the noise drawn anew each frame as a sensor's is.
Blur comes first (it is optical), then the sensor's gain and noise. Deterministic: the noise of a
sequence is seeded by its name (`seed`), so the degraded validation set is the same set every run.

`HARD_RULE` picks the real hard sequences by their catalogue challenges (sequences.json): fast
motion, motion blur, low light / night, camera shake / motion / rotation (`hard`)."""
import argparse
import hashlib
import math
import os
import shutil
import sys

import cv2
import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)
import data  # noqa: E402

#: the degraded validation set's camera: gamma 2.5 and sensor noise of 5 grey levels (the middle of
#: data.Pairs' --dark range, 1.5-3 and 2-8), blur along the target's velocity capped at 31 px
GAMMA, SIGMA, BLUR_CAP = 2.5, 5.0, 31
#: challenge words (sequences.json `challenges`) that make a sequence one of the paper's hard cases
HARD_RULE = ('fast motion', 'motion blur', 'low light', 'night', 'camera shake', 'camera motion',
             'camera rotation', 'moving camera', 'fast camera motion')


def hard(names, root=None):
    """The names among `names` whose catalogue challenges name one of HARD_RULE, sorted."""
    cat = data.catalogue(root)
    return sorted(n for n in names if any(w in cat.get(n, {}).get('challenges', '').lower() for w in HARD_RULE))


def seed(name):
    """A sequence's noise seed: the first 8 bytes of sha256(name)."""
    return int.from_bytes(hashlib.sha256(name.encode()).digest()[:8], 'little')


def velocity(boxes, k):
    """The target's centre displacement (dx, dy) in pixels from frame k - 1 to frame k (0 at k = 0)."""
    if k == 0:
        return 0.0, 0.0
    a, b = boxes[k - 1], boxes[k]
    return float(b[0] + b[2] / 2 - a[0] - a[2] / 2), float(b[1] + b[3] / 2 - a[1] - a[3] / 2)


def blur_kernel(v, cap=BLUR_CAP):
    """A normalised line kernel of length round(|v|) (odd, <= cap) along v, or None below 2 px."""
    n = min(int(round(math.hypot(*v))), cap)
    if n < 2:
        return None
    n += 1 - n % 2
    k = np.zeros((n, n), np.float32)
    c = n // 2
    u = np.array(v, np.float64) / max(math.hypot(*v), 1e-9)
    for t in np.linspace(-c, c, 4 * n):
        k[int(round(c + t * u[1])), int(round(c + t * u[0]))] = 1.0
    return k / k.sum()


def degrade(img, kinds, v, rng, gamma=GAMMA, sigma=SIGMA, cap=BLUR_CAP):
    """`img` (u8, any channels) as the degraded camera saw it: blur along v, then dark (see above)."""
    out = img
    if 'blur' in kinds:
        k = blur_kernel(v, cap)
        if k is not None:
            out = cv2.filter2D(out, -1, k, borderType=cv2.BORDER_REFLECT)
    if 'dark' in kinds:
        out = data.low_light(out, gamma, sigma, rng)
    return out


def write_sequence(name, frames, boxes, gt_file, dst, kinds, gamma=GAMMA, sigma=SIGMA):
    """The sequence degraded into dst/img/NNNN.png (lossless, so the noise survives) with its ground
    truth copied; skipped when dst already holds every frame."""
    img = os.path.join(dst, 'img')
    if os.path.isdir(img) and len(os.listdir(img)) == len(frames):
        return
    os.makedirs(img, exist_ok=True)
    rng = np.random.default_rng(seed(name))
    for k, f in enumerate(frames):
        im = cv2.imread(f, cv2.IMREAD_UNCHANGED)
        cv2.imwrite(os.path.join(img, '%04d.png' % (k + 1)), degrade(im, kinds, velocity(boxes, k), rng, gamma, sigma))
    shutil.copyfile(gt_file, os.path.join(dst, os.path.basename(gt_file)))


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument('src', help='a sequence folder (OTB layout)')
    ap.add_argument('dst')
    ap.add_argument('--kinds', default='dark,blur')
    a = ap.parse_args()
    name = os.path.basename(os.path.normpath(a.src))
    seq = next(s for s in data.sequences(os.path.dirname(os.path.dirname(os.path.normpath(a.src)))) if s[0] == name)
    gt = os.path.join(a.src, 'groundtruth_rect.txt')
    write_sequence(name, seq[1], seq[2], gt, a.dst, a.kinds.split(','))


if __name__ == '__main__':
    main()
