"""Primitives succeed and fail for the right reasons, judged by the gripper's own signals."""

import math

import pytest

from robot.types import Pose, WorkspaceError
from sim_backend.scenes import PlanarPose


def _block_pose(cell):
    ((pos, yaw),) = cell.object_poses()
    return pos, yaw


def _grasp_at_block(cell, yaw_offset=0.0):
    pos, yaw = _block_pose(cell)
    return Pose(pos[0], pos[1], 0.015, yaw + yaw_offset)


def test_aligned_pick_succeeds_and_returns_home_holding(sim_cell):
    sim_cell.set_object_pose(0, PlanarPose(0.5, 0.02, 0.4))
    result = sim_cell.main_arm.pick(_grasp_at_block(sim_cell))
    assert result.completed and result.object_detected
    assert 0.03 < result.gripper_width_m < 0.04  # closed on the 35 mm width
    pos, _ = _block_pose(sim_cell)
    assert pos[2] > 0.2  # lifted with the gripper...
    assert sim_cell.jaws.tcp()[:3] == pytest.approx(sim_cell.home_xyz, abs=0.01)  # ...home


def test_pick_rotated_90_degrees_lands_on_top_and_fails(sim_cell):
    sim_cell.set_object_pose(0, PlanarPose(0.5, 0.0, 0.3))
    result = sim_cell.main_arm.pick(_grasp_at_block(sim_cell, math.pi / 2))
    assert result.completed and result.contact and not result.object_detected
    assert _block_pose(sim_cell)[0][2] < 0.03  # the block stayed on the table


def test_pick_outside_main_reach_fails_but_support_arm_reaches(sim_cell):
    sim_cell.set_object_pose(0, PlanarPose(0.5, 0.13, 0.0))
    result = sim_cell.main_arm.pick(_grasp_at_block(sim_cell))
    assert not result.completed and not result.object_detected
    assert "reach" in result.fault
    assert sim_cell.support_arm.pick(_grasp_at_block(sim_cell)).object_detected


def test_pick_on_empty_table_detects_nothing(sim_cell):
    sim_cell.set_object_pose(0, PlanarPose(0.45, 0.0, 0.0))
    result = sim_cell.main_arm.pick(Pose(0.55, 0.05, 0.015, 0.0))
    assert result.completed and not result.object_detected and not result.contact


def test_place_puts_the_block_down_where_commanded(sim_cell):
    sim_cell.set_object_pose(0, PlanarPose(0.5, 0.0, 0.0))
    assert sim_cell.support_arm.pick(_grasp_at_block(sim_cell)).object_detected
    result = sim_cell.support_arm.place(Pose(0.42, -0.08, 0.018, 1.0))
    assert result.completed and not sim_cell.gripper.object_detected()
    pos, yaw = _block_pose(sim_cell)
    assert pos[:2] == pytest.approx((0.42, -0.08), abs=0.01)
    assert pos[2] == pytest.approx(0.0175, abs=0.003)
    assert (yaw - 1.0 + math.pi / 2) % math.pi - math.pi / 2 == pytest.approx(0.0, abs=0.05)


@pytest.mark.parametrize("direction", [(0, 1), (0, -1), (1, 0), (-1, 0)])
def test_push_moves_the_block_the_commanded_way(sim_cell, direction):
    sim_cell.set_object_pose(0, PlanarPose(0.5, 0.0, math.pi / 4))
    dx, dy = direction
    start = Pose(0.5 - 0.07 * dx, 0.0 - 0.07 * dy, 0.01)
    end = Pose(0.5 + 0.05 * dx, 0.0 + 0.05 * dy, 0.01)
    pre = sim_cell.support_arm.pre_push(start)
    assert pre.completed and not pre.contact
    assert sim_cell.jaws.tcp()[:2] == pytest.approx((start.x_m, start.y_m), abs=0.005)  # stays
    assert sim_cell.support_arm.push(end).completed
    pos, _ = _block_pose(sim_cell)
    moved = ((pos[0] - 0.5) * dx + pos[1] * dy, (pos[0] - 0.5) * dy - pos[1] * dx)
    assert moved[0] > 0.03  # along the push
    assert abs(moved[1]) < 0.03  # not much sideways
    assert sim_cell.jaws.tcp()[:3] == pytest.approx(sim_cell.home_xyz, abs=0.01)


@pytest.mark.parametrize(
    "block", [(0.13, 0.0, 0.0), (0.13, 0.06, math.pi / 4), (0.13, 0.13, math.pi / 2)]
)
def test_a_push_from_the_wall_side_to_the_centre_brings_the_block_within_reach(sim_cell, block):
    """Block-Push's premise: a block out of the main arm's reach comes back into it with one
    Pre-Push on its wall side and one Push towards the workspace centre, and is then picked."""
    ws, region = sim_cell.workspace, sim_cell.config.region
    cx, cy = ws.center_x_m, ws.center_y_m
    bx, by, yaw = block
    sim_cell.set_object_pose(0, PlanarPose(cx + bx, cy + by, yaw))
    pos, _ = _block_pose(sim_cell)
    assert not region.in_inner(ws, pos[0], pos[1])
    assert not sim_cell.main_arm.pick(_grasp_at_block(sim_cell)).completed  # out of reach
    out = math.hypot(bx, by)
    ux, uy = bx / out, by / out
    assert sim_cell.support_arm.pre_push(
        Pose(cx + bx + 0.035 * ux, cy + by + 0.035 * uy, 0.01)
    ).completed
    assert sim_cell.support_arm.push(Pose(cx + 0.03 * ux, cy + 0.03 * uy, 0.01)).completed
    pos, _ = _block_pose(sim_cell)
    assert region.in_inner(ws, pos[0], pos[1])
    assert sim_cell.main_arm.pick(_grasp_at_block(sim_cell)).object_detected


def test_push_without_pre_push_is_refused(sim_cell):
    result = sim_cell.support_arm.push(Pose(0.5, 0.0, 0.01))
    assert not result.completed and "pre-push" in result.fault


def test_pre_drag_reports_contact_only_on_an_object(sim_cell):
    sim_cell.set_object_pose(0, PlanarPose(0.5, 0.0, 0.0))
    assert sim_cell.support_arm.pre_drag(Pose(0.5, 0.0, 0.01)).contact
    sim_cell.support_arm.home()
    assert not sim_cell.support_arm.pre_drag(Pose(0.4, 0.1, 0.01)).contact


@pytest.mark.parametrize(
    "pose",
    [
        Pose(math.nan, 0.0, 0.02),
        Pose(0.5, 0.0, 0.02, math.inf),
        Pose(0.75, 0.0, 0.02),
        Pose(0.5, 0.0, -0.05),
    ],
)
def test_bad_poses_are_refused_before_anything_moves(sim_cell, pose):
    before = sim_cell.jaws.tcp()
    block_before = _block_pose(sim_cell)
    for primitive in (
        sim_cell.main_arm.pick,
        sim_cell.support_arm.place,
        sim_cell.support_arm.pre_push,
        sim_cell.support_arm.drag,
    ):
        with pytest.raises(WorkspaceError, match="refused pose"):
            primitive(pose)
    assert sim_cell.jaws.tcp() == before
    assert _block_pose(sim_cell) == block_before
