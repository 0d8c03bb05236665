"""The 6-DOF ASR heads (Table IV, Drag-Pick's main policy): after Q1 (x, y) and Q2 (psi),
Q3 scores the grasp height z and Q4 / Q5 the tool's two tilts phi and theta, after Wang et
al.'s 6-DOF ASR, each on the crop aligned by the choices before it.

- Q3 sees the crop turned by psi (robot.types.tool_rotation: its columns run along the
  jaws' closing axis, its rows along the tool's x axis).
- Q4 / Q5 see the local occupancy around the chosen height: the crop as a solid below its
  surface, in `slices` layers one pixel apart centred on z, projected along the crop's rows
  (a side view in the closing plane, where phi tilts the tool) and along its columns (the
  view across it, where theta tilts it).

Why plain convolutions: the crop is already aligned by (x, y, psi), so a turn of the
heightmap that Q1 and Q2 follow exactly leaves these inputs unchanged. What remains is
the jaws' half-turn symmetry: the grasp (psi + pi, phi, theta) is the grasp (psi, -phi,
-theta), and a 90-degree turn of the heightmap can carry psi past pi. Tilt bins are
symmetric about 0 (no bin at exactly 0, so -phi's bin is `tilts - 1 - bin`), and each head
averages its net on the crop and on the crop turned by a half turn with the tilt bins
reversed, which makes that symmetry exact rather than learnt.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn


@dataclass(frozen=True)
class SixDofConfig:
    """Table IV's discretisation of Drag-Pick's grasps. The paper gives each rotation axis
    16 bins over [0, pi]; as tilts from vertical that would include grasps from below the
    table, so the tilts here span +-`tilt_max_rad` (the tool still reaches past a wall's
    top edge and along a leaning object's side)."""

    z_bins: int = 36
    z_range_m: tuple[float, float] = (0.02, 0.20)  # the grasp point above the table
    tilt_bins: int = 16
    tilt_max_rad: float = math.pi / 6
    slices: int = 32  # occupancy layers of Q4 / Q5, one heightmap pixel apart
    pixel_m: float = 0.4 / 128  # the heightmap's pixel (app.domains.tasks sets the workspace's)
    widths: tuple[int, ...] = (8, 16, 16, 16)
    hidden: int = 64

    def z_m(self, z_bin: int) -> float:
        """The centre of height bin `z_bin`."""
        lo, hi = self.z_range_m
        return lo + (z_bin + 0.5) * (hi - lo) / self.z_bins

    def tilt_rad(self, tilt_bin: int) -> float:
        """The centre of tilt bin `tilt_bin`: symmetric about 0, so -tilt is bin T-1-k."""
        step = 2 * self.tilt_max_rad / self.tilt_bins
        return (tilt_bin - (self.tilt_bins - 1) / 2) * step

    def z_centres(self) -> np.ndarray:
        return np.array([self.z_m(k) for k in range(self.z_bins)], dtype=np.float32)


def half_turn(crops: torch.Tensor) -> torch.Tensor:
    """[N, C, S, S] turned by 180 degrees (exact: a flip of both axes)."""
    return torch.flip(crops, dims=(-2, -1))


def occupancy_views(
    crops_m: torch.Tensor, z_m: torch.Tensor, slices: int, slice_m: float
) -> tuple[torch.Tensor, torch.Tensor]:
    """[N, 1, S, S] heights (m), [N] grasp heights -> two [N, 1, D, S] side views of the
    solid below the surface in D layers centred on z (layer 0 the lowest): the fraction of
    each line along the crop's rows (phi's view) and along its columns (theta's) that is
    occupied."""
    levels = torch.arange(slices, device=crops_m.device, dtype=crops_m.dtype) - (slices - 1) / 2
    heights = z_m.view(-1, 1, 1, 1) + levels.view(1, -1, 1, 1) * slice_m  # [N, D, 1, 1]
    solid = (crops_m >= heights).to(crops_m.dtype)  # [N, D, S, S]
    return solid.mean(2).unsqueeze(1), solid.mean(3).unsqueeze(1)


class _HeadNet(nn.Module):
    """A small CNN from one image to `outputs` values; flattened, not pooled, so that where
    the occupancy sits relative to the grasp's centre counts."""

    def __init__(self, shape: tuple[int, int], outputs: int, widths: tuple[int, ...], hidden: int):
        super().__init__()
        chans = (1, *widths)
        self.convs = nn.ModuleList(
            nn.Conv2d(chans[i], chans[i + 1], 3, padding=1) for i in range(len(widths))
        )
        h, w = shape
        for _ in widths[1:]:
            h, w = h // 2, w // 2
        self.fc = nn.Linear(widths[-1] * h * w, hidden)
        self.out = nn.Linear(hidden, outputs)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        for i, conv in enumerate(self.convs):
            if i:
                x = F.max_pool2d(x, 2)
            x = F.leaky_relu(conv(x), 0.01)
        return self.out(F.leaky_relu(self.fc(x.flatten(1)), 0.01))


class SixDofHeads(nn.Module):
    """Q3 (z), Q4 (phi) and Q5 (theta) on aligned crops of `crop_px` pixels."""

    def __init__(self, config: SixDofConfig, crop_px: int, height_scale: float):
        super().__init__()
        self.config = config
        self.height_scale = height_scale
        c = config
        self.register_buffer("z_centres_m", torch.from_numpy(c.z_centres()), persistent=False)
        self.q3 = _HeadNet((crop_px, crop_px), c.z_bins, c.widths, c.hidden)
        self.q4 = _HeadNet((c.slices, crop_px), c.tilt_bins, c.widths, c.hidden)
        self.q5 = _HeadNet((c.slices, crop_px), c.tilt_bins, c.widths, c.hidden)

    def z_values(self, crops_m: torch.Tensor) -> torch.Tensor:
        """[N, 1, S, S] aligned crops (m) -> [N, z_bins]; the same for the crop's half turn."""
        x = crops_m * self.height_scale
        return (self.q3(x) + self.q3(half_turn(x))) / 2

    def tilt_values(
        self, crops_m: torch.Tensor, z_m: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """-> ([N, tilt_bins] over phi, [N, tilt_bins] over theta) at grasp heights `z_m`;
        the crop's half turn gives the same values with the bins reversed."""
        slices, pixel_m = self.config.slices, self.config.pixel_m
        rows, cols = occupancy_views(crops_m, z_m, slices, pixel_m)
        rows_t, cols_t = occupancy_views(half_turn(crops_m), z_m, slices, pixel_m)
        q4 = (self.q4(rows) + self.q4(rows_t).flip(-1)) / 2
        q5 = (self.q5(cols) + self.q5(cols_t).flip(-1)) / 2
        return q4, q5
