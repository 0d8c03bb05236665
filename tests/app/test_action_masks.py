"""`--action-masks paper`: the paper's action space without the hand-made rules, beside
today's engineered masks."""

import tomllib

import numpy as np
import pytest

from app.cli import main
from app.domains.tasks import (
    TASKS,
    agent_config,
    get_task,
    support_agent_config,
    with_masks,
)
from app.experiments.manifest import Manifest, expand
from learning.agent import ASRAgent
from robot.types import Primitive


def block_scene():
    hm = np.zeros((128, 128), np.float32)
    hm[50:62, 40:72] = 0.035
    return hm


def test_the_paper_masks_keep_only_the_flags_and_grasps_above_the_table():
    for name in TASKS:
        task = get_task(name)
        main_cfg, support = (
            agent_config(task.main, masks="paper"),
            support_agent_config(task.support, "paper"),
        )
        main_masks, masks = main_cfg.masks, support.masks
        assert main_masks.flag_masks == ("objects",) and main_masks.jaw_clearance_m == 0
        assert "near-objects" not in masks.flag_masks and not masks.push_through_objects
        # a grasp (the jaws' pick, the cup's Pre-Drag) on what stands above the table only
        grasps = [p in (Primitive.PICK, Primitive.PRE_DRAG) for p in task.support.primitives]
        assert [m == "objects" for m in masks.flag_masks] == grasps, name
        engineered = support_agent_config(task.support)
        assert masks.level_heights_m == engineered.masks.level_heights_m  # a height is an action
        assert support.net == engineered.net
    assert agent_config(get_task("targeted-pick").main).masks.jaw_clearance_m > 0


def test_a_paper_pre_push_may_start_on_the_block_an_engineered_one_may_not():
    task, hm = get_task("block-push"), block_scene()
    paper = ASRAgent(support_agent_config(task.support, "paper"))
    engineered = ASRAgent(support_agent_config(task.support))
    on_block = (55, 55)
    assert paper.masks.action_mask(hm, 0)[on_block] and paper.masks.action_mask(hm, 0).all()
    assert not engineered.masks.action_mask(hm, 0)[on_block]
    assert paper.masks.action_mask(hm, 1).all()  # a push may end anywhere
    frozen = ASRAgent(agent_config(get_task("targeted-pick").main)).frozen()
    relaxed = ASRAgent(
        with_masks(frozen.config, agent_config(get_task("targeted-pick").main, masks="paper"))
    ).frozen()
    assert relaxed.masks.clear_grasps(hm) is None and frozen.masks.clear_grasps(hm) is not None
    assert np.array_equal(relaxed.masks.action_mask(hm, 0), hm > 0.01)


def test_train_records_the_masks_and_a_sweep_keeps_their_runs_apart(tmp_path, capsys):
    run = tmp_path / "paper"
    argv = [
        "train",
        "block-push",
        "--no-gate",
        "--steps",
        "2",
        "--support-steps",
        "2",
        "--seed",
        "1",
    ]
    argv += ["--action-masks", "paper", "--run-dir", str(run), "--no-console", "--no-record"]
    assert main(argv) == 0, capsys.readouterr().err
    config = tomllib.loads((run / "config.toml").read_text())
    assert config["action_masks"] == "paper"
    assert config["support_agent"]["masks"]["flag_masks"] == ["all", "all"]
    assert config["support_agent"]["masks"]["push_through_objects"] is False
    assert main(["train", "block-push", "--no-gate", "--action-masks", "magic"]) == 1
    assert "unknown action masks 'magic'" in capsys.readouterr().err
    runs = expand(Manifest(tasks=("block-push",), methods=("m-s-equi",), action_masks="paper"))
    assert runs[-1].id == "runs/block-push/m-s-equi-paper-masks/s2"
    assert runs[0].id == "mains/block-push/m-equi-1500/s0"  # the main learns the same way


@pytest.mark.parametrize(
    "task, flags", [("drawer-pick", ["all", "all"]), ("drag-pick", ["objects", "all"])]
)
def test_the_new_domains_train_in_the_paper_s_action_space(tmp_path, capsys, task, flags):
    import csv

    run = tmp_path / task
    argv = [
        "train",
        task,
        "--no-gate",
        "--steps",
        "2",
        "--support-steps",
        "4",
        "--action-masks",
        "paper",
    ]
    assert main([*argv, "--run-dir", str(run), "--no-console", "--no-record"]) == 0
    config = tomllib.loads((run / "config.toml").read_text())
    assert config["support_agent"]["masks"]["flag_masks"] == flags
    with (run / "metrics.csv").open() as f:
        support = [r for r in csv.DictReader(f) if r["policy"] == "support"]
    assert {r["primitive"] for r in support} == set(get_task(task).support.primitives)
