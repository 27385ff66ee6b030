"""Independent PyTorch/NumPy reference of spiketrack's motion sources and the fused tracking step.

Written from the definitions in the paper (Qu et al., Algorithm 1), v2e/ESIM (the DVS emulator) and
crate/spiketrack/src/motion; the fusion module itself is fusion_ref.py. Used by
make_motion_fixtures.py to write the golden fixtures the Rust parity tests compare against.
"""
import math

import cv2
import numpy as np
import torch

import pysot_ref


# ---------------------------------------------------------------- Algorithm 1
def grey(bgr):
    """OpenCV's BGR2GRAY (BT.601 weights 0.299, 0.587, 0.114)."""
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2GRAY)


def mfe(prev_grey, cur_grey, threshold_pos, threshold_neg):
    """The paper's Algorithm 1, line by line. Returns (F_pos, |F_neg|) as uint8 0/255."""
    G = cur_grey.astype(np.int32) - prev_grey.astype(np.int32)
    G_pos = np.where(G.astype(np.float32) > np.float32(threshold_pos), 255, 0)
    G_neg = np.where(G.astype(np.float32) < np.float32(threshold_neg), -255, 0)
    Fm = (G_pos + G_neg - G).astype(np.float32)
    F_pos = np.where(Fm > np.float32(threshold_pos), 255, 0)
    F_neg = np.where(Fm < np.float32(threshold_neg), -255, 0)
    return F_pos.astype(np.uint8), (-F_neg).astype(np.uint8)


# ---------------------------------------------------------------- DVS emulator
M64 = (1 << 64) - 1


class SplitMix64:
    def __init__(self, seed):
        self.s = seed & M64

    def next(self):
        self.s = (self.s + 0x9e3779b97f4a7c15) & M64
        z = self.s
        z = ((z ^ (z >> 30)) * 0xbf58476d1ce4e5b9) & M64
        z = ((z ^ (z >> 27)) * 0x94d049bb133111eb) & M64
        return z ^ (z >> 31)

    def uniform(self):
        return (self.next() >> 11) * (1.0 / (1 << 53))

    def normal(self):
        u1 = 1.0 - self.uniform()
        u2 = self.uniform()
        return math.sqrt(-2.0 * math.log(u1)) * math.cos(2.0 * math.pi * u2)


def lin_log(y, c):
    return y * math.log(c) / c if y <= c else math.log(y)


class DvsEmulator:
    """Log-intensity emulator with per-pixel memory and mismatch (no leak, no shot noise here)."""

    def __init__(self, threshold_on=0.2, threshold_off=0.2, sigma=0.03, min_threshold=0.01, cutoff=20.0, seed=0):
        f32 = np.float32
        self.t_on, self.t_off, self.sigma, self.tmin = f32(threshold_on), f32(threshold_off), f32(sigma), f32(min_threshold)
        self.lut = np.array([lin_log(float(i), float(f32(cutoff))) for i in range(256)], np.float64).astype(f32)
        self.rng = SplitMix64(seed)
        self.ref = None

    def step(self, bgr):
        L = self.lut[grey(bgr)].reshape(-1)
        n = L.size
        if self.ref is None:
            on, off = [], []
            for _ in range(n):
                for theta, out in ((self.t_on, on), (self.t_off, off)):
                    v = np.float32(float(theta) * (1.0 + float(self.sigma) * self.rng.normal())) if self.sigma > 0 else theta
                    out.append(max(v, self.tmin))
            self.th_on, self.th_off = np.array(on, np.float32), np.array(off, np.float32)
            self.ref = L.copy()
            z = np.zeros(n, np.int64)
            return z, z
        d = (L - self.ref).astype(np.float32)
        n_on = np.where(d >= self.th_on, np.floor(d / self.th_on), 0).astype(np.int64)
        n_off = np.where((d < self.th_on) & (d <= -self.th_off), np.floor(-d / self.th_off), 0).astype(np.int64)
        self.ref = np.where(n_on > 0, self.ref + n_on.astype(np.float32) * self.th_on, self.ref).astype(np.float32)
        self.ref = np.where(n_off > 0, self.ref - n_off.astype(np.float32) * self.th_off, self.ref).astype(np.float32)
        return n_on, n_off


def map_crop(motion, pos, model_sz, original_sz):
    """The motion map's crop with the RGB crop's window: pysot's get_subwindow with 0 padding."""
    p = pysot_ref.get_subwindow(motion[:, :, None], pos, model_sz, original_sz, np.zeros(1))
    return p.reshape(model_sz, model_sz)


def map_tensor(crop):
    return torch.from_numpy(crop.astype(np.float32))[None, None]


class FusedSiamRPNTracker(pysot_ref.SiamRPNTracker):
    """pysot's tracking step with the fusion module in front of the backbone; the motion map of each
    frame comes from Algorithm 1 (observe() a frame first, as the paper's robot flow)."""

    def __init__(self, model, cfg, threshold_pos, threshold_neg):
        super().__init__(model, cfg)
        self.thr = (threshold_pos, threshold_neg)
        self.prev = None

    def motion(self, img):
        g = grey(img)
        m = np.zeros_like(g) if self.prev is None else mfe(self.prev, g, *self.thr)[0]
        self.prev = g
        return m

    def observe(self, img):
        self.motion(img)

    def init(self, img, bbox):
        m = self.motion(img)
        super().init(img, bbox)
        ca = self.t['context_amount']
        w_z = self.size[0] + ca * np.sum(self.size)
        h_z = self.size[1] + ca * np.sum(self.size)
        s_z = round(np.sqrt(w_z * h_z))
        self.z_motion = map_crop(m, self.center_pos, self.t['exemplar_size'], s_z)
        with torch.no_grad():
            z, self.z_mask = self.model.fusion(pysot_ref.to_tensor(self.z_patch), map_tensor(self.z_motion))
            self.model.template(z)

    def track(self, img):
        m = self.motion(img)
        model = self.model
        ca = self.t['context_amount']
        w_z = self.size[0] + ca * np.sum(self.size)
        h_z = self.size[1] + ca * np.sum(self.size)
        s_x = np.sqrt(w_z * h_z) * (self.t['instance_size'] / self.t['exemplar_size'])
        self.x_motion = map_crop(m, self.center_pos, self.t['instance_size'], round(s_x))
        inner_track = model.track

        def fused_track(x):
            xf, self.x_mask = model.fusion(x, map_tensor(self.x_motion))
            self.x_fea = xf
            return inner_track(xf)
        model.track = fused_track
        try:
            return super().track(img)
        finally:
            model.track = inner_track
