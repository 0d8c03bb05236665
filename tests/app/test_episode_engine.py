"""One episode engine (app.training.episode) serves stage-2 training, evaluation, production and
VPG-Equi: on the same scripted cell each caller runs the same supporting episode and main
pick through it, and does its own thing with them."""

import numpy as np
import pytest

import app.training.episode
from app.domains.tasks import get_task
from app.session.policy_stages import ProductionStage
from app.storage.runs import RunConfig
from app.training.acting import observe
from app.training.declutter import evaluate
from app.training.parallel import ParallelTrainer
from app.training.supervisor import SupportTrainer
from sim_backend.scenes import PlanarPose
from tests.app.test_two_policies import Scripted, block_cell  # noqa: F401 (a fixture)

TASK = get_task("block-pick")
PLAYED = [("support", "pick"), ("support", "place"), ("main", "pick")]


@pytest.fixture
def engine_calls(monkeypatch):
    """Every supporting episode any caller runs, as the engine starts it."""
    calls = []
    inner = app.training.episode.support_episode

    def spy(*args, **kw):
        calls.append(args[4].scene)  # the observation it starts from
        return inner(*args, **kw)

    monkeypatch.setattr(app.training.episode, "support_episode", spy)
    return calls


@pytest.fixture
def cell(block_cell):  # noqa: F811
    """The block out of the main arm's reach (outside the centre square), long axis along x."""
    block_cell.set_object_pose(0, PlanarPose(0.38, 0.0, 0.0))
    return block_cell


def _policies(workspace):
    """V^M is 0.1 with the block out of reach and 0.9 at the centre: the supporting policy
    picks it, places it at the centre, and the main policy picks it there."""

    def v(hm):
        rows, cols = np.nonzero(hm > 0.01)
        if not len(rows):
            return 0.0
        x, y = workspace.pixel_to_world(rows.mean(), cols.mean())
        return 0.9 if abs(x - 0.5) < 0.05 and abs(y) < 0.05 else 0.1

    main = Scripted([(workspace.world_to_pixel(0.5, 0.0), 0)], v)
    support = Scripted(
        [(workspace.world_to_pixel(0.38, 0.0), 0), (workspace.world_to_pixel(0.5, 0.0), 0)],
        lambda hm: 0.5,  # VPG's selector: above V^M before the place, below it after
    )
    return main, support


def _played(events):
    return [(e.policy, e.primitive) for e in events]


def test_training_stores_the_supporting_primitives_and_pays_the_main_pick(
    cell, workspace, engine_calls
):
    main, support = _policies(workspace)
    config = RunConfig(task=TASK.name, support_steps=50, train_start=1000)
    trainer = SupportTrainer(config, TASK, cell, main, support)
    events = []
    trainer.episode(events.append)
    assert _played(events) == PLAYED and len(engine_calls) == 1
    assert events[-1].success and trainer.step_count == 2  # the main pick is not a step
    stored = trainer.learner.replay.items()
    assert [t.done for t in stored] == [False, True]
    # the Pick that held the block earns Block-Pick's bonus, the Place what the episode changed
    assert [t.reward for t in stored] == pytest.approx([TASK.beta, 0.9 - 0.1])


def test_evaluation_counts_the_same_episode(cell, workspace, engine_calls):
    main, support = _policies(workspace)
    seen = []
    result = evaluate(
        TASK,
        cell,
        main,
        support,
        episodes=1,
        fresh_scene=lambda i: None,  # the scene as set up
        on_act=lambda policy, step, v: seen.append((policy, step.primitive.value)),
    )
    assert seen == PLAYED and len(engine_calls) == 1
    assert (result.successes, result.support_actions, result.actions) == (1, 2, 3)
    assert observe(cell).heightmap.max() == pytest.approx(0.035, abs=2e-3)  # put back


def test_production_delivers_what_the_same_episode_picked(cell, workspace, engine_calls):
    main, support = _policies(workspace)
    stage = ProductionStage(
        max_episodes=1,
        task=TASK,
        cell=cell,
        main=main,
        support=support,
        sigma=TASK.sigma,
        max_support_episodes=3,
        max_pre_attempts=3,
        seed=0,
    )
    stage.fresh_scene = lambda i: None  # the scene as set up
    events = []
    stage.train(events.append)
    assert _played(events) == PLAYED and len(engine_calls) == 1
    summary = stage.summary()
    assert (summary["picks"], summary["support_actions_per_pick"]) == (1, 2.0)
    assert observe(cell).heightmap.max() < 0.005  # delivered to the output tray


def test_vpg_equi_learns_from_the_same_episode_s_main_pick(cell, workspace, engine_calls):
    main, support = _policies(workspace)
    config = RunConfig(
        task=TASK.name,
        steps=5,
        support_steps=5,
        train_start=1000,
        support_reward="scene",
        epsilon_start=0.0,  # VPG's choice greedy: the scripted values decide it
        epsilon_end=0.0,
    )
    trainer = ParallelTrainer(config, TASK, cell, main, support)
    events = []
    trainer.episode(events.append)
    assert _played(events) == PLAYED and len(engine_calls) == 1
    assert events[-1].stage == "main" and events[-1].success  # a main-stage step, learnt from
    (pick,) = trainer.picker.replay.items()
    assert pick.reward == 1.0 and trainer.replay.added == 2 and trainer.primitives == 3


def test_an_empty_workspace_gets_no_supporting_primitive(cell, workspace, engine_calls):
    """The block knocked out of the camera's view: V^M is 0, below any sigma, yet there is
    nothing for the supporting policy to move; the main pick (a failure) and the reset
    follow, and the next episode starts from a scene again."""
    cell.set_object_pose(0, PlanarPose(1.5, 0.0, 0.0))
    main, support = _policies(workspace)
    config = RunConfig(task=TASK.name, support_steps=50, train_start=1000)
    trainer = SupportTrainer(config, TASK, cell, main, support)
    events = []
    trainer.episode(events.append)
    assert engine_calls == [] and _played(events) == [("main", "pick")]
    assert not events[0].success and trainer.step_count == 0
    assert observe(cell).scene.max() > 0.01  # the reset put a block back in view
