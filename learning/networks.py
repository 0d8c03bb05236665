"""The ASR Q-networks: Q1 (pixel map) and Q2 (16 rotations from a crop), both C4-equivariant.

Q1 is a UNet of total stride 16 (128 -> 8) on the heightmap plus a constant plane holding the
state flag; its output is one invariant channel, the 128 x 128 Q-map, or one per level of a
planar policy that chooses its first primitive's height too (NetConfig.levels).

Q2 scores rotations psi_k = k*pi/16, k = 0..15, at a chosen pixel. A parallel gripper looks
the same after a half turn, so the four outputs of a C4 net on one crop fold into two angles
(0 and pi/2 relative to the crop). Crops taken at the eight sub-rotations j*pi/16 therefore
cover all 16 bins: bin j from crop j's (g0 + g2), bin j + 8 from its (g1 + g3). Turning the
heightmap by 90 degrees swaps the two, so the bins shift by exactly 8.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import torch
import torch.nn.functional as F
from torch import nn

from learning.c4 import GROUP, GroupConv, LiftConv, group_pool, nonlinearity
from learning.plain_nets import PlainRotationNet, PlainUNet
from learning.six_dof import SixDofConfig, SixDofHeads


@dataclass(frozen=True)
class NetConfig:
    widths: tuple[int, ...] = (4, 8, 16, 32, 32)  # regular fields at strides 1, 2, 4, 8, 16
    crop_px: int = 40  # Q2 crop side at heightmap resolution (12.5 cm at 3.125 mm/px)
    crop_widths: tuple[int, ...] = (4, 8, 8, 16)
    rotations: int = 16
    height_scale: float = 10.0  # heights in metres are ~0.03: scale them to order 0.3
    # Q1 sees the workspace's edge as a wall `border_px` wide and `border_height_m` high
    # around the heightmap (0: none). The bin's walls stand just outside the heightmap, and
    # zero padding looks like open table: a supporting policy that pushes a block away from
    # a wall must see the wall. A multiple of 8 keeps the padded side divisible by 16.
    border_px: int = 0
    border_height_m: float = 0.1
    # A third input plane: each pixel's distance from the heightmap's centre (0 there, 1 at
    # the middle of an edge). 90-degree turns about the centre leave it as it is, so Q1 stays
    # exactly C4-equivariant, and it tells each pixel where it sits in the fixed workspace,
    # which the convolutions alone learn only from the walls, 6 cm away at most
    # (scripts/receptive_field.py). A push that should end near the centre needs it.
    radial_plane: bool = False
    # A planar policy's Q1 channels: one per height its pre-primitive may go to (a push
    # along the table, a skim over a block's top). Each is an invariant field, so turning
    # the heightmap turns every channel's map and C4 equivariance is kept.
    levels: int = 1
    # False: the M-Norm-Aug baseline's plain convolutions of about the same parameter count
    # (learning.plain_nets), which learn the symmetry from augmented data instead.
    equivariant: bool = True
    # Drag-Pick's 6-DOF main policy: Q3-Q5 over z and the two tilts (learning.six_dof);
    # None: a top-down grasp, its height read off the heightmap.
    six_dof: SixDofConfig | None = None


# Network sizes (`train --net`): the (Q1, Q2) widths in regular C4 fields. "small" fits two
# CPU cores (one batch-8 update ~0.2 s on one thread); "paper" has the widths of Wang et al.'s
# equivariant ASR networks (Q1's UNet 16/32/64/128, FIELD-NOTES), ~8 s per update on the CPU.
NET_SIZES: dict[str, tuple[tuple[int, ...], tuple[int, ...]]] = {
    "small": (NetConfig.widths, NetConfig.crop_widths),
    "paper": ((16, 32, 64, 128, 128), (16, 32, 64, 128)),
}


def sized(net: NetConfig, size: str) -> NetConfig:
    """`net` with the widths of a named size."""
    if size not in NET_SIZES:
        raise ValueError(f"unknown network size {size!r}; choose one of: {', '.join(NET_SIZES)}")
    widths, crop_widths = NET_SIZES[size]
    return replace(net, widths=widths, crop_widths=crop_widths)


class EquiUNet(nn.Module):
    """Q1: [B, 2, 128, 128] (heights, flag plane) -> [B, L, 128, 128], L = `levels`.

    Encoder: lift, then a 3x3 group conv after each 2x2 max-pool (strides 2..16). Decoder:
    each level adds the upsampled coarser features (through a 1x1 group conv, applied at the
    coarse resolution where it is cheap) to the skip and refines them with a 3x3 group conv.
    Additive skips instead of concatenation halve the decoder's cost on two CPU cores.
    """

    def __init__(
        self, widths: tuple[int, ...] = NetConfig.widths, in_channels: int = 2, levels: int = 1
    ):
        super().__init__()
        w = widths
        self.lift = LiftConv(in_channels, w[0])
        self.down = nn.ModuleList(GroupConv(w[i], w[i + 1]) for i in range(len(w) - 1))
        self.mid = GroupConv(w[-1], w[-1])
        self.lateral = nn.ModuleList(GroupConv(w[i + 1], w[i], kernel=1) for i in range(len(w) - 1))
        self.refine = nn.ModuleList(GroupConv(w[i], w[i]) for i in range(len(w) - 1))
        self.head = GroupConv(w[0], levels, kernel=1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        skips = [nonlinearity(self.lift(x))]
        for conv in self.down:
            skips.append(nonlinearity(conv(F.max_pool2d(skips[-1], 2))))
        h = nonlinearity(self.mid(skips.pop()))
        for level in reversed(range(len(skips))):
            up = F.interpolate(self.lateral[level](h), scale_factor=2.0)
            h = nonlinearity(self.refine[level](nonlinearity(up + skips[level])))
        return group_pool(self.head(h))


class EquiRotationNet(nn.Module):
    """Q2 trunk: crops [N, 2, S, S] -> regular output [N, 4]."""

    def __init__(self, widths: tuple[int, ...] = NetConfig.crop_widths, in_channels: int = 2):
        super().__init__()
        self.lift = LiftConv(in_channels, widths[0])
        self.convs = nn.ModuleList(
            GroupConv(widths[i], widths[i + 1]) for i in range(len(widths) - 1)
        )
        self.head = GroupConv(widths[-1], 1, kernel=1)

    def forward(self, crops: torch.Tensor) -> torch.Tensor:
        h = nonlinearity(self.lift(crops))
        for conv in self.convs:
            h = nonlinearity(conv(F.max_pool2d(h, 2)))
        h = torch.amax(h, dim=(-2, -1), keepdim=True)  # global max: invariant to turns
        return self.head(h).flatten(1)  # [N, 4], one per rotation of the crop


def crop_offsets(crop_px: int, sub_rotations: int, span: float = math.pi / 2) -> torch.Tensor:
    """[R, S, S, 2] (row, col) offsets in pixels of each crop's samples from its centre,
    crop j turned by j * span / R.

    Offsets sit on the half-integer grid, symmetric about the centre, so a 90-degree turn
    of the heightmap maps sample points onto sample points and crops turn exactly."""
    d = torch.arange(crop_px, dtype=torch.float64) - (crop_px - 1) / 2
    dr, dc = torch.meshgrid(d, d, indexing="ij")
    out = []
    for j in range(sub_rotations):
        t = j * span / sub_rotations
        cos, sin = math.cos(t), math.sin(t)
        out.append(torch.stack([cos * dr - sin * dc, sin * dr + cos * dc], -1))
    return torch.stack(out).float()


class QNetwork(nn.Module):
    """The ASR pair (Q1, Q2) for one policy."""

    def __init__(self, config: NetConfig = NetConfig()):
        super().__init__()
        if config.rotations != 1 and config.rotations % 2:
            raise ValueError(
                "rotation bins must be 1 (planar actions) or even: half come "
                "from each crop's two axes"
            )
        if config.levels < 1 or (config.levels > 1 and config.rotations != 1):
            raise ValueError("levels must be >= 1, and above 1 only for a planar policy")
        self.config = config
        unet, rotation_net = (
            (EquiUNet, EquiRotationNet) if config.equivariant else (PlainUNet, PlainRotationNet)
        )
        self.q1 = unet(
            config.widths, in_channels=3 if config.radial_plane else 2, levels=config.levels
        )
        # Planar primitives (push, pre-push, drag) have no rotation: Q1 is the whole Q.
        self.planar = config.rotations == 1
        # the equivariant crop net reads two angles off each crop (module docstring); a plain
        # one scores one crop per bin, turned by the bin's angle over [0, pi)
        self.sub_rotations = max(config.rotations // (2 if config.equivariant else 1), 1)
        span = math.pi / 2 if config.equivariant else math.pi
        self.q2 = None if self.planar else rotation_net(config.crop_widths)
        self.register_buffer(
            "offsets", crop_offsets(config.crop_px, self.sub_rotations, span), persistent=False
        )
        self.six_dof = None
        if config.six_dof is not None:
            if self.planar:
                raise ValueError("6-DOF heads need a grasping policy's rotation bins")
            self.six_dof = SixDofHeads(config.six_dof, config.crop_px, config.height_scale)
            # crop k turned by psi_k = k pi / rotations: the frame Q3-Q5 see the grasp in
            self.register_buffer(
                "aligned_offsets",
                crop_offsets(config.crop_px, config.rotations, math.pi),
                persistent=False,
            )

    def _input(
        self, heightmaps: torch.Tensor, flags: torch.Tensor, unpadded: int = 0
    ) -> torch.Tensor:
        """Heights, the flag plane and (optionally) the radial plane; `unpadded`: the side
        of the heightmap inside a drawn-in border, which the radius is measured in."""
        b, h, w = heightmaps.shape
        plane = flags.to(heightmaps.dtype).view(b, 1, 1, 1).expand(b, 1, h, w)
        planes = [heightmaps.unsqueeze(1) * self.config.height_scale, plane]
        if self.config.radial_plane:
            half = (unpadded or h) / 2
            on = {"dtype": heightmaps.dtype, "device": heightmaps.device}
            rows = torch.arange(h, **on) - (h - 1) / 2
            cols = torch.arange(w, **on) - (w - 1) / 2
            radius = torch.sqrt(rows[:, None] ** 2 + cols[None, :] ** 2) / half
            planes.append(radius.expand(b, 1, h, w))
        return torch.cat(planes, 1)

    def q1_levels(self, heightmaps: torch.Tensor, flags: torch.Tensor) -> torch.Tensor:
        """[B, H, W] heights (m), [B] flags -> [B, L, H, W] Q-values, one map per level."""
        p = self.config.border_px
        if not p:
            return self.q1(self._input(heightmaps, flags))
        walled = F.pad(heightmaps, (p, p, p, p), value=self.config.border_height_m)
        return self.q1(self._input(walled, flags, heightmaps.shape[-2]))[..., p:-p, p:-p]

    def q1_map(self, heightmaps: torch.Tensor, flags: torch.Tensor) -> torch.Tensor:
        """[B, H, W] heights (m), [B] flags -> [B, H, W] Q-values of level 0 (the only one
        of a policy without levels, and the one its second primitive uses)."""
        return self.q1_levels(heightmaps, flags)[:, 0]

    def crops(self, heightmaps: torch.Tensor, pixels: torch.Tensor) -> torch.Tensor:
        """[B, H, W], [B, 2] (row, col) -> [B * R, 1, S, S] crops at the sub-rotations."""
        return self._sample(heightmaps, pixels, self.offsets.unsqueeze(0))

    def aligned_crops(
        self, heightmaps: torch.Tensor, pixels: torch.Tensor, rotation_bins: torch.Tensor
    ) -> torch.Tensor:
        """[B, H, W], [B, 2], [B] psi's bins -> [B, 1, S, S]: each crop turned by its psi
        (heights in metres), what Q3-Q5 see."""
        return self._sample(heightmaps, pixels, self.aligned_offsets[rotation_bins].unsqueeze(1))

    def _sample(
        self, heightmaps: torch.Tensor, pixels: torch.Tensor, offsets: torch.Tensor
    ) -> torch.Tensor:
        """Bilinear samples at `pixels` + `offsets` ([B or 1, R, S, S, 2]): [B * R, 1, S, S]."""
        b, h, w = heightmaps.shape
        r, s = offsets.shape[1], self.config.crop_px
        centre = pixels.to(torch.float32).view(b, 1, 1, 1, 2) + 0.5
        pts = centre + offsets  # [B, R, S, S, (row, col)]
        # grid_sample wants (x = col, y = row) normalised to [-1, 1] over the pixel edges.
        grid = torch.stack([pts[..., 1] / w, pts[..., 0] / h], -1) * 2 - 1
        out = F.grid_sample(
            heightmaps.unsqueeze(1),
            grid.view(b, r * s, s, 2),
            mode="bilinear",
            padding_mode="zeros",
            align_corners=False,
        )
        return out.view(b, 1, r, s, s).transpose(1, 2).reshape(b * r, 1, s, s)

    def q2_values(
        self, heightmaps: torch.Tensor, flags: torch.Tensor, pixels: torch.Tensor
    ) -> torch.Tensor:
        """[B, H, W], [B], [B, 2] -> [B, rotations] Q-values over psi in [0, pi)."""
        if self.q2 is None:
            raise ValueError("a planar policy has no rotation Q-function")
        b = heightmaps.shape[0]
        r, s = self.sub_rotations, self.config.crop_px
        crops = self.crops(heightmaps, pixels) * self.config.height_scale
        plane = flags.to(crops.dtype).repeat_interleave(r).view(b * r, 1, 1, 1)
        out = self.q2(torch.cat([crops, plane.expand(b * r, 1, s, s)], 1))
        if not self.config.equivariant:
            return out.view(b, r)  # crop j scores bin j
        g = out.view(b, r, GROUP)
        # Half-turn symmetry of the jaws: g and g + 2 are the same grasp.
        return torch.cat([(g[..., 0] + g[..., 2]) / 2, (g[..., 1] + g[..., 3]) / 2], 1)

    def z_values(
        self, heightmaps: torch.Tensor, pixels: torch.Tensor, rotation_bins: torch.Tensor
    ) -> torch.Tensor:
        """Q3: [B, H, W], [B, 2], [B] -> [B, z_bins] over the grasp height."""
        if self.six_dof is None:
            raise ValueError("a top-down policy has no height Q-function")
        return self.six_dof.z_values(self.aligned_crops(heightmaps, pixels, rotation_bins))

    def tilt_values(
        self,
        heightmaps: torch.Tensor,
        pixels: torch.Tensor,
        rotation_bins: torch.Tensor,
        z_bins: torch.Tensor,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Q4, Q5: -> ([B, tilt_bins] over phi, [B, tilt_bins] over theta) at each z."""
        if self.six_dof is None:
            raise ValueError("a top-down policy has no tilt Q-functions")
        z_m = self.six_dof.z_centres_m[z_bins]
        return self.six_dof.tilt_values(self.aligned_crops(heightmaps, pixels, rotation_bins), z_m)
