import numpy as np
import pytest

from learning.agent import AgentConfig, ASRAgent
from learning.masks.action_masks import MaskConfig
from learning.rewards import scene_change_reward, value_reward
from learning.selector import RepeatGuard, ThresholdSelector


def test_value_reward_arithmetic():
    assert value_reward(0.2, 0.9, success=False, beta=0.05) == pytest.approx(0.7)
    assert value_reward(0.2, 0.9, success=True, beta=0.05) == pytest.approx(0.75)
    assert value_reward(0.8, 0.3, success=True, beta=0.05) == pytest.approx(-0.45)
    assert value_reward(0.8, 0.3, success=True, beta=None) == pytest.approx(-0.5)


def test_scene_change_reward_thresholds_the_changed_volume():
    before = np.zeros((128, 128), np.float32)
    before[40:72, 40:51] = 0.035  # a 10 x 3.5 x 3.5 cm block
    cell_m = 0.4 / 128
    assert scene_change_reward(before, before, cell_m) == 0.0
    nudged = np.roll(before, 1, axis=1)  # one pixel (3 mm) sideways: ~22 cm^3
    assert scene_change_reward(before, nudged, cell_m) == 0.0
    moved = np.roll(before, 6, axis=1)  # ~2 cm
    assert scene_change_reward(before, moved, cell_m) == 0.5
    # the same block on a heightmap of twice the pixels (half the cell) moved the same 2 cm
    fine = np.zeros((256, 256), np.float32)
    fine[80:144, 80:102] = 0.035
    assert scene_change_reward(fine, np.roll(fine, 12, axis=1), cell_m / 2) == 0.5
    assert scene_change_reward(fine, np.roll(fine, 2, axis=1), cell_m / 2) == 0.0


def test_selector_hands_over_both_ways():
    sel = ThresholdSelector(sigma=0.6, max_support_episodes=2)
    assert sel.choose(0.7, 0) == "main"
    assert sel.choose(0.59, 0) == "support"  # not confident: support acts
    assert sel.choose(0.59, 1) == "support"
    assert sel.choose(0.65, 1) == "main"  # confidence recovered: back to main
    assert sel.choose(0.1, 2) == "main"  # cap reached: main acts regardless


def test_value_is_zero_with_nothing_to_grasp_and_masks_follow_the_flag():
    agent = ASRAgent(AgentConfig(masks=MaskConfig(flag_masks=("near-objects", "all"))))
    empty = np.zeros((128, 128), np.float32)
    hm = empty.copy()
    hm[60:70, 60:70] = 0.03
    near = agent.masks.action_mask(hm, 0)
    assert not near[65, 65] and near[55, 65] and not near[10, 10]
    assert not near[57, 65] and not near[65, 73]  # the closed fingers would land on it
    corner = empty.copy()
    corner[2:8, 2:8] = 0.03  # against two walls: the fingers fit only on its inner sides
    beside = agent.masks.action_mask(corner, 0)
    assert beside[12:, :].any() and not beside[:4, :].any() and not beside[:, :4].any()
    assert agent.masks.action_mask(hm, 1).all()
    grasping = ASRAgent(AgentConfig(masks=MaskConfig(flag_masks=("objects",))))
    assert grasping.value(empty, 0) == 0.0
    assert grasping.masks.action_mask(hm, 0).sum() == 100


def test_repeat_guard_rules_out_spots_tried_on_the_same_scene_only():
    scene = np.zeros((128, 128), np.float32)
    scene[60:70, 40:80] = 0.035
    guard = RepeatGuard(0.4 / 128, radius_m=0.025)  # 8 px
    assert guard.avoid(scene) is None
    guard.record(scene.copy(), (20, 30))
    avoid = guard.avoid(scene)
    assert avoid[20, 30] and avoid[28, 30] and avoid[20, 22] and not avoid[29, 30]
    assert not avoid[26, 36]  # outside the disc (distance 8.5)
    assert avoid.sum() == np.count_nonzero(
        (np.arange(128)[:, None] - 20) ** 2 + (np.arange(128)[None] - 30) ** 2 <= 64
    )
    moved = np.roll(scene, 8, axis=1)  # the block moved 2.5 cm: another scene
    assert guard.avoid(moved) is None


def test_the_agent_never_chooses_an_avoided_pixel_unless_nothing_else_is_left():
    agent = ASRAgent(AgentConfig(masks=MaskConfig(flag_masks=("all",))), seed=0)
    scene = np.zeros((128, 128), np.float32)
    greedy = agent.act(scene, 0, 0.0).pixel
    avoid = np.zeros((128, 128), bool)
    avoid[greedy] = True
    assert agent.act(scene, 0, 0.0, avoid).pixel != greedy
    explored = [agent.act(scene, 0, 1.0, ~np.eye(128, dtype=bool)).pixel for _ in range(20)]
    assert all(r == c for r, c in explored)  # exploration draws from what is left
    assert agent.act(scene, 0, 0.0, np.ones((128, 128), bool)).pixel == greedy  # all ruled out
