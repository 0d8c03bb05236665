"""C4-equivariant convolutions in plain PyTorch.

Why by hand: on a pixel grid a 90-degree turn is exact, so C4 layers need no band-limited
steerable bases. escnn pins numpy < 2 (through lie_learn) and needs gfortran; e2cnn 0.2.3
crashes under torch 2.13 on 1x1 convs to trivial fields. These layers are exact to float
error and as fast as those libraries at equal width (FIELD-NOTES).

A *regular field* is 4 channels, one per rotation g in C4. Feature tensors are laid out
[B, fields * 4, H, W] with channel index field * 4 + g. Turning the input by 90 degrees
turns every regular feature map by 90 degrees and cycles its group axis by one (see
`rotate_regular`). Zero padding, 2x2 max-pooling and nearest upsampling of even-sized maps
all commute with 90-degree turns, so a UNet of these layers is exactly equivariant.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

GROUP = 4


def rotate_regular(x: torch.Tensor, k: int = 1) -> torch.Tensor:
    """The action of a k*90-degree turn on a regular feature tensor [B, C*4, H, W]."""
    b, c, h, w = x.shape
    x = torch.rot90(x, k, dims=(-2, -1))
    return torch.roll(x.view(b, c // GROUP, GROUP, w, h), shifts=k, dims=2).view(b, c, w, h)


class LiftConv(nn.Module):
    """Trivial (plain image) channels -> regular fields: one filter in its four turns."""

    def __init__(self, in_channels: int, out_fields: int, kernel: int = 3):
        super().__init__()
        self.kernel = kernel
        self.weight = nn.Parameter(torch.empty(out_fields, in_channels, kernel, kernel))
        self.bias = nn.Parameter(torch.zeros(out_fields))
        nn.init.kaiming_uniform_(self.weight, a=math.sqrt(5))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        o, i, k, _ = self.weight.shape
        w = torch.stack([torch.rot90(self.weight, g, dims=(-2, -1)) for g in range(GROUP)], 1)
        return F.conv2d(
            x, w.reshape(o * GROUP, i, k, k), self.bias.repeat_interleave(GROUP), padding=k // 2
        )


class GroupConv(nn.Module):
    """Regular -> regular fields. For output rotation g the filter is the base filter turned
    by g with its input-rotation axis cycled by g."""

    def __init__(self, in_fields: int, out_fields: int, kernel: int = 3):
        super().__init__()
        self.kernel = kernel
        self.weight = nn.Parameter(torch.empty(out_fields, in_fields, GROUP, kernel, kernel))
        self.bias = nn.Parameter(torch.zeros(out_fields))
        nn.init.kaiming_uniform_(self.weight.view(out_fields, -1), a=math.sqrt(5))

    def full_weight(self) -> torch.Tensor:
        o, i, _, k, _ = self.weight.shape
        turned = [
            torch.rot90(torch.roll(self.weight, g, dims=2), g, dims=(-2, -1)) for g in range(GROUP)
        ]
        return torch.stack(turned, 1).reshape(o * GROUP, i * GROUP, k, k)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return F.conv2d(
            x, self.full_weight(), self.bias.repeat_interleave(GROUP), padding=self.kernel // 2
        )


def nonlinearity(x: torch.Tensor) -> torch.Tensor:
    """Leaky ReLU: pointwise, so it commutes with the group action. Plain ReLU let a main
    policy die (every unit dark, a constant Q-map) after long runs of failed picks."""
    return F.leaky_relu(x, 0.01)


def group_pool(x: torch.Tensor, mode: str = "mean") -> torch.Tensor:
    """Regular fields -> invariant channels (one per field)."""
    b, c, h, w = x.shape
    x = x.view(b, c // GROUP, GROUP, h, w)
    return x.mean(2) if mode == "mean" else x.amax(2)
