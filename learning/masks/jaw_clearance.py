"""Which grasps leave room for the open jaws: the Pick's (rotation, pixel) mask.

A Pick descends with the jaws open and stops on the first contact. When a finger pad lands
on a neighbour, the descent stops there and the jaws close on air above the object: on
Targeted-Pick's buried scenes the main policy was confident at such grasps (V^M >= sigma)
and came up empty (docs/experiments.md, "Targeted-Pick"). So a grasp is offered only where
both pads, at the grasp's yaw, come down at least `reach_m` below the top of what is between
them.

The footprint follows `robot.fingers.draw_fingers` (u along the jaw, v along the closing
axis; a pixel's row is x, its column y); the two pads are point-symmetric about the grasp,
so the mask of a heightmap turned by 90 degrees is the turned mask of the bin 90 degrees on.
Arrays in, arrays out: the caller gives the geometry in pixels.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import cv2
import numpy as np


@dataclass(frozen=True)
class JawGeometry:
    """The open jaws from above, in heightmap pixels (3.125 mm at 128 over 0.4 m)."""

    opening_px: float  # between the pads' inner faces (the pre-grasp opening)
    pad_length_px: float  # along the jaw
    pad_thickness_px: float  # along the closing axis
    top_window_px: int = 3  # the grasp's top: the highest pixel this near (AgentConfig's)
    border_blocked: bool = True  # the bin walls stand just outside the heightmap


def pad_runs(yaw_rad: float, jaws: JawGeometry) -> list[tuple[int, int, int]]:
    """The pads' pixels around a grasp at the origin as (row offset, first col, last col)."""
    reach = int(math.ceil(jaws.opening_px / 2 + jaws.pad_thickness_px + jaws.pad_length_px))
    d = np.arange(-reach, reach + 1)
    dr, dc = np.meshgrid(d, d, indexing="ij")
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    u = dr * c + dc * s
    v = np.abs(-dr * s + dc * c)
    half = jaws.opening_px / 2
    on = (np.abs(u) <= jaws.pad_length_px / 2) & (v >= half) & (v <= half + jaws.pad_thickness_px)
    runs = []
    for i, row in enumerate(on):
        cols = d[row]
        if len(cols) == 0:
            continue
        # each pad is convex, so a row holds at most one run of each pad
        breaks = np.nonzero(np.diff(cols) > 1)[0]
        starts = np.r_[cols[0], cols[breaks + 1]]
        ends = np.r_[cols[breaks], cols[-1]]
        runs += [(int(d[i]), int(a), int(b)) for a, b in zip(starts, ends)]
    return runs


@lru_cache(maxsize=8)
def _runs_per_yaw(yaws_rad: tuple[float, ...], jaws: JawGeometry) -> tuple[list, ...]:
    return tuple(pad_runs(yaw, jaws) for yaw in yaws_rad)


def _run_max(padded: np.ndarray, length: int) -> np.ndarray:
    """out[r, c] = max(padded[r, c:c + length])."""
    out = padded[:, : padded.shape[1] - length + 1].copy()
    for k in range(1, length):
        np.maximum(out, padded[:, k : k + padded.shape[1] - length + 1], out=out)
    return out


def pads_max(heightmap: np.ndarray, yaws_rad: tuple[float, ...], jaws: JawGeometry) -> np.ndarray:
    """[R, H, W]: the highest point under either pad of a grasp at each pixel and yaw."""
    hm = np.asarray(heightmap, dtype=np.float32)
    h, w = hm.shape
    all_runs = _runs_per_yaw(tuple(yaws_rad), jaws)
    p = max(max(max(abs(r), abs(a), abs(b)) for r, a, b in runs) for runs in all_runs)
    outside = np.float32(np.inf if jaws.border_blocked else 0.0)
    padded = np.pad(hm, p, constant_values=outside)
    cache: dict[int, np.ndarray] = {}
    out = np.full((len(yaws_rad), h, w), -np.inf, dtype=np.float32)
    for k, runs in enumerate(all_runs):
        for dr, c0, c1 in runs:
            n = c1 - c0 + 1
            if n not in cache:
                cache[n] = _run_max(padded, n)
            rm = cache[n]
            np.maximum(out[k], rm[p + dr : p + dr + h, p + c0 : p + c0 + w], out=out[k])
    return out


def grasp_tops(heightmap: np.ndarray, window_px: int) -> np.ndarray:
    """[H, W]: the highest point within `window_px` of each pixel (robot.Workspace.grasp_height);
    outside the image counts as the table (0)."""
    kernel = np.ones((2 * window_px + 1, 2 * window_px + 1), np.uint8)
    return cv2.dilate(
        np.asarray(heightmap, dtype=np.float32),
        kernel,
        borderType=cv2.BORDER_CONSTANT,
        borderValue=0.0,
    )


def clear_grasps(
    heightmap: np.ndarray, yaws_rad: tuple[float, ...], jaws: JawGeometry, reach_m: float
) -> np.ndarray:
    """[R, H, W] bool: where both pads get `reach_m` below the grasp's top at each yaw."""
    tops = grasp_tops(heightmap, jaws.top_window_px)
    return pads_max(heightmap, yaws_rad, jaws) <= (tops - reach_m)[None]
