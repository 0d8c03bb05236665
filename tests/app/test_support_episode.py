"""Training and evaluation run one supporting-episode routine: the same stop rule in both."""

import pytest

from app.domains.backends import make_cell
from app.domains.tasks import get_task
from app.storage.runs import RunConfig
from app.training.acting import primitive_code
from app.training.declutter import evaluate
from app.training.supervisor import SupportTrainer
from robot.types import Primitive, PrimitiveResult
from sim_backend.scenes import PlanarPose
from tests.app.test_two_policies import Scripted


@pytest.fixture
def failing_pre_pushes(workspace, monkeypatch):
    """Block-Push's cell whose every pre-push faults (a protective stop each time)."""
    cell = make_cell("sim", workspace, get_task("block-push"), 0)
    cell.set_object_pose(0, PlanarPose(0.5, 0.0, 0.0))
    tries = []

    def stopped(pose):
        tries.append(pose)
        return PrimitiveResult(Primitive.PRE_PUSH, completed=False, fault="stopped")

    monkeypatch.setattr(cell.support_arm, "pre_push", stopped)
    yield cell, tries
    cell.close()


def _unsure_main(workspace):
    """Never confident (V^M 0.1 < sigma 0.5): the supporting policy runs every episode it may."""
    return Scripted([(workspace.world_to_pixel(0.5, 0.0), 0)] * 50, lambda hm: 0.1)


def _pushes(workspace, n):
    return Scripted([(workspace.world_to_pixel(0.5, -0.06), 0)] * n)


@pytest.mark.parametrize("max_pre_attempts", [1, 2])
def test_training_and_evaluation_stop_a_supporting_episode_after_max_pre_attempts(
    failing_pre_pushes, workspace, max_pre_attempts
):
    cell, tries = failing_pre_pushes
    task = get_task("block-push")  # 3 supporting episodes at most, then the main pick
    episodes = task.max_support_episodes

    config = RunConfig(
        task=task.name, support_steps=100, train_start=1000, max_pre_attempts=max_pre_attempts
    )
    support = _pushes(workspace, 50)
    trainer = SupportTrainer(config, task, cell, _unsure_main(workspace), support)
    events = []
    trainer.episode(events.append)
    supporting = [e for e in events if e.policy == "support"]
    assert len(supporting) == len(tries) == episodes * max_pre_attempts
    stored = trainer.learner.replay.items()
    dones = [t.done for t in stored]
    # every try held nothing: a missed pre-primitive ends its transition
    # (app.training.acting.Step.missed)
    assert dones == [True] * (episodes * max_pre_attempts)
    assert {t.primitive for t in stored} == {primitive_code(Primitive.PRE_PUSH)}
    assert events[-1].policy == "main"

    tries.clear()
    support = _pushes(workspace, 50)
    result = evaluate(
        task, cell, _unsure_main(workspace), support, episodes=1, max_pre_attempts=max_pre_attempts
    )
    assert result.support_actions == len(tries) == episodes * max_pre_attempts
    assert support.seen_flags == [0] * len(tries)  # never a push: no pre-push held
