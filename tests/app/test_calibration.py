import numpy as np
import pytest

from app.cli import main
from app.training.calibration import propose_sigma


def test_sigma_separates_successes_from_failures():
    rng = np.random.default_rng(0)
    ok = np.r_[np.ones(60, bool), np.zeros(40, bool)]
    values = np.where(ok, rng.uniform(0.62, 1.0, 100), rng.uniform(0.0, 0.48, 100))
    p = propose_sigma(values, ok)
    assert 0.48 <= p.sigma <= 0.62
    assert p.true_positive_rate == 1.0 and p.false_positive_rate == 0.0
    assert p.grid_sigma in (0.5, 0.6)


def test_a_proposal_stays_inside_0_1_where_v_m_does_not():
    """Q1 regresses onto 0/1 rewards, so V^M of a confident policy can exceed 1."""
    ok = np.r_[np.ones(5, bool), np.zeros(5, bool)]
    p = propose_sigma(np.r_[np.linspace(1.05, 1.2, 5), np.linspace(0.98, 1.02, 5)], ok)
    assert p.sigma == 0.95 and p.true_positive_rate == 1.0 and p.false_positive_rate == 1.0


def test_no_sigma_is_proposed_when_v_m_does_not_separate_the_picks():
    from app.training.calibration import NotSeparating

    rng = np.random.default_rng(1)
    ok = rng.random(200) < 0.5
    values = rng.uniform(0.0, 0.1, 200)  # the same spread for good and bad picks
    with pytest.raises(NotSeparating, match="does not separate successful from failed picks"):
        propose_sigma(values, ok)


def test_sigma_needs_both_outcomes():
    with pytest.raises(ValueError, match="both"):
        propose_sigma(np.array([0.5, 0.6]), np.array([True, True]))


def test_rollout_values_on_the_sim(workspace):
    from app.domains.backends import make_cell
    from app.domains.tasks import agent_config, get_task
    from app.training.calibration import rollout_values
    from learning.agent import ASRAgent

    task = get_task("block-pick")
    cell = make_cell("sim", workspace, task, 0)
    values, successes = rollout_values(task, cell, ASRAgent(agent_config(task.main)), 5)
    cell.close()
    assert values.shape == (5,) and np.isfinite(values).all() and successes.dtype == bool


def test_calibrate_sigma_cli_prints_and_plots(tmp_path, capsys, monkeypatch):
    import app.training.calibration

    run = tmp_path / "r"
    assert (
        main(["train", "block-pick", "--stage", "main", "--steps", "2", "--run-dir", str(run)]) == 0
    )
    capsys.readouterr()
    values = np.r_[np.linspace(0.6, 0.9, 8), np.linspace(0.05, 0.4, 6)]
    monkeypatch.setattr(
        app.training.calibration, "rollout_values", lambda *a, **k: (values, values > 0.5)
    )
    assert main(["calibrate-sigma", str(run), "--episodes", "14"]) == 0
    text = capsys.readouterr().out
    assert "proposed sigma 0.500" in text and (run / "plots" / "sigma.png").is_file()
    assert f"--main-from {run} --sigma 0.50" in text.replace("\n", "")
    monkeypatch.setattr(
        app.training.calibration, "rollout_values", lambda *a, **k: (values, values > -1)
    )
    assert main(["calibrate-sigma", str(run)]) == 1
    assert "cannot calibrate sigma" in capsys.readouterr().err


@pytest.mark.slow
def test_a_bin_clearing_rollout_picks_on_in_each_bin_until_it_is_empty(workspace):
    """Drag-Pick: the picks go on in one bin (each one off the spots already tried), so
    the rollout reaches the states late in a bin; a new scene only once a bin is done."""
    from app.domains.backends import make_cell
    from app.domains.tasks import agent_config, get_task
    from app.training.calibration import rollout_values
    from learning.agent import ASRAgent

    task = get_task("drag-pick")
    cell = make_cell("sim", workspace, task, 0)
    scenes = []
    build = cell.request_scene
    cell.request_scene = lambda text: (scenes.append(text), build(text))
    try:
        values, successes = rollout_values(task, cell, ASRAgent(agent_config(task.main)), 40)
    finally:
        cell.close()
    assert len(values) == len(successes) == 40
    assert len(scenes) == 2  # 30 primitives in the first bin (its cap), 10 in the second


def test_calibrate_sigma_from_training_reads_stage_1_s_picks_without_rolling_out(
    tmp_path, capsys, monkeypatch
):
    """The hand-over's evidence: the run's own judged greedy picks, no scene rolled out."""
    import app.training.calibration
    from tests.app.test_evidence import _write_metrics

    run = tmp_path / "r"
    assert (
        main(["train", "block-pick", "--stage", "main", "--steps", "2", "--run-dir", str(run)]) == 0
    )
    capsys.readouterr()
    values = np.r_[np.linspace(0.25, 0.35, 60), np.linspace(0.0, 0.1, 40)]
    _write_metrics(run / "metrics.csv", list(zip(values > 0.2, values, strict=True)))

    def no_rollout(*a, **k):
        raise AssertionError("--from-training rolls nothing out")

    monkeypatch.setattr(app.training.calibration, "rollout_values", no_rollout)
    assert main(["calibrate-sigma", str(run), "--from-training"]) == 0
    text = capsys.readouterr().out.replace("\n", " ")
    assert "this run's" in text and "last 100 greedy picks" in text
    assert "proposed sigma 0.175" in text
