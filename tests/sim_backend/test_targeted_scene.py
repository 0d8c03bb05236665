"""Targeted-Pick: the side-camera colour filter on rendered images, and the scenes."""

import numpy as np

from app.domains.success import ColourFilter, pick_succeeded
from robot.types import Pose
from sim_backend.cell import SimCell, SimConfig
from sim_backend.object_sets import TEST_OBJECTS, TRAIN_OBJECTS
from sim_backend.scenes import N_DISTRACTORS


def _cell(workspace, seed=0, **kw):
    return SimCell(
        workspace, SimConfig(seed=seed, scene="target-clutter", main_reach_limited=False, **kw)
    )


def _grasp(cell, index, depth=0.015):
    (x, y, z), yaw = cell.object_poses()[index]
    top = cell.workspace.grasp_height(cell.heightmap(), *cell.workspace.world_to_pixel(x, y))
    return Pose(x, y, max(top - depth, 0.005), yaw)


def test_colour_filter_target_held_distractor_held_nothing_held(workspace):
    cell = _cell(workspace, placement="reachable")  # target free of the distractors
    colour = ColourFilter()
    try:
        assert not colour.present(cell.side_camera.capture())  # nothing held
        result = cell.main_arm.pick(_grasp(cell, 0))
        assert result.object_detected
        assert colour.present(cell.side_camera.capture())  # the red target
        assert pick_succeeded("target-colour", result, cell)
        cell.support_arm.place(Pose(0.5, 0.1, 0.02))
        held = None
        for i in range(1, N_DISTRACTORS + 1):  # some distractor that the jaws can hold
            for turn in (0.0, np.pi / 2, np.pi / 4):
                g = _grasp(cell, i, depth=0.008)
                result = cell.support_arm.pick(Pose(g.x_m, g.y_m, g.z_m, g.yaw_rad + turn))
                if result.object_detected:
                    held = i
                    break
            if held:
                break
        assert held is not None
        assert not colour.present(cell.side_camera.capture())  # a distractor: not a success
        assert not pick_succeeded("target-colour", result, cell)
        assert pick_succeeded("gripper", result, cell)
    finally:
        cell.close()


def test_buried_target_is_surrounded_free_target_is_not(workspace):
    def crowding(cell):
        (x, y, _), _ = cell.object_poses()[0]
        near = [np.hypot(px - x, py - y) for (px, py, _), _ in cell.object_poses()[1:]]
        return sum(d < 0.08 for d in near)

    buried, free = (
        _cell(workspace, 1, placement="unreachable"),
        _cell(workspace, 1, placement="reachable"),
    )
    try:
        for _ in range(3):
            assert crowding(buried) >= 4 and crowding(free) == 0
            buried.request_scene("next"), free.request_scene("next")
    finally:
        buried.close(), free.close()


def test_same_seed_same_clutter_and_disjoint_object_sets(workspace):
    a, b = _cell(workspace, 5), _cell(workspace, 5)
    try:
        assert np.array_equal(a.heightmap(), b.heightmap())
    finally:
        a.close(), b.close()
    assert not set(TRAIN_OBJECTS) & set(TEST_OBJECTS)
    assert len(TRAIN_OBJECTS) == len(TEST_OBJECTS) == 12
    test = _cell(workspace, 5, objects="test")
    try:
        assert len(test.objects) == 1 + N_DISTRACTORS
    finally:
        test.close()
