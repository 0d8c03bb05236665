"""Frozen policies inside a Session: production picking reports picks per hour and refills
the bin through the operator; evaluation in a session is the same evaluation as without."""

import math

import numpy as np
import pytest

from app.domains.backends import make_cell
from app.domains.tasks import get_task
from app.events import EventBus, SessionEvent, StepEvent
from app.session.policy_stages import EvalStage, ProductionStage
from app.session.runner import Session, SessionOptions
from app.training.declutter import evaluate
from tests.app.test_two_policies import Scripted


class OnTheBlock(Scripted):
    """Picks the block at its centroid, across its long axis (a main policy that learnt)."""

    def act(self, heightmap, flag, epsilon, avoid=None):
        rows, cols = np.nonzero(heightmap > 0.01)
        if not len(rows):
            self.actions = [((64, 64), 0)]
            return super().act(heightmap, flag, epsilon, avoid)
        r0, c0 = rows.mean(), cols.mean()
        cov = np.cov(np.stack([rows - r0, cols - c0]))
        yaw = 0.5 * math.atan2(2 * cov[0, 1], cov[0, 0] - cov[1, 1])  # the long axis
        self.actions = [((int(round(r0)), int(round(c0))), int(round(yaw / (math.pi / 16))) % 16)]
        return super().act(heightmap, flag, epsilon, avoid)


def _session(cell, stages):
    bus, seen = EventBus(), []
    bus.subscribe(seen.append, "seen")
    return Session(cell, stages, bus, SessionOptions(operator="auto")), bus, seen


def test_production_delivers_each_pick_and_asks_for_a_refill(workspace):
    task = get_task("block-pick")
    cell = make_cell("sim", workspace, task, 3, {"placement": "reachable"})
    prompts = []
    try:
        stage = ProductionStage(
            max_episodes=4,
            task=task,
            cell=cell,
            main=OnTheBlock([], lambda hm: 0.9),
            support=OnTheBlock([]),
            sigma=0.5,
            max_support_episodes=3,
            max_pre_attempts=3,
            seed=0,
        )
        session, bus, seen = _session(cell, [stage])
        stage.report = lambda text: bus.publish(SessionEvent("info", text, stage.step_count))
        original = cell.request_scene
        cell.request_scene = lambda instruction: (
            prompts.append(instruction),
            original(instruction),
        )
        session.run()
        bus.close()
        summary = stage.summary()
        assert summary["attempts"] == 4 and summary["picks"] == 4
        assert summary["picks_per_hour"] > 0 and summary["support_actions_per_pick"] == 0
        # the first scene, then a refill after each delivered pick (not after the last)
        assert len(prompts) == 4 and "refill the bin" in prompts[1]
        infos = [e.text for e in seen if isinstance(e, SessionEvent) and e.kind == "info"]
        assert infos[-1].startswith("picks 4/4 attempts") and "picks/h" in infos[-1]
        # four picks and four deliveries to the tray at the UR5e's default speeds
        assert summary["picks_per_robot_hour"] == pytest.approx(3600 / (2 * 6.60238), rel=1e-3)
        assert "picks per robot-hour (est.)" in infos[-1]
        steps = [e for e in seen if isinstance(e, StepEvent)]
        assert [e.stage for e in steps] == ["run"] * 4 and all(e.success for e in steps)
    finally:
        cell.close()


def test_production_counts_the_scenes_it_gave_up_on(workspace):
    """A main policy that always misses: the second failure in a row hands the scene back to
    the operator (one given up; the run ends after the fourth attempt), scene success 0."""
    task = get_task("block-pick")
    cell = make_cell("sim", workspace, task, 3, {"placement": "reachable"})
    try:
        stage = ProductionStage(
            max_failed_picks=2,
            max_episodes=4,
            task=task,
            cell=cell,
            main=Scripted([((2, 2), 0)] * 4, lambda hm: 0.9),  # a corner with nothing there
            support=Scripted([]),
            sigma=0.5,
            max_support_episodes=3,
            max_pre_attempts=3,
            seed=0,
        )
        session, bus, _ = _session(cell, [stage])
        session.run()
        bus.close()
    finally:
        cell.close()
    summary = stage.summary()
    assert summary["attempts"] == 4 and summary["picks"] == 0
    assert summary["scenes_given_up"] == 1 and summary["scene_success"] == 0.0


def test_a_delivered_object_leaves_the_camera_box(workspace):
    task = get_task("block-pick")
    cell = make_cell("sim", workspace, task, 3, {"placement": "reachable"})
    try:
        stage = ProductionStage(
            max_episodes=1,
            task=task,
            cell=cell,
            main=OnTheBlock([], lambda hm: 0.9),
            support=None,
            sigma=0.5,
            max_support_episodes=3,
            max_pre_attempts=3,
            seed=0,
        )
        session, bus, _ = _session(cell, [stage])
        session.run()
        bus.close()
        assert stage.picks == 1
        assert not (cell.heightmap() > 0.01).any()  # the bin is empty: the block was delivered
        assert not cell.gripper.object_detected()
    finally:
        cell.close()


def test_evaluation_in_a_session_is_the_plain_evaluation(workspace):
    task = get_task("block-push")
    values = lambda hm: 0.9 if (hm > 0.01).any() else 0.0  # noqa: E731
    plain_cell = make_cell("sim", workspace, task, 7)
    try:
        plain = evaluate(task, plain_cell, OnTheBlock([], values), None, 6, seed=7)
    finally:
        plain_cell.close()
    cell = make_cell("sim", workspace, task, 7)
    try:
        stage = EvalStage(
            "M-Equi",
            6,
            task=task,
            cell=cell,
            main=OnTheBlock([], values),
            support=None,
            sigma=task.sigma,
            max_support_episodes=3,
            max_pre_attempts=3,
            seed=7,
        )
        session, bus, seen = _session(cell, [stage])
        session.run()
        bus.close()
    finally:
        cell.close()
    assert stage.result.successes == plain.successes and stage.result.episodes == 6
    assert 0 < plain.successes < 6  # half the blocks lie out of the main arm's reach
    assert sum(isinstance(e, StepEvent) for e in seen) == 6
