"""Independent PyTorch reference of spiketrack's RGB-DVS fusion module (Qu et al., Sec. III-B).

Written from the paper and the choices documented in crate/spiketrack/src/model/fusion.rs. Its own
file so that pysot_ref.py (which builds it into fused models) and motion_ref.py (whose fused tracker
imports pysot_ref) import no circle.
"""
import math

import torch
import torch.nn as nn
import torch.nn.functional as F


class Attention(nn.Module):
    """Self-attention over the rows of an N x N map (rows are tokens, embedding dimension N)."""

    def __init__(self, n):
        super().__init__()
        self.query, self.key, self.value = nn.Linear(n, n), nn.Linear(n, n), nn.Linear(n, n)
        self.n = n

    def forward(self, d):  # d: [B, N, N]
        q, k, v = self.query(d), self.key(d), self.value(d)
        a = torch.softmax(q @ k.transpose(-1, -2) / math.sqrt(self.n), dim=-1)
        return a @ v


class RgbDvsFusion(nn.Module):
    """Sec. III-B: attention + layer norm, reverse attention, channel attention, sigmoid, mask x RGB."""

    def __init__(self, n=127):
        super().__init__()
        self.n = n
        self.attention = Attention(n)
        self.norm = nn.LayerNorm(n)
        self.reverse = nn.Conv2d(1, 1, 1)
        self.channel = nn.Conv2d(2, 2, 1)

    def mask(self, motion):
        """motion: [B, 1, N, N] crop values 0..255 -> mask [B, 1, N, N] in (0, 2)."""
        d = motion / 255.0
        a = self.norm(self.attention(d[:, 0]))[:, None]
        r = 1 - torch.sigmoid(self.reverse(d))
        c = torch.cat([a, r], 1)
        s = F.relu(self.channel(F.adaptive_avg_pool2d(c, 1))) + F.relu(self.channel(F.adaptive_max_pool2d(c, 1)))
        return torch.sigmoid(s * c).sum(1, keepdim=True), a, r, s

    def forward(self, rgb, motion):
        """rgb: [B, 3, S, S]; motion: [B, 1, S, S] (same window). Returns x_fea and the N x N mask."""
        S = rgb.shape[-1]
        small = motion if S == self.n else F.interpolate(motion, size=(self.n, self.n), mode='nearest')
        m = self.mask(small)[0]
        full = m if S == self.n else F.interpolate(m, size=(S, S), mode='nearest')
        return rgb * full, m
