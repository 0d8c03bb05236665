"""Workspace geometry: pixel <-> world, the projection against known boxes, refusals."""

import math

import numpy as np
import pytest

from robot.types import Pose, WorkspaceError
from robot.workspace import Workspace


def box_cloud(x0, x1, y0, y1, height, step=0.001, table=True, ws=None):
    """A synthetic cloud: the table plane sampled densely plus the top of a box."""
    pts = []
    if table and ws is not None:
        g = np.arange(ws.x_min_m, ws.x_min_m + ws.size_m, step)
        h = np.arange(ws.y_min_m, ws.y_min_m + ws.size_m, step)
        gx, gy = np.meshgrid(g, h, indexing="ij")
        pts.append(np.stack([gx.ravel(), gy.ravel(), np.zeros(gx.size)], 1))
    bx, by = np.meshgrid(np.arange(x0, x1, step / 2), np.arange(y0, y1, step / 2), indexing="ij")
    pts.append(np.stack([bx.ravel(), by.ravel(), np.full(bx.size, height)], 1))
    return np.concatenate(pts)


def test_pixel_world_round_trip(workspace):
    for row, col in [(0, 0), (127, 127), (5, 100), (64, 64)]:
        x, y = workspace.pixel_to_world(row, col)
        assert workspace.world_to_pixel(x, y) == (row, col)
    assert workspace.pixel_to_world(0, 0) == pytest.approx((0.3 + 0.4 / 256, -0.2 + 0.4 / 256))


def test_projection_of_known_box_heights_and_footprint(workspace):
    ws = workspace
    # a 5 cm x 3 cm x 42 mm box whose edges sit on pixel edges: 16 x 9.6 px footprint
    x0, y0 = ws.x_min_m + 40 * ws.resolution_m, ws.y_min_m + 70 * ws.resolution_m
    cloud = box_cloud(x0, x0 + 0.05, y0, y0 + 0.03, 0.042, ws=ws)
    hm = ws.heightmap_from_points(cloud)
    assert hm.shape == (128, 128) and hm.dtype == np.float32
    rows, cols = np.nonzero(hm > 0.001)
    assert (rows.min(), rows.max()) == (40, 55)  # 0.05 / 3.125 mm = 16 rows
    assert (cols.min(), cols.max()) == (70, 79)  # 0.03 m covers 9.6 px -> 10 columns touched
    assert hm.max() == pytest.approx(0.042, abs=1e-3)
    assert np.all(hm[hm > 0.001] == pytest.approx(0.042, abs=1e-6))
    assert hm[0, 0] == 0.0


def test_projection_max_height_per_cell_empty_cells_nan_and_outside(workspace):
    ws = workspace
    x, y = ws.pixel_to_world(10, 20)
    pts = np.array(
        [
            [x, y, 0.01],
            [x, y, 0.03],
            [x, y, 0.02],  # max wins
            [np.nan, y, 0.5],
            [x, np.nan, 0.1],  # NaN rows dropped
            [ws.x_min_m - 0.01, y, 0.05],  # outside in x
            [x, y + 0.01, 0.35],
        ]
    )  # above the box: dropped
    hm = ws.heightmap_from_points(pts)
    assert hm[10, 20] == pytest.approx(0.03)
    assert np.count_nonzero(hm) == 1


def test_projection_respects_table_height():
    ws = Workspace(table_z_m=0.1)
    x, y = ws.pixel_to_world(3, 3)
    hm = ws.heightmap_from_points(np.array([[x, y, 0.125]]))
    assert hm[3, 3] == pytest.approx(0.025)


def test_grasp_height_is_local_maximum(workspace):
    hm = np.zeros((128, 128), np.float32)
    hm[50, 52] = 0.04
    assert workspace.grasp_height(hm, 50, 50) == pytest.approx(0.04)
    assert workspace.grasp_height(hm, 50, 40) == 0.0


@pytest.mark.parametrize(
    "pose",
    [
        Pose(math.nan, 0.0, 0.05),
        Pose(0.5, 0.0, math.inf),
        Pose(0.5, 0.0, 0.05, math.nan),
        Pose(0.29, 0.0, 0.05),
        Pose(0.5, 0.21, 0.05),
        Pose(0.5, 0.0, -0.01),
        Pose(0.5, 0.0, 0.3),
    ],
)
def test_bad_poses_are_refused(workspace, pose):
    with pytest.raises(WorkspaceError, match="refused pose"):
        workspace.check_pose(pose)


def test_bad_workspace_refused():
    with pytest.raises(WorkspaceError):
        Workspace(size_m=-1)
    with pytest.raises(WorkspaceError):
        Workspace(center_x_m=math.nan)
