"""Where a push can end and still move something: on a straight line from the fingers that
runs through an object, past the object's near face (the Push action mask, app.training.acting).

A push is a straight planar move from where the Pre-Push left the fingers. One whose line
misses every object leaves the scene as it was; the supporting policy's Q-map cannot tell
those from the others at first (its pixels see ~6 cm of the heightmap, scripts/
receptive_field.py) and its greedy pushes went anywhere.
"""

from __future__ import annotations

import cv2
import numpy as np

ANGLE_BINS = 180  # 2 degrees each
MIN_OBJECT_PX = 10  # smaller blobs on the heightmap are noise, not something to push


def erode(mask: np.ndarray, px: int) -> np.ndarray:
    """The pixels of `mask` whose whole (2 px + 1)-square neighbourhood is in it (outside the
    image counts as empty)."""
    if px <= 0:
        return mask
    kernel = np.ones((2 * px + 1, 2 * px + 1), np.uint8)
    return cv2.erode(
        np.asarray(mask, np.uint8), kernel, borderType=cv2.BORDER_CONSTANT, borderValue=0
    ).astype(bool)


def object_centres(objects: np.ndarray) -> np.ndarray:
    """A mask holding the centre pixel (the centroid, rounded) of each object blob."""
    count, _, stats, centroids = cv2.connectedComponentsWithStats(
        objects.astype(np.uint8), connectivity=8
    )
    out = np.zeros(objects.shape, dtype=bool)
    for k in range(1, count):
        if stats[k, cv2.CC_STAT_AREA] >= MIN_OBJECT_PX:
            col, row = centroids[k]
            out[int(round(row)), int(round(col))] = True
    return out


def through_objects(
    objects: np.ndarray,
    start: tuple[float, float],
    contact_px: int = 3,
    beyond_px: int = 4,
    inside_px: int = 0,
    max_px: int = 0,
    cores: np.ndarray | None = None,
) -> np.ndarray:
    """Pixels e such that the segment start -> e passes within `contact_px` (half the closed
    fingers' width) of an object pixel and ends at least `beyond_px` past the nearest one on
    that line. With `inside_px`, the lines must pass through the objects eroded by that
    much (their cores), not graze them; where that leaves no object, the objects as they are.
    With `cores` (a mask, e.g. each object's centre pixel), they must pass within
    `contact_px` of one of those instead. With `max_px`, they end at most that far past it (a
    push's travel once it meets the object). Rays are resolved in 2-degree bins; the start
    itself is never included."""
    objects = np.asarray(objects, dtype=bool)
    core = erode(objects, inside_px) if cores is None else np.asarray(cores, dtype=bool)
    if (inside_px > 0 or cores is not None) and core.any():
        near = through_objects(objects, start, contact_px, beyond_px, max_px=max_px)
        return near & through_objects(core, start, contact_px, 0)
    h, w = objects.shape
    rows, cols = np.mgrid[:h, :w]
    dr, dc = rows - float(start[0]), cols - float(start[1])
    dist = np.hypot(dr, dc)
    angle = np.arctan2(dr, dc)
    out = np.zeros(objects.shape, dtype=bool)
    if not objects.any():
        return out
    o_dist, o_angle = dist[objects], angle[objects]
    keep = o_dist > 0.5
    o_dist, o_angle = o_dist[keep], o_angle[keep]
    if not len(o_dist):
        return out
    # each object pixel covers the angles within contact_px of it, seen from the start
    half = np.arctan2(contact_px, o_dist)
    width = 2 * np.pi / ANGLE_BINS
    lo = np.floor((o_angle - half + np.pi) / width).astype(int)
    hi = np.floor((o_angle + half + np.pi) / width).astype(int)
    nearest = np.full(ANGLE_BINS, np.inf)
    for k in range(int((hi - lo).max()) + 1):
        covered = lo + k <= hi
        np.minimum.at(nearest, (lo[covered] + k) % ANGLE_BINS, o_dist[covered])
    bins = np.floor((angle + np.pi) / width).astype(int) % ANGLE_BINS
    ends = dist >= nearest[bins] + beyond_px
    return ends & (dist <= nearest[bins] + max_px) if max_px > 0 else ends
