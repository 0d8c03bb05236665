"""Ordinary (not equivariant) counterparts of the ASR networks, for the M-Norm-Aug baseline
of Table V: the same UNet and crop-net shapes with plain convolutions.

A regular C4 field is 4 channels whose filters share one set of weights, so a group conv
between w-field maps has the parameters of a plain conv between 2w-channel maps; each plain
layer here is twice as many channels as the equivariant one has fields, which keeps the
parameter counts within a few per cent (tests/learning/test_plain_nets.py). What the
equivariant net gets from its structure, this one must learn from augmented data
(learning.augment).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from learning.c4 import nonlinearity

CHANNELS_PER_FIELD = 2


def _conv(c_in: int, c_out: int, kernel: int = 3) -> nn.Conv2d:
    return nn.Conv2d(c_in, c_out, kernel, padding=kernel // 2)


class PlainUNet(nn.Module):
    """Q1: [B, C, H, W] -> [B, L, H, W], EquiUNet's layout with plain convolutions."""

    def __init__(self, widths: tuple[int, ...], in_channels: int = 2, levels: int = 1):
        super().__init__()
        w = [CHANNELS_PER_FIELD * f for f in widths]
        self.lift = _conv(in_channels, w[0])
        self.down = nn.ModuleList(_conv(w[i], w[i + 1]) for i in range(len(w) - 1))
        self.mid = _conv(w[-1], w[-1])
        self.lateral = nn.ModuleList(_conv(w[i + 1], w[i], 1) for i in range(len(w) - 1))
        self.refine = nn.ModuleList(_conv(w[i], w[i]) for i in range(len(w) - 1))
        self.head = _conv(w[0], levels, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        act = nonlinearity
        skips = [act(self.lift(x))]
        for conv in self.down:
            skips.append(act(conv(F.max_pool2d(skips[-1], 2))))
        h = act(self.mid(skips.pop()))
        for level in reversed(range(len(skips))):
            up = F.interpolate(self.lateral[level](h), scale_factor=2.0)
            h = act(self.refine[level](act(up + skips[level])))
        return self.head(h)


class PlainRotationNet(nn.Module):
    """Q2 trunk: one crop per rotation bin [N, 2, S, S] -> [N, 1], the crop turned by the
    bin's angle (the equivariant net reads two angles off each of half as many crops)."""

    def __init__(self, widths: tuple[int, ...], in_channels: int = 2):
        super().__init__()
        w = [CHANNELS_PER_FIELD * f for f in widths]
        self.lift = _conv(in_channels, w[0])
        self.convs = nn.ModuleList(_conv(w[i], w[i + 1]) for i in range(len(w) - 1))
        self.head = _conv(w[-1], 1, 1)

    def forward(self, crops: torch.Tensor) -> torch.Tensor:
        h = nonlinearity(self.lift(crops))
        for conv in self.convs:
            h = nonlinearity(conv(F.max_pool2d(h, 2)))
        h = torch.amax(h, dim=(-2, -1), keepdim=True)
        return self.head(h).flatten(1)
