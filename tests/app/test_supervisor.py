"""The supervisor loop end to end on the sim backend, the reset routine and reproducibility."""

import csv

import numpy as np
import pytest

from app.domains.backends import make_cell
from app.domains.resets import blob_grasp, reset_block
from app.domains.tasks import get_task
from app.storage.runs import RunConfig, RunDir
from app.training.supervisor import MainPolicyTrainer
from learning.agent import ASRAgent
from robot.placement import PlacementRegion
from sim_backend.scenes import PlanarPose

TASK = get_task("block-pick")


def _trainer(workspace, seed, steps, run=None):
    config = RunConfig(task=TASK.name, seed=seed, steps=steps, train_start=4, checkpoint_every=5)
    cell = make_cell("sim", workspace, TASK, seed)
    return MainPolicyTrainer(config, TASK, cell, ASRAgent(config.agent, seed=seed), run), config


@pytest.mark.slow
def test_short_training_session_end_to_end(workspace, tmp_path):
    config = RunConfig(task=TASK.name, seed=5, steps=12, train_start=4, checkpoint_every=5)
    run = RunDir.create(tmp_path / "run", config)
    trainer, _ = _trainer(workspace, 5, 12, run)
    records = []
    trainer.train(records.append)
    trainer.cell.close()
    assert [r.step for r in records] == list(range(1, 13))
    assert all(r.primitive == "pick" and r.reward in (0.0, 1.0) for r in records)
    assert all(r.reward == float(r.success) for r in records)
    assert "loss_q1" in records[-1].losses and np.isfinite(records[-1].losses["loss_q1"])
    assert len(trainer.replay) == 12
    with run.metrics_path.open() as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 12 and rows[-1]["step"] == "12"
    assert [p.name for p in run.checkpoint_files()] == [
        "main_0000005.pt",
        "main_0000010.pt",
        "main_0000012.pt",
    ]
    state, warnings = run.load_latest_checkpoint()
    assert state["step"] == 12 and not warnings


def test_same_seed_same_episodes(workspace):
    runs = []
    for _ in range(2):
        trainer, _ = _trainer(workspace, 11, 6)
        records = []
        trainer.train(records.append)
        runs.append(
            (
                [
                    (r.pixel, r.rotation_bin, r.reward, r.value, r.losses.get("loss_q1"))
                    for r in records
                ],
                trainer.cell.heightmap(),
            )
        )
        trainer.cell.close()
    assert runs[0][0] == runs[1][0]
    assert np.array_equal(runs[0][1], runs[1][1])
    other, _ = _trainer(workspace, 12, 0)
    assert not np.array_equal(other.cell.heightmap(), runs[0][1])
    other.cell.close()


def test_scenes_rebuilt_from_a_seed_are_identical(workspace):
    a, b = (make_cell("sim", workspace, TASK, 21) for _ in range(2))
    for _ in range(3):
        assert np.array_equal(a.heightmap(), b.heightmap())
        a.request_scene("next"), b.request_scene("next")
    a.close(), b.close()


def test_half_of_the_scenes_are_out_of_the_main_arms_reach(workspace):
    cell = make_cell("sim", workspace, TASK, 0)
    region = PlacementRegion()
    hard = 0
    for _ in range(200):
        cell.request_scene("next")
        ((pos, _),) = cell.object_poses()
        hard += not region.in_inner(workspace, pos[0], pos[1])
    cell.close()
    assert 0.4 < hard / 200 < 0.6


def test_reset_grasps_the_block_at_its_centroid_and_places_it_randomly(workspace):
    cell = make_cell("sim", workspace, TASK, 4)
    rng = np.random.default_rng(0)
    seen = []
    for yaw in (0.3, 1.2, 2.5):
        cell.set_object_pose(0, PlanarPose(0.55, -0.05, yaw))
        pose = blob_grasp(cell.heightmap(), cell)
        assert (pose.x_m, pose.y_m) == pytest.approx((0.55, -0.05), abs=0.004)
        assert (pose.yaw_rad - yaw + np.pi / 2) % np.pi - np.pi / 2 == pytest.approx(0, abs=0.05)
        outcome = reset_block(TASK, cell, rng, held_at_z_m=None)
        assert outcome.placed and outcome.regrasps == 1 and not outcome.scene_requested
        ((pos, _),) = cell.object_poses()
        assert pos[2] < 0.03 and not cell.gripper.object_detected()
        seen.append(pos[:2])
    assert len({(round(x, 3), round(y, 3)) for x, y in seen}) == 3
    cell.close()


def test_reset_asks_for_a_scene_when_the_bin_is_empty(workspace):
    cell = make_cell("sim", workspace, TASK, 4)
    cell.set_object_pose(0, PlanarPose(2.0, 2.0, 0.0))  # the block is gone from the bin
    outcome = reset_block(TASK, cell, np.random.default_rng(0), held_at_z_m=None)
    assert outcome.scene_requested and not outcome.placed
    assert cell.heightmap().max() > 0.03  # the automatic operator put a block back
    cell.close()


def test_reset_places_whatever_the_gripper_holds(workspace):
    cell = make_cell("sim", workspace, TASK, 4)
    cell.set_object_pose(0, PlanarPose(0.5, 0.0, 0.0))
    assert cell.support_arm.pick(blob_grasp(cell.heightmap(), cell)).object_detected
    # the pick's own report was lost (held_at_z_m None): the gripper's signal still counts
    outcome = reset_block(TASK, cell, np.random.default_rng(1), held_at_z_m=None)
    assert outcome.placed and outcome.regrasps == 0 and not cell.gripper.object_detected()
    assert cell.heightmap().max() > 0.03
    cell.close()


def _stand_on_end(cell, x_m, y_m):
    import pybullet as pb

    body = cell.objects[0]  # the 10 cm block on its end, 3.5 cm square on the table
    z = cell.workspace.table_z_m + 0.05 + 1e-3
    orn = pb.getQuaternionFromEuler((0, np.pi / 2, 0))
    pb.resetBasePositionAndOrientation(body, (x_m, y_m, z), orn, physicsClientId=cell.client)
    for _ in range(30):
        pb.stepSimulation(physicsClientId=cell.client)


def test_a_block_standing_on_its_end_is_the_operator_s_to_lay_down(workspace):
    from app.domains.resets import stands_on_end

    cell = make_cell("sim", workspace, TASK, 4)
    cell.set_object_pose(0, PlanarPose(0.5, 0.0, 0.7))
    assert not stands_on_end(cell.heightmap(), cell)  # lying: as high as it is wide
    _stand_on_end(cell, 0.5, 0.0)
    assert cell.heightmap().max() > 0.09 and stands_on_end(cell.heightmap(), cell)
    asked = []
    outcome = reset_block(TASK, cell, np.random.default_rng(0), None, request_scene=asked.append)
    # the top-down regrasp lifted it by its top and set it down standing again
    assert outcome.regrasps == 1 and outcome.scene_requested and not outcome.placed
    assert asked and "stands on its end" in asked[-1]
    # the sim's automatic operator lays it down: the reset is done with a lying block
    outcome = reset_block(TASK, cell, np.random.default_rng(0), None)
    assert outcome.scene_requested and not stands_on_end(cell.heightmap(), cell)
    assert cell.heightmap().max() < 0.045
    cell.close()


def test_a_checkpoint_s_plot_is_drawn_off_the_control_thread(workspace, tmp_path, monkeypatch):
    import threading

    from app.storage import plots

    drawn = []
    real = plots.write_stage_plot

    def recording(run_path, stage):
        drawn.append((threading.current_thread().name, stage))
        return real(run_path, stage)

    monkeypatch.setattr(plots, "write_stage_plot", recording)
    config = RunConfig(task=TASK.name, seed=5, steps=5, train_start=4, checkpoint_every=5)
    run = RunDir.create(tmp_path / "run", config)
    trainer, _ = _trainer(workspace, 5, 5, run)
    trainer.train()
    trainer.close()
    trainer.cell.close()
    plots.plot_writer().flush()
    assert drawn and all(name.startswith("plots") and stage == "main" for name, stage in drawn)
    assert (run.path / "plots" / "main.png").stat().st_size > 1000
