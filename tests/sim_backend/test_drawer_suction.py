"""Drawer-Pick's physics: the drawer on its rails, the cabinet's top hiding a closed drawer,
the suction cup's seal and its force limit. Judged by the cup's own vacuum signal and by
the heightmap; the simulator's body poses only check what happened."""

import math

import numpy as np
import pybullet as pb
import pytest

from app.domains.backends import make_cell
from app.domains.tasks import get_task
from robot.suction import suction_z
from robot.types import Pose, Primitive, RobotError, Tool
from sim_backend.cell import SimCell, SimConfig
from sim_backend.drawer import drawer_opening_m
from sim_backend.scenes import PlanarPose
from sim_backend.suction_cup import HOLD_FORCE_N

GAP_FROM_CENTRE_M = 0.085  # the handle's gap: between the drawer's face (0.06) and its bar


def _drawer_cell(workspace, placement, seed=0):
    return SimCell(
        workspace,
        SimConfig(
            seed=seed, scene="drawer", placement=placement, suction=True, main_reach_limited=False
        ),
    )


def _axis(cell):
    """The cabinet's centre and its drawer's axis (the direction it opens), in the world."""
    (x, y, _), orn = pb.getBasePositionAndOrientation(cell.objects[1], physicsClientId=cell.client)
    yaw = pb.getEulerFromQuaternion(orn)[2]
    return (x, y), (math.cos(yaw), math.sin(yaw))


def _object_xy(cell):
    return pb.getBasePositionAndOrientation(cell.objects[0], physicsClientId=cell.client)[0][:2]


def _suction_pick(cell, xy):
    hm = cell.heightmap()
    row, col = cell.workspace.world_to_pixel(*xy)
    top = cell.workspace.grasp_height(hm, row, col, 2)
    return cell.main_arm.execute(Primitive.PICK, Pose(*xy, suction_z(top), 0.0), Tool.SUCTION)


def _pull_open(cell, travel_m=0.10):
    (cx, cy), (ax, ay) = _axis(cell)
    gx, gy = cx + ax * GAP_FROM_CENTRE_M, cy + ay * GAP_FROM_CENTRE_M
    arm = cell.support_arm
    pre = arm.execute(Primitive.PRE_PUSH, Pose(gx, gy, 0.01, 0.0))
    push = arm.execute(Primitive.PUSH, Pose(gx + ax * travel_m, gy + ay * travel_m, 0.01, 0.0))
    return pre, push


@pytest.mark.parametrize("seed", [0, 1, 2, 5])
def test_a_drawer_pulled_by_its_handle_opens_and_stays_open(workspace, seed):
    cell = _drawer_cell(workspace, "unreachable", seed)
    try:
        assert drawer_opening_m(cell.client, cell.objects[1]) == pytest.approx(0.0, abs=1e-3)
        pre, push = _pull_open(cell)
        assert pre.completed and not pre.contact and push.completed  # down in the gap, pulled
        opened = drawer_opening_m(cell.client, cell.objects[1])
        assert opened > 0.07  # 10 cm of travel less the fingers' way to the bar
        for _ in range(480):  # two seconds later: the rails' friction holds it
            pb.stepSimulation(physicsClientId=cell.client)
        assert drawer_opening_m(cell.client, cell.objects[1]) == pytest.approx(opened, abs=2e-3)
        assert _suction_pick(cell, _object_xy(cell)).object_detected  # now in reach
    finally:
        cell.close()


def test_pushing_the_drawer_from_the_wrong_side_leaves_it_closed(workspace):
    cell = _drawer_cell(workspace, "unreachable")
    try:
        (cx, cy), (ax, ay) = _axis(cell)
        # in front of the handle's bar, pushing towards the cabinet: the drawer is shut
        fx, fy = cx + ax * 0.14, cy + ay * 0.14
        cell.support_arm.execute(Primitive.PRE_PUSH, Pose(fx, fy, 0.01, 0.0))
        cell.support_arm.execute(Primitive.PUSH, Pose(fx - ax * 0.1, fy - ay * 0.1, 0.01, 0.0))
        assert drawer_opening_m(cell.client, cell.objects[1]) < 0.005
    finally:
        cell.close()


def test_a_closed_drawer_hides_its_object_and_an_open_one_shows_it(workspace):
    for placement in ("unreachable", "reachable"):
        cell = _drawer_cell(workspace, placement, seed=4)
        try:
            hm = cell.heightmap()
            row, col = workspace.world_to_pixel(*_object_xy(cell))
            if placement == "unreachable":  # the cabinet's flat top over it, nothing else
                assert hm[row, col] == pytest.approx(0.06, abs=1e-3)
                window = hm[row - 4 : row + 5, col - 4 : col + 5]
                assert np.ptp(window) < 1e-3
                assert not _suction_pick(cell, _object_xy(cell)).object_detected
            else:  # its top, under the cabinet's top, above the drawer's floor
                assert 0.03 < hm[row, col] < 0.045
                assert _suction_pick(cell, _object_xy(cell)).object_detected
        finally:
            cell.close()


def _cup_on_a_block(workspace, mass_kg):
    cell = SimCell(workspace, SimConfig(seed=3, suction=True))
    cell.set_object_pose(0, PlanarPose(0.5, 0.0, 0.3))  # in the main arm's reach
    pb.changeDynamics(cell.objects[0], -1, mass=mass_kg, physicsClientId=cell.client)
    (x, y, _), _ = cell.object_poses()[0]
    return cell, (x, y)


def test_the_cup_holds_half_a_kilo_on_a_flat_top_and_drops_it_when_released(workspace):
    cell, xy = _cup_on_a_block(workspace, 0.5)
    try:
        result = _suction_pick(cell, xy)
        assert result.completed and result.contact and result.object_detected
        assert cell.gripper.object_detected() and cell.gripper.width_m() == 0.0
        assert cell.object_poses()[0][0][2] > 0.2  # lifted, and home
        cell.deliver_held()
        assert not cell.gripper.object_detected()
        assert cell.object_poses()[0][0][2] < 0.03  # dropped onto the table outside the bin
    finally:
        cell.close()


def test_an_object_heavier_than_the_cups_force_tears_the_seal(workspace):
    heavy = 1.5 * HOLD_FORCE_N / 9.81
    cell, xy = _cup_on_a_block(workspace, heavy)
    try:
        result = _suction_pick(cell, xy)
        assert result.contact and not result.object_detected and not cell.gripper.object_detected()
        assert cell.object_poses()[0][0][2] < 0.03  # it stayed in the bin
    finally:
        cell.close()


def test_the_cup_seals_on_nothing_it_does_not_touch(workspace):
    cell, (x, y) = _cup_on_a_block(workspace, 0.1)
    try:
        # beside the block, on the table: the table is fixed, so the seal tears on the lift
        result = _suction_pick(cell, (x + 0.12, y))
        assert not result.object_detected
        assert cell.object_poses()[0][0][2] < 0.03
    finally:
        cell.close()


def test_a_cell_without_suction_refuses_a_suction_primitive_in_one_line(sim_cell):
    with pytest.raises(RobotError, match="no suction gripper for a pick"):
        sim_cell.main_arm.execute(Primitive.PICK, Pose(0.5, 0.0, 0.02, 0.0), Tool.SUCTION)


def test_the_tool_changes_with_the_primitive_and_the_jaws_draw_after_a_pre_push(workspace):
    cell = _drawer_cell(workspace, "reachable")
    try:
        assert cell.tool is Tool.JAWS
        _suction_pick(cell, _object_xy(cell))
        assert cell.tool is Tool.SUCTION and cell.gripper.object_detected()
        cell.deliver_held()
        _pull_open(cell, 0.02)
        assert cell.tool is Tool.JAWS and cell.gripper.width_m() < 0.005  # closed jaws
    finally:
        cell.close()


def test_the_real_cell_refuses_a_suction_task_before_it_connects(tmp_path):
    with pytest.raises(RobotError, match="drawer-pick needs a suction gripper"):
        make_cell("ur5e", None, get_task("drawer-pick"), 0, {"cell_file": str(tmp_path / "x")})
