"""Drag-Pick's physics and bin clearing: a corner block defeats the jaws until the suction
cup drags it out; the observation after a Pre-Drag shows the cup; a bin is refilled once
empty. Judged by the gripper's and the cup's own signals."""

import math

import numpy as np
import pybullet as pb
import pytest

from app.domains.resets import bin_empty, reset_clear_bin
from app.domains.tasks import get_task
from app.training.acting import next_observation, observe
from robot.fingers import grasp_z
from robot.types import Pose, Primitive, Tool
from sim_backend.cell import SimCell, SimConfig
from sim_backend.corner_bin import CORNER_BLOCK_M


@pytest.fixture
def bin_cell(workspace):
    cell = SimCell(
        workspace, SimConfig(seed=0, scene="drag-bin", suction=True, main_reach_limited=False)
    )
    yield cell
    cell.close()


def _pose(cell, body):
    (x, y, z), orn = pb.getBasePositionAndOrientation(body, physicsClientId=cell.client)
    return (x, y, z), pb.getEulerFromQuaternion(orn)[2]


@pytest.mark.parametrize("corner", range(4))
def test_a_corner_block_defeats_the_jaws_until_the_cup_drags_it_out(bin_cell, corner):
    cell, block = bin_cell, bin_cell.objects[corner]
    (x, y, _), _ = _pose(cell, block)
    top = CORNER_BLOCK_M[2]
    for k in range(16):  # every rotation bin: a pad lands on a wall
        result = cell.main_arm.execute(Primitive.PICK, Pose(x, y, grasp_z(top), k * math.pi / 16))
        assert result.completed and not result.object_detected
    assert _pose(cell, block)[0][:2] == pytest.approx((x, y), abs=0.005)  # still in its corner
    pre = cell.support_arm.execute(Primitive.PRE_DRAG, Pose(x, y, 0.01), Tool.SUCTION)
    assert pre.contact and cell.gripper.object_detected()  # the cup sealed on its top
    toward = (cell.workspace.center_x_m - x, cell.workspace.center_y_m - y)
    end = (x + 0.45 * toward[0], y + 0.45 * toward[1])
    drag = cell.support_arm.execute(Primitive.DRAG, Pose(*end, 0.01), Tool.SUCTION)
    assert drag.completed and not cell.gripper.object_detected()  # let go where it ended
    (bx, by, bz), yaw = _pose(cell, block)
    assert (bx, by) == pytest.approx(end, abs=0.01) and bz < top  # on the table, out
    result = cell.main_arm.execute(Primitive.PICK, Pose(bx, by, grasp_z(top), yaw % math.pi))
    assert result.object_detected


def test_a_pre_drag_on_the_empty_table_makes_no_contact_and_sets_no_flag(bin_cell):
    cell, ws = bin_cell, bin_cell.workspace
    hm = cell.heightmap()
    free = np.argwhere(hm[16:-16, 16:-16] < 0.001) + 16  # 5 cm inside the walls
    rows, cols = np.nonzero(hm > 0.01)
    far = [(r, c) for r, c in free[::50] if np.min(np.hypot(rows - r, cols - c)) > 10]
    row, col = (int(v) for v in far[0])  # ... and 3 cm from any object
    before = observe(cell)
    pose = Pose(*ws.pixel_to_world(row, col), 0.01)
    result = cell.support_arm.execute(Primitive.PRE_DRAG, pose, Tool.SUCTION)
    assert result.completed and not result.contact and not cell.gripper.object_detected()
    after = next_observation(Primitive.PRE_DRAG, result, pose, before, cell, cell.support_arm)
    assert after.flag == 0
    # the cup, drawn where it stays down: a disc, not two finger pads
    raised = np.argwhere(after.heightmap > before.heightmap + 0.03)
    assert len(raised) > 0
    assert np.abs(raised - (row, col)).max() <= 6  # within its 1.6 cm radius (5.1 px)


def test_an_emptied_bin_is_refilled_and_a_cornered_one_only_every_few_episodes(bin_cell):
    task = get_task("drag-pick")
    asked = []
    for body in bin_cell.objects:  # every object out of the bin
        pb.resetBasePositionAndOrientation(
            body, (0, 1.5, 0.1), (0, 0, 0, 1), physicsClientId=bin_cell.client
        )
    assert bin_empty(bin_cell)
    outcome = reset_clear_bin(task, bin_cell, np.random.default_rng(0), None, 1, asked.append)
    assert outcome.scene_requested and "one red block in each corner" in asked[-1]
    bin_cell.request_scene(asked[-1])
    assert not bin_empty(bin_cell)
    outcome = reset_clear_bin(task, bin_cell, np.random.default_rng(0), None, 2, asked.append)
    assert not outcome.scene_requested and len(asked) == 1
    outcome = reset_clear_bin(
        task, bin_cell, np.random.default_rng(0), None, task.scene_every, asked.append
    )
    assert outcome.scene_requested


def test_a_pick_that_slips_on_the_way_home_is_not_counted(bin_cell, monkeypatch):
    """A bin's score counts objects that reach the tray: a grasp that held after the lift
    but lost its object before home (the gripper's signal at home) drops it back into the
    bin, to be picked again, and is not counted (else a bin could score over 100 %)."""
    from app.domains.tasks import agent_config
    from app.training.declutter import run_bin
    from learning.agent import ASRAgent
    from learning.selector import ThresholdSelector
    from sim_backend.cell import SimArm

    task = get_task("drag-pick")
    grasp, held_after_lift = SimArm._grasp, []

    def slipping(self, pose):
        contact, held = grasp(self, pose)
        held_after_lift.append(held)
        if held:  # it drops out on the way home: the jaws report nothing there
            self.cell.jaws.set_opening(0.14)
            self.cell.grasping = False
        return contact, held

    monkeypatch.setattr(SimArm, "_grasp", slipping)
    main = ASRAgent(agent_config(task.main), seed=0)
    rng = np.random.default_rng(0)
    out = run_bin(task, bin_cell, main, None, ThresholdSelector(0.0), 1, rng)
    assert sum(held_after_lift) >= 1 and out.picked == 0
    assert not bin_empty(bin_cell)
