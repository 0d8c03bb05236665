"""The Pick's room for the open jaws (learning.masks.jaw_clearance): the pads' footprint, scenes of
known geometry, the 90-degree symmetry, the agent under the mask, and the simulator's verdict
on the grasps it rules out."""

import math
from dataclasses import replace

import numpy as np
import pybullet as pb
import pytest

from app.domains.backends import make_cell
from app.domains.tasks import PICK_MAIN, TARGET_JAW_CLEARANCE_M, agent_config, get_task
from learning.agent import ASRAgent
from learning.masks.jaw_clearance import JawGeometry, clear_grasps, pad_runs
from robot.fingers import PREGRASP_WIDTH_M, FingerGeometry, draw_fingers, grasp_z
from robot.types import Pose
from sim_backend.scenes import BLOCK_SIZE_M, PlanarPose

BINS = 16
YAWS = tuple(k * math.pi / BINS for k in range(BINS))
RES_M = 0.4 / 128
JAWS = JawGeometry(
    PREGRASP_WIDTH_M / RES_M,
    FingerGeometry().pad_length_m / RES_M,
    FingerGeometry().pad_thickness_m / RES_M,
)
TOP_M = BLOCK_SIZE_M[2]


def _block(rows=slice(48, 80), cols=slice(58, 70)) -> np.ndarray:
    """The 10 x 3.5 cm target block along x (rows), 3.5 cm tall, centred on pixel (64, 64)."""
    hm = np.zeros((128, 128), np.float32)
    hm[rows, cols] = TOP_M
    return hm


@pytest.mark.parametrize("k", range(BINS))
def test_the_pads_are_where_the_observation_draws_the_fingers(workspace, k):
    x, y = workspace.pixel_to_world(64, 64)
    drawn = (
        draw_fingers(
            np.zeros((128, 128), np.float32),
            workspace,
            Pose(x, y, workspace.table_z_m, YAWS[k]),
            PREGRASP_WIDTH_M,
        )
        > 0
    )
    pads = np.zeros((128, 128), bool)
    for dr, c0, c1 in pad_runs(YAWS[k], JAWS):
        pads[64 + dr, 64 + c0 : 64 + c1 + 1] = True
    assert (pads == drawn).all()


def test_a_grasp_across_the_block_fits_one_along_it_lands_on_its_ends():
    clear = clear_grasps(_block(), YAWS, JAWS, TARGET_JAW_CLEARANCE_M)
    assert clear[0, 64, 64]  # closing across its 3.5 cm width
    assert not clear[8, 64, 64]  # closing along its 10 cm: the pads come down on it
    assert not clear[:, 64, 64].all() and clear[:, 64, 64].sum() >= 3


@pytest.mark.parametrize("neighbour_m, fits", [(0.05, False), (0.026, False), (0.024, True)])
def test_a_neighbour_under_a_pad_blocks_the_grasp_when_it_stands_within_1_cm_of_the_top(
    neighbour_m, fits
):
    hm = _block()
    hm[58:71, 78:90] = neighbour_m  # beside the block, 4.4 cm from its axis
    clear = clear_grasps(hm, YAWS, JAWS, TARGET_JAW_CLEARANCE_M)
    assert bool(clear[0, 64, 64]) is fits


def test_the_bin_walls_just_outside_the_heightmap_block_the_pads():
    hm = _block(cols=slice(2, 14))  # the block along the wall at column 0
    assert not clear_grasps(hm, YAWS, JAWS, TARGET_JAW_CLEARANCE_M)[0, 64, 8]
    free = replace(JAWS, border_blocked=False)
    assert clear_grasps(hm, YAWS, free, TARGET_JAW_CLEARANCE_M)[0, 64, 8]


def test_turning_the_scene_by_90_degrees_turns_the_mask_and_shifts_the_bins_by_8():
    rng = np.random.default_rng(0)
    hm = np.zeros((128, 128), np.float32)
    for _ in range(12):
        r, c, h, w = rng.integers(0, 118, 2).tolist() + rng.integers(4, 20, 2).tolist()
        hm[r : r + h, c : c + w] = rng.uniform(0.01, 0.07)
    clear = clear_grasps(hm, YAWS, JAWS, TARGET_JAW_CLEARANCE_M)
    turned = clear_grasps(np.rot90(hm).copy(), YAWS, JAWS, TARGET_JAW_CLEARANCE_M)
    for k in range(BINS):
        assert (turned[(k + 8) % BINS] == np.rot90(clear[k])).all()
    assert 0.05 < clear.mean() < 0.95  # the scene leaves some grasps with room and some without


def _main(clearance: bool = True) -> ASRAgent:
    """Targeted-Pick's main policy (or one without the check), frozen as stage 2 uses it."""
    spec = replace(PICK_MAIN, jaw_clearance_m=TARGET_JAW_CLEARANCE_M if clearance else None)
    return ASRAgent(agent_config(spec), seed=3).frozen()


def test_the_main_policy_picks_only_where_the_jaws_fit_greedy_or_exploring():
    hm = _block()
    hm[58:71, 78:90] = 0.05  # a tall neighbour on one side
    agent = _main()
    clear = clear_grasps(hm, YAWS, JAWS, TARGET_JAW_CLEARANCE_M)
    decisions = [agent.act(hm, 0, eps) for eps in [0.0] * 3 + [1.0] * 60]
    assert all(clear[d.rotation_bin, d.pixel[0], d.pixel[1]] for d in decisions)
    assert len({d.rotation_bin for d in decisions}) > 2  # exploring still varies the yaw
    # its confidence is the best Q1 where some rotation fits, at most the unmasked one
    q1 = agent.q1_map(hm, 0)
    assert agent.value(hm, 0) == pytest.approx(float(q1[(hm > 0.01) & clear.any(0)].max()))
    assert agent.value(hm, 0) <= _main(clearance=False).value(hm, 0) + 1e-6


def test_a_main_policy_tries_every_grasp_while_it_learns_and_checks_once_frozen():
    hm = _block()
    hm[58:71, 78:90] = 0.05
    learning = ASRAgent(agent_config(get_task("targeted-pick").main), seed=3)
    frozen = learning.frozen()
    assert learning.masks.clear_grasps(hm) is None and frozen.masks.clear_grasps(hm) is not None
    assert frozen.net is learning.net  # the same weights: stage 1's training shows through
    blocked = ~frozen.masks.clear_grasps(hm)
    explored = [learning.act(hm, 0, 1.0) for _ in range(80)]
    assert any(blocked[d.rotation_bin, d.pixel[0], d.pixel[1]] for d in explored)


def test_stage_2_and_evaluation_use_the_frozen_main(workspace):
    from app.domains.tasks import support_agent_config
    from app.storage.runs import RunConfig
    from app.training.supervisor import SupportTrainer

    task = get_task("targeted-pick")
    config = RunConfig(
        task=task.name,
        agent=agent_config(task.main),
        support_agent=support_agent_config(task.support),
    )
    cell = make_cell("sim", workspace, task, 0)
    try:
        main = ASRAgent(config.agent, seed=0)
        trainer = SupportTrainer(config, task, cell, main, ASRAgent(config.support_agent, seed=1))
        assert trainer.main.masks.checks_jaws and trainer.main.net is main.net
        from app.training.declutter import evaluate

        used = []
        freeze = main.frozen
        main.frozen = lambda: used.append(freeze()) or used[-1]  # type: ignore[method-assign]
        evaluate(task, cell, main, None, 1)
        assert len(used) == 1 and used[0].masks.checks_jaws
    finally:
        cell.close()


def test_with_no_room_anywhere_the_policy_still_picks_among_the_objects():
    hm = np.full((128, 128), 0.05, np.float32)  # packed wall to wall
    hm[60:70, 60:70] = TOP_M
    assert not clear_grasps(hm, YAWS, JAWS, TARGET_JAW_CLEARANCE_M).any()
    agent, unchecked = _main(), _main(clearance=False)
    assert agent.act(hm, 0, 0.0).pixel == unchecked.act(hm, 0, 0.0).pixel
    assert agent.value(hm, 0) == unchecked.value(hm, 0)


def test_targeted_pick_s_main_policy_checks_the_jaws_and_the_block_tasks_do_not():
    from robot.workspace import GRASP_TOP_RADIUS_PX

    config = agent_config(get_task("targeted-pick").main)
    assert config.masks.jaw_clearance_m == TARGET_JAW_CLEARANCE_M
    assert config.masks.jaw_top_window_px == GRASP_TOP_RADIUS_PX  # where the arm's descent stops
    assert agent_config(get_task("block-push").main).masks.jaw_clearance_m == 0.0


@pytest.mark.parametrize("neighbour_m, held", [(0.05, False), (0.015, True)])
def test_in_the_simulator_a_pad_on_a_tall_neighbour_comes_up_empty_and_is_ruled_out(
    workspace, neighbour_m, held
):
    cell = make_cell("sim", workspace, get_task("block-push"), 0)
    try:
        cell.set_object_pose(0, PlanarPose(0.5, 0.0, 0.0))  # along x
        c = cell.client
        shape = pb.createCollisionShape(
            pb.GEOM_BOX, halfExtents=(0.025, 0.025, neighbour_m / 2), physicsClientId=c
        )
        pb.createMultiBody(0.0, shape, -1, (0.5, 0.07, neighbour_m / 2), physicsClientId=c)
        hm = cell.heightmap()
        row, col = workspace.world_to_pixel(0.5, 0.0)
        fits = clear_grasps(hm, YAWS, JAWS, TARGET_JAW_CLEARANCE_M)[0, row, col]
        result = cell.main_arm.pick(
            Pose(0.5, 0.0, grasp_z(workspace.grasp_height(hm, row, col)), 0.0)
        )  # closing across the block, along y
        assert result.object_detected is held
        assert bool(fits) is held
    finally:
        cell.close()
