"""Targeted-Pick's skim: a second Pre-Push level, 8 mm above the target's top, that pushes
what lies on the target off it (app.domains.tasks.TARGET_SKIM_HEIGHT_M)."""

import numpy as np
import pybullet as pb
import pytest

from app.domains.backends import make_cell
from app.domains.tasks import (
    PRE_PRIMITIVE_Z_M,
    TARGET_SKIM_HEIGHT_M,
    get_task,
    support_agent_config,
)
from app.training.acting import Observation, pose_for
from learning.agent import ASRAgent, Decision
from learning.masks.action_masks import push_ends
from learning.masks.push_lines import through_objects
from robot.types import Pose, Primitive
from sim_backend.scenes import BLOCK_SIZE_M, PlanarPose

BLOCK_TOP_M = BLOCK_SIZE_M[2]


def _covered_block() -> np.ndarray:
    """A 3.5 cm block (rows 50-61, cols 48-79) with a 7 cm box on its upper middle."""
    hm = np.zeros((128, 128), np.float32)
    hm[50:62, 48:80] = BLOCK_TOP_M
    hm[50:56, 60:71] = 0.07
    return hm


def _agent() -> ASRAgent:
    return ASRAgent(support_agent_config(get_task("targeted-pick").support))


def test_the_skim_starts_clear_of_what_stands_above_the_block_and_near_it():
    agent = _agent()
    assert agent.levels == 2 and agent.net.config.levels == 2
    hm = _covered_block()
    low, skim = agent.masks.level_masks(hm, 0)
    on_block_top = (58, 52)  # the block's bare end, 8 px from the box
    assert skim[on_block_top] and not low[on_block_top]  # the fingers pass 8 mm above it
    assert not skim[52, 65] and not low[52, 65]  # on the box
    assert low[70, 64] and skim[70, 64]  # the table beside both
    assert low[58, 92] and not skim[58, 92]  # beside the block's end, 22 px from the box
    # the second primitive has one level, and a scene with nothing above the block no skim
    assert agent.masks.level_masks(hm, 1).shape == (1, 128, 128)
    flat = np.where(hm > 0.05, BLOCK_TOP_M, hm)
    low_flat, skim_flat = agent.masks.level_masks(flat, 0)
    assert not skim_flat.any() and np.array_equal(low_flat, agent.masks.action_mask(flat, 0))


@pytest.mark.slow
def test_the_policy_chooses_among_both_levels_only_where_each_is_allowed():
    agent = _agent()
    hm = _covered_block()
    masks = agent.masks.level_masks(hm, 0)
    levels = []
    for _ in range(80):
        d = agent.act(hm, 0, 1.0)
        assert masks[d.level][d.pixel] and d.rotation_bin == 0
        levels.append(d.level)
    assert set(levels) == {0, 1}
    # exploring, a level is drawn first: a skim's smaller mask is not starved
    spread = _covered_block()
    for r, c in ((15, 15), (15, 100), (100, 20), (105, 105), (100, 64)):
        spread[r : r + 8, c : c + 8] = 0.02  # low objects all over: pushes along the table
    masks = agent.masks.level_masks(spread, 0)
    assert masks[1].sum() < 0.3 * masks[0].sum()
    levels = [agent.act(spread, 0, 1.0).level for _ in range(80)]
    assert 0.35 < np.mean(levels) < 0.65
    greedy = agent.act(hm, 0, 0.0)
    q = agent.q1_levels(hm, 0)
    assert greedy.value == pytest.approx(float(np.where(masks, q, -np.inf).max()))
    assert greedy.value == pytest.approx(float(q[greedy.level][greedy.pixel]))


def test_a_level_1_pre_push_goes_to_the_skim_height(workspace):
    heights = _agent().config.masks.level_heights_m
    assert heights == (PRE_PRIMITIVE_Z_M, TARGET_SKIM_HEIGHT_M)
    cell = make_cell("sim", workspace, get_task("block-push"), 0)
    try:
        obs = Observation(cell.heightmap(), 0, cell.heightmap())
        for level, z in ((0, PRE_PRIMITIVE_Z_M), (1, TARGET_SKIM_HEIGHT_M)):
            d = Decision(
                (64, 64), 0, np.zeros((128, 128), np.float32), np.zeros(1), 0.0, False, level=level
            )
            pose = pose_for(Primitive.PRE_PUSH, d, obs, cell, cell.support_arm, 1, heights)
            assert pose.z_m == pytest.approx(workspace.table_z_m + z)
    finally:
        cell.close()


def test_a_skim_s_push_must_meet_what_lies_on_the_block_not_the_block():
    config = _agent().config.masks
    hm = _covered_block()
    start = (60, 40)  # left of the block, level with its lower half (below the box)
    low = push_ends(config, hm, start, PRE_PRIMITIVE_Z_M)
    high = push_ends(config, hm, start, TARGET_SKIM_HEIGHT_M)
    assert low[60, 100] and not high[60, 100]  # along the block's lower half: misses the box
    assert high[50, 100] and low[50, 100]  # through the box
    assert np.array_equal(
        high,
        through_objects(
            hm > TARGET_SKIM_HEIGHT_M - config.level_margin_m,
            start,
            inside_px=config.push_inside_px,
        ),
    )


@pytest.fixture
def covered_cell(workspace):
    """The block along x at (0.5, 0), a 5 x 5 x 3 cm box lying on its middle."""
    cell = make_cell("sim", workspace, get_task("block-push"), 0)
    cell.set_object_pose(0, PlanarPose(0.5, 0.0, 0.0))
    c = cell.client
    shape = pb.createCollisionShape(
        pb.GEOM_BOX, halfExtents=(0.025, 0.025, 0.015), physicsClientId=c
    )
    box = pb.createMultiBody(0.05, shape, -1, (0.5, 0.0, BLOCK_TOP_M + 0.016), physicsClientId=c)
    pb.changeDynamics(box, -1, lateralFriction=0.7, physicsClientId=c)
    for _ in range(240):
        pb.stepSimulation(physicsClientId=c)
    cell.box = box
    yield cell
    cell.close()


def _position(cell, body):
    return np.array(pb.getBasePositionAndOrientation(body, physicsClientId=cell.client)[0])


@pytest.mark.parametrize(
    "z, box_stays_on, block_moves",
    [
        (TARGET_SKIM_HEIGHT_M, False, False),  # the skim clears the block's top
        (PRE_PRIMITIVE_Z_M, True, True),  # a push along the table carries the box with the block
    ],
)
def test_a_skim_pushes_the_box_off_the_block_a_low_push_moves_both(
    covered_cell, z, box_stays_on, block_moves
):
    cell, arm = covered_cell, covered_cell.support_arm
    block0, box0 = _position(cell, cell.objects[0]), _position(cell, cell.box)
    assert box0[2] > BLOCK_TOP_M  # on the block
    assert arm.pre_push(Pose(0.5 - 0.09, 0.0, z, 0.0)).contact is False
    assert arm.push(Pose(0.5 + 0.08, 0.0, z, 0.0)).completed
    block, box = _position(cell, cell.objects[0]), _position(cell, cell.box)
    assert bool(box[2] > BLOCK_TOP_M) is box_stays_on
    assert bool(np.hypot(*(block - block0)[:2]) > 0.02) is block_moves
