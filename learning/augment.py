"""8x data augmentation for the non-equivariant baselines (M-Norm-Aug, Table V): the four
90-degree turns of the heightmap, with and without a mirror.

Wang et al. store each new transition in all eight; sampling a batch from such a buffer is
sampling transitions and then one of the eight transforms of each, uniformly, which
`transformed` does at the batch's size and cost (`augmented`, all eight at once, is what
the tests check the transforms with).

Heightmap axes are (row, col) = (x, y) of the workspace, and rotation bin k is the yaw
k * pi / bins measured from x towards y (robot.workspace.Workspace.yaw_from_bin), the angle
crop k is turned by (learning.networks.crop_offsets). Under the mirror col -> W-1-col
(y -> -y) a yaw t becomes -t; under np.rot90 (row, col) -> (W-1-col, row), a turn by
+90 degrees, t becomes t + pi/2. Bins cover [0, pi), so a quarter turn is bins / 2.
A planar policy's action_bin is its level, which no turn or mirror changes.

A 6-DOF grasp's tilts (learning.six_dof; robot.types.tool_rotation R = Rz(psi) Rx(phi)
Ry(theta)) turn with the tool: a turn keeps them, the mirror y -> -y conjugates R into
Rz(-psi) Rx(-phi) Ry(theta). Each time psi is wrapped back into [0, pi) the grasp is
rewritten as its half turn about the tool's axis, (psi + pi, -phi, -theta), the same jaws;
symmetric tilt bins negate as T-1-k. The height bin is kept.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from learning.replay import Batch

# (quarter turns, mirrored): the eight symmetries of the square, the identity first
TRANSFORMS: tuple[tuple[int, bool], ...] = tuple((k, m) for m in (False, True) for k in range(4))


def transform_heightmaps(maps: np.ndarray, turns: int, mirrored: bool) -> np.ndarray:
    """[..., H, W]: mirrored (col -> W-1-col) first, then turned by `turns` quarter turns."""
    if mirrored:
        maps = maps[..., ::-1]
    return np.ascontiguousarray(np.rot90(maps, turns, axes=(-2, -1)))


def transform_pixels(pixels: np.ndarray, side: int, turns: int, mirrored: bool) -> np.ndarray:
    """[N, 2] (row, col) under the same transform as `transform_heightmaps`."""
    row, col = pixels[:, 0].copy(), pixels[:, 1].copy()
    if mirrored:
        col = side - 1 - col
    for _ in range(turns % 4):
        row, col = side - 1 - col, row
    return np.stack([row, col], 1).astype(pixels.dtype)


def transform_bins(bins: np.ndarray, rotations: int, turns: int, mirrored: bool) -> np.ndarray:
    """Rotation bins over [0, pi) under the transform (a planar policy's, rotations 1: kept)."""
    if rotations <= 1:
        return bins
    signed = -bins if mirrored else bins
    return ((signed + turns * rotations // 2) % rotations).astype(bins.dtype)


def transform_pose_bins(
    pose_bins: np.ndarray, bins: np.ndarray, rotations: int, tilts: int, turns: int, mirrored: bool
) -> np.ndarray:
    """[N, 3] (z, phi, theta) bins of grasps with rotation bins `bins` under the transform."""
    if rotations <= 1:
        return pose_bins
    signed = -bins if mirrored else bins
    wraps = ((signed + turns * rotations // 2) // rotations) % 2  # half turns added to psi
    flip_phi = (wraps == 1) != mirrored
    flip_theta = wraps == 1
    out = pose_bins.copy()
    out[:, 1] = np.where(flip_phi, tilts - 1 - pose_bins[:, 1], pose_bins[:, 1])
    out[:, 2] = np.where(flip_theta, tilts - 1 - pose_bins[:, 2], pose_bins[:, 2])
    return out


def transformed(batch: Batch, rotations: int, rng: np.random.Generator, tilts: int = 0) -> Batch:
    """Each transition of the batch in one of its eight transforms, drawn uniformly."""
    side = batch.heightmaps.shape[-1]
    picks = rng.integers(len(TRANSFORMS), size=len(batch.rewards))
    out = {
        "heightmaps": batch.heightmaps.copy(),
        "next_heightmaps": batch.next_heightmaps.copy(),
        "pixels": batch.pixels.copy(),
        "action_bins": batch.action_bins.copy(),
    }
    six_dof = tilts and batch.pose_bins is not None
    if six_dof:
        out["pose_bins"] = batch.pose_bins.copy()
    for i, t in enumerate(picks):
        k, m = TRANSFORMS[t]
        if six_dof:
            out["pose_bins"][i] = transform_pose_bins(
                batch.pose_bins[i : i + 1], batch.action_bins[i : i + 1], rotations, tilts, k, m
            )[0]
        out["heightmaps"][i] = transform_heightmaps(batch.heightmaps[i], k, m)
        out["next_heightmaps"][i] = transform_heightmaps(batch.next_heightmaps[i], k, m)
        out["pixels"][i] = transform_pixels(batch.pixels[i : i + 1], side, k, m)[0]
        out["action_bins"][i] = transform_bins(batch.action_bins[i : i + 1], rotations, k, m)[0]
    return replace(batch, **out)


def augmented(batch: Batch, rotations: int, tilts: int = 0) -> Batch:
    """The batch in all eight transforms, [8 B]: heightmaps (and next ones), pixels and
    rotation bins (and a 6-DOF grasp's tilt bins) moved together; flags, rewards, dones and
    returns repeated."""
    side = batch.heightmaps.shape[-1]

    def each(fn) -> np.ndarray:
        return np.concatenate([fn(k, m) for k, m in TRANSFORMS])

    def repeated(a: np.ndarray | None) -> np.ndarray | None:
        return None if a is None else np.concatenate([a] * len(TRANSFORMS))

    return Batch(
        heightmaps=each(lambda k, m: transform_heightmaps(batch.heightmaps, k, m)),
        flags=repeated(batch.flags),
        pixels=each(lambda k, m: transform_pixels(batch.pixels, side, k, m)),
        action_bins=each(lambda k, m: transform_bins(batch.action_bins, rotations, k, m)),
        rewards=repeated(batch.rewards),
        next_heightmaps=each(lambda k, m: transform_heightmaps(batch.next_heightmaps, k, m)),
        next_flags=repeated(batch.next_flags),
        dones=repeated(batch.dones),
        returns=repeated(batch.returns),
        pose_bins=(
            each(
                lambda k, m: transform_pose_bins(
                    batch.pose_bins, batch.action_bins, rotations, tilts, k, m
                )
            )
            if tilts and batch.pose_bins is not None
            else repeated(batch.pose_bins)
        ),
    )
