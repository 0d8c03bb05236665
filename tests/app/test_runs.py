import pytest
import torch

from app.storage.runs import RunConfig, RunDir, RunError, config_from_toml, config_to_toml
from learning.agent import AgentConfig
from learning.masks.action_masks import MaskConfig


def test_config_round_trips_through_toml():
    config = RunConfig(
        task="block-push",
        seed=7,
        steps=99,
        agent=AgentConfig(masks=MaskConfig(flag_masks=("near-objects", "all")), gamma=0.9),
    )
    assert config_from_toml(config_to_toml(config)) == config


def test_a_chosen_sigma_round_trips_and_one_outside_0_1_is_refused():
    config = RunConfig(task="targeted-pick", sigma=0.86)
    assert config_from_toml(config_to_toml(config)) == config
    assert config.selector_sigma(0.7) == 0.86 and RunConfig(task="t").selector_sigma(0.7) == 0.7
    for bad in ("1.2", "0.0", "nan"):
        with pytest.raises(RunError, match="malformed.*sigma must (lie in|be a number)"):
            config_from_toml(f'task = "targeted-pick"\nsigma = {bad}\n')


def test_the_cap_on_supporting_episodes_is_the_tasks_unless_the_run_sets_one():
    from app.domains.tasks import TASKS

    assert {t.name: t.max_support_episodes for t in TASKS.values()} == {
        "block-pick": 3,
        "block-push": 3,
        "targeted-pick": 12,
        "drag-pick": 3,
        "drawer-pick": 3,
    }
    assert RunConfig(task="targeted-pick").support_episode_cap(12) == 12
    config = RunConfig(task="targeted-pick", max_support_episodes=2)
    assert config.support_episode_cap(12) == 2
    assert config_from_toml(config_to_toml(config)) == config
    with pytest.raises(RunError, match="malformed.*max_support_episodes must be >= 0, got -1"):
        config_from_toml('task = "targeted-pick"\nmax_support_episodes = -1\n')


def test_a_support_agent_with_levels_round_trips_and_mismatched_levels_are_refused():
    from app.domains.tasks import get_task, support_agent_config

    config = RunConfig(
        task="targeted-pick", support_agent=support_agent_config(get_task("targeted-pick").support)
    )
    assert config_from_toml(config_to_toml(config)) == config
    text = config_to_toml(config).replace("levels = 2", "levels = 3")
    with pytest.raises(RunError, match="malformed.*net.levels is 3 but there are 2 level heights"):
        config_from_toml(text)


def test_unknown_config_key_is_named():
    with pytest.raises(RunError, match="malformed"):
        config_from_toml('task = "block-pick"\nstepz = 3\n')


def test_checkpoints_are_atomic_pruned_and_fall_back_past_a_corrupt_one(tmp_path):
    run = RunDir.create(tmp_path / "r", RunConfig(task="block-pick", keep_checkpoints=2))
    for step in (1, 2, 3):
        run.save_checkpoint(step, {"agent": {"w": torch.tensor([step])}})
    assert [p.name for p in run.checkpoint_files()] == ["main_0000002.pt", "main_0000003.pt"]
    assert not list(run.checkpoints.glob(".*tmp"))
    newest = run.checkpoint_files()[-1]
    newest.write_bytes(newest.read_bytes()[:40])  # truncated, as by a crash mid-copy
    state, warnings = run.load_latest_checkpoint()
    assert state["step"] == 2 and "main_0000003.pt is corrupt or truncated" in warnings[0]


def test_existing_run_dir_refused(tmp_path):
    RunDir.create(tmp_path / "r", RunConfig(task="block-pick"))
    with pytest.raises(RunError, match="already exists"):
        RunDir.create(tmp_path / "r", RunConfig(task="block-pick"))


@pytest.mark.parametrize(
    "edit,needle",
    [
        (("seed = 0", 'seed = "zero"'), "seed must be an integer (got 'zero')"),
        (("seed = 0", "sede = 0"), "sede: unknown key (did you mean seed?)"),
        (("lr = ", "lrr = "), "[agent] lrr: unknown key (did you mean [agent] lr?)"),
        (("steps = ", "steps = 1.5\nx_steps = "), "steps must be an integer (got 1.5)"),
    ],
)
def test_a_typo_or_wrong_type_in_config_toml_is_one_line(tmp_path, edit, needle):
    from app.storage.runs import config_to_toml

    text = config_to_toml(RunConfig(task="block-pick")).replace(*edit, 1)
    (tmp_path / "config.toml").write_text(text)
    with pytest.raises(RunError) as err:
        RunDir.open(tmp_path).config()
    assert needle in str(err.value) and "malformed" in str(err.value)
    assert "\n" not in str(err.value)


def test_a_6dof_main_s_z_and_tilt_losses_reach_metrics_csv_and_the_plots(tmp_path):
    """Q3-Q5's losses are written beside Q1's and Q2's; a top-down grasp leaves them empty."""
    import csv
    import math

    from app.events import StepEvent
    from app.storage.plots import write_stage_plot

    run = RunDir.create(tmp_path / "r", RunConfig(task="drag-pick"))
    common = dict(episode=0, stage="main", policy="main", primitive="pick", pixel=(64, 64))
    common |= dict(rotation_bin=3, reward=1.0, success=True, explored=False, epsilon=0.5)
    common |= dict(value=0.4, main_value=0.4, sigma=0.6, compute_ms=20.0, motion_ms=900.0)
    common |= dict(rolling_success=0.5, fault=None)
    losses = {f"loss_q{k}": 0.01 * k for k in range(1, 6)}
    for step in (1, 2):
        event = StepEvent(step=step, losses=losses, grasp_6dof=(0.03, 0.1, -0.2), **common)
        run.append_metrics(event.as_row())
    top_down = {"loss_q1": 0.5, "loss_q2": 0.2}
    run.append_metrics(StepEvent(step=3, losses=top_down, **common).as_row())
    with run.metrics_path.open() as f:
        rows = list(csv.DictReader(f))
    assert [float(rows[0][f"loss_q{k}"]) for k in range(1, 6)] == [0.01, 0.02, 0.03, 0.04, 0.05]
    assert rows[2]["loss_q3"] == rows[2]["loss_q5"] == "" and rows[2]["loss_q1"] == "0.5"
    assert not math.isnan(float(rows[1]["loss_q4"]))
    import matplotlib.image
    import numpy as np

    image = matplotlib.image.imread(write_stage_plot(run.path, "main"))[..., :3]
    q3_colour = np.array([0x17, 0xBE, 0xCF]) / 255  # loss Q3's line in the losses panel
    assert (np.abs(image - q3_colour).max(-1) < 0.1).sum() > 100


def test_a_run_from_before_the_masks_had_their_own_config_reads_the_same():
    """tests/data/config-046152e.toml: a Block-Pick run's config.toml as `train` wrote it at
    046152e, its mask settings among the agent's; it reads into [agent.masks] unchanged."""
    from pathlib import Path

    from app.domains.tasks import agent_config, get_task, support_agent_config

    old = Path(__file__).parents[1] / "data" / "config-046152e.toml"
    assert "mask_min_height_m" in old.read_text()
    config = config_from_toml(old.read_text(), str(old))
    task = get_task("block-pick")
    assert config.agent.masks == agent_config(task.main).masks
    assert config.support_agent.masks == support_agent_config(task.support).masks
    assert config_from_toml(config_to_toml(config)) == config
