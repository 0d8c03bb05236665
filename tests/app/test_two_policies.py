"""Flags, finger superimposition, retries, the value reward and the hand-over, on the sim."""

from dataclasses import replace

import numpy as np
import pytest

from app.domains.backends import make_cell
from app.domains.tasks import get_task
from app.storage.runs import RunConfig
from app.training.acting import act, observe
from app.training.declutter import run_episode
from app.training.supervisor import SupportTrainer
from learning.agent import AgentConfig, Decision
from learning.masks.action_masks import MaskConfig
from learning.masks.push_lines import through_objects
from learning.selector import ThresholdSelector
from robot.types import Pose, Primitive, PrimitiveResult
from sim_backend.scenes import PlanarPose


class Scripted:
    """An agent that plays a fixed list of (pixel, rotation bin) and reports set values."""

    config = AgentConfig()

    def __init__(self, actions=(), values=None):
        self.actions = list(actions)
        self.values = values or (lambda hm: 0.0)
        self.seen_flags = []

    def act(self, heightmap, flag, epsilon, avoid=None):
        self.seen_flags.append(flag)
        pixel, rot = self.actions.pop(0)
        return Decision(
            pixel, rot, np.zeros((128, 128), np.float32), np.zeros(16, np.float32), 0.0, False
        )

    def value(self, heightmap, flag):
        return self.values(heightmap)

    def frozen(self):  # as stage 2 and evaluation use a main policy: a script has no mask
        return self


def _outcome(episode):
    return episode.success, episode.actions, episode.support_actions


def _pixel(ws, x, y):
    return ws.world_to_pixel(x, y)


@pytest.fixture
def block_cell(workspace):
    cell = make_cell("sim", workspace, get_task("block-pick"), 0)
    cell.set_object_pose(0, PlanarPose(0.5, 0.0, 0.0))  # long axis along x
    yield cell
    cell.close()


def test_pick_sets_the_flag_only_when_holding_and_place_clears_it(block_cell, workspace):
    spec = get_task("block-pick").support
    agent = Scripted(
        [
            (_pixel(workspace, 0.58, 0.12), 0),
            (_pixel(workspace, 0.5, 0.0), 0),
            (_pixel(workspace, 0.45, -0.05), 0),
        ]
    )
    arm = block_cell.support_arm
    miss = act(agent, spec, observe(block_cell), block_cell, arm, 0.0)
    assert miss.primitive is Primitive.PICK and miss.after.flag == 0
    hit = act(agent, spec, miss.after, block_cell, arm, 0.0)
    assert hit.primitive is Primitive.PICK and hit.after.flag == 1 and hit.after.held_z_m
    assert hit.after.heightmap.max() < 0.005  # the camera sees an empty bin
    place = act(agent, spec, hit.after, block_cell, arm, 0.0)
    assert place.primitive is Primitive.PLACE and place.after.flag == 0 and place.ends_sequence
    assert place.after.heightmap.max() == pytest.approx(0.035, abs=2e-3)


def test_pre_push_sets_the_flag_and_draws_the_fingers_in(block_cell, workspace):
    spec = get_task("block-push").support
    agent = Scripted([(_pixel(workspace, 0.5, -0.06), 0), (_pixel(workspace, 0.5, 0.06), 0)])
    before = observe(block_cell)
    pre = act(agent, spec, before, block_cell, block_cell.support_arm, 0.0)
    assert pre.primitive is Primitive.PRE_PUSH and pre.after.flag == 1
    assert pre.after.scene is before.scene  # the camera is occluded: V^M keeps the last view
    drawn = pre.after.heightmap - before.heightmap
    rows, cols = np.nonzero(drawn > 0.01)
    xs, ys = workspace.pixel_to_world(rows, cols)
    assert abs(xs.mean() - 0.5) < 0.005 and abs(ys.mean() + 0.06) < 0.005  # at the fingers
    push = act(agent, spec, pre.after, block_cell, block_cell.support_arm, 0.0)
    assert push.primitive is Primitive.PUSH and push.after.flag == 0 and push.ends_sequence
    ((pos, _),) = block_cell.object_poses()
    assert pos[1] > 0.05  # pushed along +y


def _support_trainer(cell, task, main, support, steps, **kw):
    config = RunConfig(task=task.name, support_steps=steps, train_start=1000, **kw)
    return SupportTrainer(config, task, cell, main, support)


def test_value_reward_and_bonus_on_the_stored_transitions(block_cell, workspace):
    task = get_task("block-pick")

    # V^M: 0.9 when the block lies at x < 0.45 (where the policy will place it), else 0.1
    def v(hm):
        rows, cols = np.nonzero(hm > 0.01)
        if not len(rows):
            return 0.0
        return 0.9 if workspace.pixel_to_world(rows.mean(), cols.mean())[0] < 0.45 else 0.1

    main = Scripted([(_pixel(workspace, 0.4, 0.0), 0)], v)
    support = Scripted([(_pixel(workspace, 0.5, 0.0), 0), (_pixel(workspace, 0.4, 0.0), 8)])
    trainer = _support_trainer(block_cell, task, main, support, 2)
    records = []
    trainer.episode(records.append)
    assert [r.primitive for r in records] == ["pick", "place"]
    stored = trainer.learner.replay.sample(64, np.random.default_rng(0))
    rewards = sorted(set(np.round(stored.rewards, 6)))
    # eq. 1-3 with V^M kept through the held state (the main policy cannot pick there): the
    # Pick that held the block earns its bonus, not the empty scene's drop from 0.1 to 0,
    # and the Place earns what the episode changed, 0.9 - 0.1
    assert rewards == pytest.approx(sorted([0.05, 0.9 - 0.1]))
    assert set(stored.dones) == {0.0, 1.0}
    assert support.seen_flags == [0, 1]


def test_failed_pre_primitive_is_retried_within_the_episode(block_cell, workspace, monkeypatch):
    task = get_task("block-push")
    arm = block_cell.support_arm
    original = arm.pre_push
    calls = []

    def flaky(pose):  # the first pre-push faults (as a protective stop would)
        calls.append(pose)
        if len(calls) == 1:
            return PrimitiveResult(Primitive.PRE_PUSH, completed=False, fault="stopped")
        return original(pose)

    monkeypatch.setattr(arm, "pre_push", flaky)
    support = Scripted(
        [(_pixel(workspace, 0.5, -0.06), 0)] * 2 + [(_pixel(workspace, 0.5, 0.05), 0)]
    )
    trainer = _support_trainer(block_cell, task, Scripted(values=lambda hm: 0.0), support, 3)
    records = []
    trainer.episode(records.append)  # three supporting steps are the whole budget
    assert [r.primitive for r in records] == ["pre-push", "pre-push", "push"]
    assert {r.episode for r in records} == {trainer.s.episode}
    assert support.seen_flags == [0, 0, 1]


def test_hand_over_main_when_confident_support_when_not(block_cell, workspace):
    task = get_task("block-pick")
    confident = Scripted([(_pixel(workspace, 0.5, 0.0), 0)], lambda hm: 0.8)
    support = Scripted([])
    trainer = _support_trainer(block_cell, task, confident, support, 5)
    trainer.episode()
    assert support.seen_flags == [] and confident.seen_flags == [0]  # main picked at once
    block_cell.set_object_pose(0, PlanarPose(0.5, 0.0, 0.0))
    unsure = Scripted([(_pixel(workspace, 0.5, 0.0), 0)], lambda hm: 0.2)
    a, b = _pixel(workspace, 0.5, 0.0), _pixel(workspace, 0.45, 0.0)
    support = Scripted([(a, 0), (b, 0), (b, 0), (a, 0)])  # pick, place there, and back
    trainer = _support_trainer(block_cell, task, unsure, support, 50, max_support_episodes=2)
    trainer.episode()
    assert support.seen_flags == [0, 1, 0, 1]  # two supporting episodes (the cap)...
    assert unsure.seen_flags == [0]  # ...then the main policy acts regardless
    # without a cap of its own the run takes the task's
    assert (
        _support_trainer(block_cell, task, unsure, support, 5).selector().max_support_episodes
        == task.max_support_episodes
        == 3
    )
    capped = replace(task, max_support_episodes=1)
    assert (
        _support_trainer(block_cell, capped, unsure, support, 5).selector().max_support_episodes
        == 1
    )


@pytest.mark.slow
def test_a_supporting_stage_restores_from_its_run_directory(workspace, tmp_path):
    from app.domains.backends import make_cell
    from app.domains.tasks import agent_config, support_agent_config
    from app.storage.runs import RunDir
    from learning.agent import ASRAgent

    task = get_task("block-push")
    config = RunConfig(
        task=task.name,
        stages=("support",),
        support_steps=6,
        train_start=3,
        support_agent=support_agent_config(task.support),
        seed=3,
    )
    run = RunDir.create(tmp_path / "run", config)
    main = ASRAgent(agent_config(task.main), seed=3)

    def trainer():
        cell = make_cell("sim", workspace, task, 3)
        return SupportTrainer(config, task, cell, main, ASRAgent(config.support_agent, seed=4), run)

    first = trainer()
    assert first.selector().sigma == task.sigma
    while first.step_count < 4:  # then the process "dies": no close, no final checkpoint
        first.episode()
        first.set_sigma(0.8)  # the operator moved the console's slider
    first.learner.wait()
    stored, count = first.replay._items[:], first.step_count
    first.cell.close()
    second = trainer()
    assert second.restore() == []
    assert second.step_count == count and second.replay._items == stored
    assert second.s.episode == first.s.episode
    assert second.selector().sigma == 0.8  # the live change survives the resume
    with pytest.raises(ValueError, match="sigma must lie in"):
        second.set_sigma(1.0)
    assert second.support.updates == 2 * max(0, count - config.train_start + 1)  # caught up
    second.train()
    second.cell.close()
    assert second.step_count == 6 and len(second.replay) == 6


def test_an_evaluation_episode_is_decided_by_the_main_policy_s_one_pick(workspace):
    """Targeted-Pick: a first pick that misses (or takes a distractor) fails the episode;
    the supporting episodes come first while V^M < sigma, at most three."""
    import math

    from app.training.declutter import run_episode
    from learning.selector import ThresholdSelector

    task = get_task("targeted-pick")
    cell = make_cell("sim", workspace, task, 2, {"placement": "reachable"})
    try:
        (x, y, _), yaw = cell.object_poses()[0]  # the red target, free of the distractors
        on_target = (_pixel(workspace, x, y), round((yaw % math.pi) / (math.pi / 16)) % 16)
        empty = (_pixel(workspace, 0.5 - 0.17, -0.17), 0)  # a corner of the bin
        rng = np.random.default_rng(0)
        selector = ThresholdSelector(task.sigma)
        miss = Scripted([empty, on_target], lambda hm: 0.9)
        assert _outcome(run_episode(task, cell, miss, None, selector, 13, rng)) == (False, 1, 0)
        assert len(miss.actions) == 1  # no second pick
        hit = Scripted([on_target], lambda hm: 0.9)
        assert _outcome(run_episode(task, cell, hit, None, selector, 13, rng)) == (True, 1, 0)
        assert not cell.gripper.object_detected()  # what was picked is put down again
        unsure = Scripted([empty], lambda hm: 0.1)
        pushes = Scripted([(_pixel(workspace, 0.5 + 0.17, 0.17), 0)] * 6)  # pre-push -> push
        assert _outcome(run_episode(task, cell, unsure, pushes, selector, 13, rng)) == (False, 7, 6)
        assert pushes.seen_flags == [0, 1] * 3 and unsure.seen_flags == [0]
    finally:
        cell.close()


def test_the_pre_push_mask_keeps_the_fingers_off_the_object(block_cell, workspace):
    """Pre-pushes at the allowed pixels nearest the block reach the table beside it; inside
    the fingers' clearance they land on the block's edge."""
    from app.domains.tasks import support_agent_config
    from learning.agent import ASRAgent

    task = get_task("block-push")
    agent = ASRAgent(support_agent_config(task.support))
    hm = block_cell.heightmap()
    mask = agent.masks.action_mask(hm, 0)
    cols = np.nonzero(hm.max(axis=0) > 0.01)[0]  # the block spans these columns (along y)
    row = workspace.world_to_pixel(0.5, 0.0)[0]
    for col, inward in ((cols.min() - 5, 1), (cols.max() + 5, -1)):
        assert mask[row, col] and not mask[row, col + inward]
        for c, lands_on_block in ((col, False), (col + 3 * inward, True)):
            x, y = workspace.pixel_to_world(row, c)
            result = block_cell.support_arm.pre_push(Pose(x, y, 0.01, 0.0))
            assert result.contact is lands_on_block, (c, result)
            block_cell.support_arm.home()
    for col, on_wall in ((1, True), (5, False)):  # the bin wall stands past the border
        x, y = workspace.pixel_to_world(row, col)
        assert block_cell.support_arm.pre_push(Pose(x, y, 0.01, 0.0)).contact is on_wall
        block_cell.support_arm.home()


def test_evaluation_hands_over_at_the_sigma_it_is_given(block_cell, workspace):
    """A main policy at V^M 0.8 acts at once under Block-Pick's sigma (0.5); with sigma 0.9
    (a calibrated one) the supporting policy runs its three episodes first."""
    from app.training.declutter import evaluate

    class OnTheBlock(Scripted):  # picks the block where it lies and puts it back there
        def act(self, heightmap, flag, epsilon, avoid=None):
            rows, cols = np.nonzero(heightmap > 0.01)
            if len(rows):  # while it is held the heightmap is empty: the last pixel again
                self.pixel = (int(rows.mean()), int(cols.mean()))
            self.actions = [(self.pixel, 0)]
            return super().act(heightmap, flag, epsilon, avoid)

    task = get_task("block-pick")
    main, support = OnTheBlock([], lambda hm: 0.8), OnTheBlock([])
    assert evaluate(task, block_cell, main, support, 1).support_actions == 0
    assert support.seen_flags == [] and main.seen_flags == [0]
    main, support = OnTheBlock([], lambda hm: 0.8), OnTheBlock([])
    result = evaluate(task, block_cell, main, support, 1, sigma=0.9)
    assert result.support_actions == 6 and support.seen_flags == [0, 1] * 3


class Preferring(Scripted):
    """A supporting policy with fixed favourite pre-push spots (the first one it may take)
    and one push endpoint: what a greedy policy does on a scene it has seen before."""

    def __init__(self, spots, push_to):
        super().__init__()
        self.spots, self.push_to, self.tried = spots, push_to, []

    def act(self, heightmap, flag, epsilon, avoid=None):
        if flag == 0:
            pixel = next(p for p in self.spots if avoid is None or not avoid[p])
            self.tried.append(pixel)
        else:
            pixel = self.push_to
        self.actions = [(pixel, 0)]
        return super().act(heightmap, flag, epsilon, avoid)


def test_a_push_that_moved_nothing_is_not_repeated_from_the_same_spot(block_cell, workspace):
    """On the block lying at the centre (no fresh scene: run_episode, not evaluate)."""
    task = get_task("block-push")
    far = [_pixel(workspace, x, 0.15) for x in (0.40, 0.45, 0.50)]  # 5 cm apart, 15 cm off
    support = Preferring(far, _pixel(workspace, 0.45, 0.18))  # pushes away from the block
    main = Scripted([(_pixel(workspace, 0.5, 0.0), 0)], lambda hm: 0.0)
    run_episode(
        task, block_cell, main, support, ThresholdSelector(0.5), 13, np.random.default_rng(0)
    )
    assert support.tried == far  # each missed push rules its spot out for the next episode


def test_a_push_that_moved_the_block_may_start_from_the_same_spot_again(block_cell, workspace):
    task = get_task("block-push")
    beside, other = _pixel(workspace, 0.5, -0.06), _pixel(workspace, 0.40, 0.15)
    support = Preferring([beside, other], _pixel(workspace, 0.5, 0.02))
    main = Scripted([(_pixel(workspace, 0.5, 0.0), 0)], lambda hm: 0.0)
    run_episode(
        task, block_cell, main, support, ThresholdSelector(0.5), 13, np.random.default_rng(0)
    )
    # the first push moves the block past the push's end (another scene: the spot is allowed
    # again); the second, from there, no longer reaches it (the same scene: ruled out)
    assert support.tried == [beside, beside, other]


def test_a_push_may_only_end_on_a_line_from_the_fingers_through_an_object(block_cell, workspace):
    class Recording(Scripted):
        config = AgentConfig(masks=MaskConfig(push_through_objects=True))

        def __init__(self, actions):
            super().__init__(actions)
            self.avoids = []

        def act(self, heightmap, flag, epsilon, avoid=None):
            self.avoids.append(avoid)
            return super().act(heightmap, flag, epsilon, avoid)

    spec = get_task("block-push").support
    agent = Recording([(_pixel(workspace, 0.5, -0.06), 0), (_pixel(workspace, 0.5, 0.05), 0)])
    arm = block_cell.support_arm
    pre = act(agent, spec, observe(block_cell), block_cell, arm, 0.0)
    push = act(agent, spec, pre.after, block_cell, arm, 0.0)
    assert push.primitive is Primitive.PUSH and agent.avoids[0] is None  # the pre-push is free
    allowed = ~agent.avoids[1]
    assert allowed[_pixel(workspace, 0.5, 0.05)] and allowed[_pixel(workspace, 0.52, 0.15)]
    assert not allowed[_pixel(workspace, 0.5, -0.12)]  # behind the fingers
    assert not allowed[_pixel(workspace, 0.62, -0.06)]  # beside the block: the line misses it
    assert not allowed[_pixel(workspace, 0.5, -0.02)]  # short of the block: it moves nothing
    objects = pre.before.scene > MaskConfig().min_height_m
    assert np.array_equal(allowed, through_objects(objects, _pixel(workspace, 0.5, -0.06)))


@pytest.mark.parametrize("epsilon", [0.0, 1.0])
def test_the_supporting_policy_s_pushes_end_past_the_block_greedy_or_exploring(
    block_cell, workspace, epsilon
):
    from app.domains.tasks import (
        BLOCK_PRE_PUSH_NEAR_PX,
        BLOCK_PUSH_MAX_PX,
        PUSH_INSIDE_PX,
        support_agent_config,
    )
    from learning.agent import ASRAgent
    from learning.masks.push_lines import object_centres

    task = get_task("block-push")
    agent = ASRAgent(support_agent_config(task.support), seed=1)
    arm = block_cell.support_arm
    pre = act(agent, task.support, observe(block_cell), block_cell, arm, epsilon)
    assert pre.primitive is Primitive.PRE_PUSH and pre.after.flag == 1
    fingers = workspace.world_to_pixel(pre.pose.x_m, pre.pose.y_m)
    objects = pre.after.scene > agent.config.masks.min_height_m
    gap = np.abs(np.argwhere(objects) - np.array(fingers)).max(axis=1).min()
    assert gap <= BLOCK_PRE_PUSH_NEAR_PX  # beside the block (Chebyshev pixels)
    (x, y, _), _ = block_cell.object_poses()[0]
    centre = object_centres(objects)
    assert np.abs(np.argwhere(centre) - workspace.world_to_pixel(x, y)).max() <= 1  # the sim's
    push = act(agent, task.support, pre.after, block_cell, arm, epsilon)
    assert push.primitive is Primitive.PUSH and push.decision.explored == bool(epsilon)
    ends = through_objects(
        objects, fingers, inside_px=PUSH_INSIDE_PX, max_px=BLOCK_PUSH_MAX_PX, cores=centre
    )
    assert ends[push.decision.pixel]  # through the block's centre, not by one of its ends


def test_only_block_push_limits_its_pushes_targeted_pick_s_separate_a_pile():
    from app.domains.tasks import BLOCK_PRE_PUSH_NEAR_PX, BLOCK_PUSH_MAX_PX, support_agent_config

    block = support_agent_config(get_task("block-push").support).masks
    pile = support_agent_config(get_task("targeted-pick").support).masks
    assert (block.near_objects_px, block.push_max_px) == (BLOCK_PRE_PUSH_NEAR_PX, BLOCK_PUSH_MAX_PX)
    assert (pile.near_objects_px, pile.push_max_px) == (MaskConfig().near_objects_px, 0)
    assert block.push_through_objects and pile.push_through_objects
    assert block.push_through_centres and not pile.push_through_centres


def test_object_centres_are_one_pixel_per_blob_and_ignore_specks():
    from learning.masks.push_lines import object_centres

    objects = np.zeros((128, 128), bool)
    objects[60:71, 40:72] = True  # a block, centre (65, 56)
    objects[10:21, 100:111] = True  # another, centre (15, 105)
    objects[120:122, 5:7] = True  # 4 px: a speck on the heightmap
    assert sorted(map(tuple, np.argwhere(object_centres(objects)))) == [(15, 105), (65, 56)]
    assert not object_centres(np.zeros((128, 128), bool)).any()


def test_a_missed_pre_drag_ends_its_transition_and_a_sealed_one_does_not(workspace):
    """Drag-Pick: a Pre-Drag over the bare table touches nothing (flag 0) and is retried; its
    transition is stored as an end, paid nothing, so that spot is not worth 0.9 of the retry
    (the same scene). The Pre-Drag that seals on a corner block bootstraps from its Drag."""
    task = get_task("drag-pick")
    cell = make_cell("sim", workspace, task, 0)
    try:
        corner = workspace.size_m / 2 - 0.0225  # a corner block's centre, from the bin's
        block = _pixel(workspace, workspace.center_x_m + corner, workspace.center_y_m + corner)
        bare = _pixel(workspace, workspace.center_x_m + 0.17, workspace.center_y_m)
        out = _pixel(workspace, workspace.center_x_m + 0.05, workspace.center_y_m + 0.05)
        main = Scripted([(out, 0)], lambda hm: 0.0)  # V^M under sigma: the support acts
        support = Scripted([(bare, 0), (block, 0), (out, 0)])
        trainer = _support_trainer(cell, task, main, support, 3)
        records = []
        trainer.episode(records.append)
        assert [(r.primitive, r.success) for r in records[:3]] == [
            ("pre-drag", False),
            ("pre-drag", True),
            ("drag", False),
        ]
        trainer.learner.wait()
        items = trainer.learner.replay._items[:3]
        assert [(t.next_flag, t.done) for t in items] == [(0, True), (1, False), (0, True)]
        assert items[0].reward == 0.0
    finally:
        cell.close()
