"""6-DOF grasps in the sim cell: the floating jaws take the tilted pose and go in along the
tilted axis, and what they hit on the way (a wall, the object) they hit in the physics.
Judged by the gripper's own signal and the camera's heightmap; the bodies' poses only set
the scenes up."""

import math

import numpy as np
import pybullet as pb
import pytest

from robot.fingers import GRASP_POINT_ABOVE_TIP_M
from robot.types import Pose, Primitive, Tool
from sim_backend.bodies import spawn_box
from sim_backend.cell import APPROACH_Z_M, SimCell, SimConfig
from sim_backend.floating_tool import FloatingTool


@pytest.fixture
def empty_bin(workspace):
    """The Drag-Pick cell with its bin emptied, for a scene the test builds."""
    cell = SimCell(
        workspace, SimConfig(seed=0, scene="drag-bin", suction=True, main_reach_limited=False)
    )
    for body in cell.objects:
        pb.removeBody(body, physicsClientId=cell.client)
    cell.objects = []
    yield cell
    cell.close()


def _place(cell, half, xyz, pitch_rad=0.0) -> int:
    body = spawn_box(cell.client, half, xyz, 0.0, (0.2, 0.6, 0.2, 1), 0.1)
    orn = pb.getQuaternionFromEuler((0.0, pitch_rad, 0.0))
    pb.resetBasePositionAndOrientation(body, xyz, orn, physicsClientId=cell.client)
    cell.objects = [body]
    cell._settle()
    return body


def _wall_x(ws) -> float:
    return ws.center_x_m + ws.size_m / 2  # the +x wall's inner face


def _grasp(cell, grasp_point, yaw, phi, theta) -> Pose:
    """The fingertips' pose of a grasp whose grasp point is `grasp_point` (app.training.acting's
    6-DOF rule: the tips GRASP_POINT_ABOVE_TIP_M down the tool's axis)."""
    x, y, z = grasp_point
    return Pose(x, y, z - cell.workspace.table_z_m, yaw, phi, theta).backed_off(
        -GRASP_POINT_ABOVE_TIP_M
    )


@pytest.mark.parametrize("lean_deg", [15, 25])
def test_a_tilted_pick_lifts_a_plank_leaning_against_the_wall(empty_bin, lean_deg):
    """A 12 cm plank leans on the +x wall. The jaws close along the wall (world y), tilted
    about that axis by the plank's lean, so the fingers run along its length: it comes up."""
    cell, ws = empty_bin, empty_bin.workspace
    a, length, thick, width = math.radians(lean_deg), 0.12, 0.02, 0.05
    x = _wall_x(ws) - length / 2 * math.sin(a) - thick / 2 * math.cos(a) - 0.001
    z = ws.table_z_m + length / 2 * math.cos(a) + thick / 2 * math.sin(a) + 0.001
    body = _place(cell, (thick / 2, width / 2, length / 2), (x, ws.center_y_m, z), a)
    pos, orn = pb.getBasePositionAndOrientation(body, physicsClientId=cell.client)
    lean = pb.getEulerFromQuaternion(orn)[1]  # where it came to rest against the wall
    assert 0.2 < lean < 0.8 and cell.heightmap().max() > 0.05
    axis = np.array([math.sin(lean), 0.0, math.cos(lean)])
    pose = _grasp(cell, np.asarray(pos) + 0.02 * axis, 0.0, 0.0, lean)
    result = cell.main_arm.execute(Primitive.PICK, pose, Tool.JAWS)
    assert result.completed and result.object_detected
    assert cell.heightmap().max() < 0.005  # the camera sees an empty bin


def test_the_approach_runs_along_the_tilted_axis(empty_bin, monkeypatch):
    """The jaws start up the tool's axis from the grasp (not above it) and arrive tilted."""
    cell = empty_bin
    starts, arrived = [], []
    teleport = FloatingTool.teleport
    monkeypatch.setattr(
        FloatingTool, "teleport", lambda self, *a, **k: starts.append(a) or teleport(self, *a, **k)
    )
    retreat = type(cell.main_arm)._retreat
    monkeypatch.setattr(
        type(cell.main_arm),
        "_retreat",
        lambda self, pose: arrived.append(cell.jaws.tcp_full()) or retreat(self, pose),
    )
    pose = Pose(cell.workspace.center_x_m, cell.workspace.center_y_m, 0.05, 0.4, 0.3, -0.2)
    cell.main_arm.execute(Primitive.PICK, pose, Tool.JAWS)
    start = pose.backed_off_to(APPROACH_Z_M)
    xyz, yaw, tilts = starts[0]
    assert xyz == pytest.approx((start.x_m, start.y_m, start.z_m))
    assert (yaw, *tilts) == pytest.approx((0.4, 0.3, -0.2))
    assert math.dist(xyz[:2], (pose.x_m, pose.y_m)) > 0.05  # far from straight above
    x, y, z, yaw, phi, theta = arrived[0]
    assert (x, y, z) == pytest.approx((pose.x_m, pose.y_m, pose.z_m), abs=2e-3)
    assert (yaw, phi, theta) == pytest.approx((0.4, 0.3, -0.2), abs=2e-3)


@pytest.mark.parametrize("theta_deg, holds", [(0, True), (30, False)])
def test_a_tilt_into_the_wall_meets_the_wall(empty_bin, theta_deg, holds):
    """A 3 cm cube flush against the +x wall: upright jaws closing along the wall pick it;
    tilted 30 degrees with the palm towards the wall, the fingers meet the wall on the way
    down (a contact stop), close on nothing, and the cube stays in view."""
    cell, ws = empty_bin, empty_bin.workspace
    s = 0.015
    body = _place(cell, (s, s, s), (_wall_x(ws) - s - 0.0005, ws.center_y_m, ws.table_z_m + s))
    pos, _ = pb.getBasePositionAndOrientation(body, physicsClientId=cell.client)
    pose = _grasp(cell, (pos[0], pos[1], ws.table_z_m + 0.02), 0.0, 0.0, math.radians(theta_deg))
    pose = Pose(ws.clamp_x(pose.x_m), pose.y_m, pose.z_m, 0.0, 0.0, pose.theta_rad)
    result = cell.main_arm.execute(Primitive.PICK, pose, Tool.JAWS)
    assert result.object_detected is holds
    if not holds:
        assert result.contact and cell.heightmap().max() > 0.025


def test_a_drag_pick_run_from_before_6dof_grasps_still_picks_upright(workspace):
    """The pose follows the run's own agent: an upright main's decision (its config.toml
    has no six_dof) is posed top-down at the heightmap's grasp height, a 6-DOF one at its
    z and tilts."""
    from dataclasses import replace

    from app.domains.tasks import agent_config, get_task
    from app.training.acting import execute, observe
    from learning.agent import ASRAgent
    from robot.fingers import grasp_z

    spec = get_task("drag-pick").main
    cell = SimCell(
        workspace, SimConfig(seed=2, scene="drag-bin", suction=True, main_reach_limited=False)
    )
    try:
        for six_dof in (None, spec.six_dof):
            config = agent_config(replace(spec, six_dof=six_dof))
            obs = observe(cell)
            decision = ASRAgent(config, seed=1).act(obs.heightmap, 0, epsilon=1.0)
            step = execute(spec.primitives[0], decision, obs, cell, cell.main_arm, spec, config)
            top = workspace.grasp_height(obs.scene, *decision.pixel)
            if six_dof is None:
                assert not step.pose.tilted and step.pose.z_m == pytest.approx(grasp_z(top))
            else:
                assert step.pose.tilted and decision.q3 is not None
    finally:
        cell.close()
