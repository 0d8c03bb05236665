"""The simulated depth camera through robot/'s projection, against boxes of known geometry."""

import numpy as np
import pybullet as pb
import pytest

from sim_backend.cameras import OrthoDepthCamera


def _static_box(client, centre, half):
    shape = pb.createCollisionShape(pb.GEOM_BOX, halfExtents=half, physicsClientId=client)
    vis = pb.createVisualShape(pb.GEOM_BOX, halfExtents=half, physicsClientId=client)
    return pb.createMultiBody(0, shape, vis, centre, physicsClientId=client)


@pytest.mark.parametrize(
    "x0,y0,size,height",
    [
        (0.40, -0.05, (0.05, 0.025), 0.030),
        (0.5123, 0.0711, (0.0321, 0.0777), 0.0915),
        (0.31, -0.19, (0.02, 0.02), 0.150),
    ],
)
def test_heights_to_the_mm_and_footprint_to_the_pixel(workspace, x0, y0, size, height):
    ws = workspace
    client = pb.connect(pb.DIRECT)
    try:
        _static_box(client, (0.5, 0.0, -0.01), (0.5, 0.5, 0.01))  # table top at z = 0
        sx, sy = size
        _static_box(client, (x0 + sx / 2, y0 + sy / 2, height / 2), (sx / 2, sy / 2, height / 2))
        hm = ws.heightmap_from_points(OrthoDepthCamera(client, ws).capture_points())
    finally:
        pb.disconnect(client)
    # expected: the cells whose centres lie inside the box footprint
    xs = ws.x_min_m + (np.arange(128) + 0.5) * ws.resolution_m
    ys = ws.y_min_m + (np.arange(128) + 0.5) * ws.resolution_m
    inside = ((xs >= x0) & (xs <= x0 + sx))[:, None] & ((ys >= y0) & (ys <= y0 + sy))[None, :]
    seen = hm > height / 2
    assert np.array_equal(seen, inside)
    assert np.abs(hm[inside] - height).max() < 1e-3
    assert np.abs(hm[~inside]).max() < 1e-3  # the table reads as 0


def test_scene_block_height_and_side_image(sim_cell):
    hm = sim_cell.heightmap()
    assert hm.max() == pytest.approx(0.035, abs=1e-3)
    ((pos, _),) = sim_cell.object_poses()
    row, col = sim_cell.workspace.world_to_pixel(pos[0], pos[1])
    assert hm[row, col] == pytest.approx(0.035, abs=1e-3)
    image = sim_cell.side_camera.capture()
    assert image.dtype == np.uint8 and image.shape == (72, 96, 3) and image.std() > 1
