"""Stages that end on evidence: the stopping rules on scripted outcomes, the gate, the best
supporting checkpoint, and both carried through a resume."""

import csv
import json

import numpy as np
import pytest

import app.training.supervisor as supervisor
from app.commands.common import load_agent
from app.domains.backends import make_cell
from app.domains.tasks import get_task
from app.storage.runs import CSV_FIELDS, RunConfig, RunDir
from app.training.evidence import (
    MAIN_RULE,
    SUPPORT_RULE,
    MainNotLearnt,
    Rule,
    Tracker,
    auc,
    check_main_learnt,
    main_evidence,
)
from app.training.supervisor import MainPolicyTrainer, SupportTrainer
from learning.agent import ASRAgent

TASK = get_task("block-pick")
RNG = np.random.default_rng(0)


def _feed(tracker, outcomes):
    for success, value in outcomes:
        tracker.add(success, value)
    return tracker.main_verdict()


def _learnt_picks(n, rate=0.5):
    """A policy that has learnt: half the scenes are out of reach, and V^M knows which."""
    out = []
    for _ in range(n):
        ok = bool(RNG.random() < rate)
        out.append((ok, (0.9 if ok else 0.1) + RNG.normal(0, 0.05)))
    return out


def test_auc_counts_a_success_valued_above_a_failure():
    assert auc(np.array([0.9, 0.8, 0.1]), np.array([True, True, False])) == 1.0
    assert auc(np.array([0.1, 0.9]), np.array([True, False])) == 0.0
    assert auc(np.array([0.5, 0.5]), np.array([True, False])) == 0.5
    assert auc(np.array([0.5]), np.array([True])) is None


def test_stage_1_stops_on_a_learnt_plateau_and_not_before_the_window():
    tracker = Tracker(MAIN_RULE)
    early = _feed(tracker, _learnt_picks(MAIN_RULE.window - 1))
    assert not early.learnt and not early.stalled and "fewer than the 100" in early.reason
    for ok, value in _learnt_picks(400):  # a stationary rate stops making new bests
        tracker.add(ok, value)
        if tracker.stalled():
            break
    verdict = tracker.main_verdict()
    assert verdict.learnt and verdict.stalled
    assert verdict.outcomes >= MAIN_RULE.window + MAIN_RULE.patience * MAIN_RULE.every
    assert verdict.auc > 0.95 and "no longer rising" in verdict.reason


def test_a_policy_still_rising_does_not_stop():
    tracker = Tracker(MAIN_RULE)
    for k in range(400):  # success climbs 0.1 -> 0.9, V^M separating all along
        rate = 0.1 + 0.8 * k / 400
        ok = bool(RNG.random() < rate)
        tracker.add(ok, 0.9 if ok else 0.1)
        assert not tracker.stalled() or k > 380, k
    assert tracker.main_verdict().learnt


def test_an_unlearnt_main_plateaus_without_being_learnt():
    # success at chance with V^M that says nothing: stopped rising, yet not learnt
    flat = [(bool(RNG.random() < 0.4), float(RNG.random())) for _ in range(400)]
    verdict = _feed(Tracker(MAIN_RULE), flat)
    assert verdict.stalled and not verdict.learnt and "needs 0.90" in verdict.reason
    # a main that never succeeds cannot separate anything
    never = _feed(Tracker(MAIN_RULE), [(False, 0.3)] * 300)
    assert not never.learnt and "no better than chance" in never.reason
    # one that always succeeds has nothing to separate, and has learnt
    always = _feed(Tracker(MAIN_RULE), [(True, 0.9)] * 300)
    assert always.learnt and "too few failures" in always.reason


def test_stage_2_stops_once_nearly_every_supported_episode_succeeds():
    tracker = Tracker(SUPPORT_RULE, "supported episodes")
    for _ in range(SUPPORT_RULE.window):
        tracker.add(True)
    assert not tracker.support_verdict(exploring=True).learnt  # still exploring: go on
    verdict = tracker.support_verdict(exploring=False)
    assert verdict.learnt and verdict.stalled and "nothing left to gain" in verdict.reason
    tracker.add(False)  # 39 of 40: still at the top
    assert tracker.support_verdict(exploring=False).stalled


def test_tracker_state_round_trips_for_resume():
    tracker = Tracker(MAIN_RULE)
    _feed(tracker, _learnt_picks(180))
    again = Tracker.from_state(MAIN_RULE, tracker.what, json.loads(json.dumps(tracker.state())))
    assert again.main_verdict() == tracker.main_verdict()


def _write_metrics(path, picks, explored_every=0):
    """Stage-1 rows: (success, value) picks, every `explored_every`-th one explored (as a
    failure at a high value, which the judging must leave out), or (success, value,
    explored) picks as given."""
    with path.open("w", newline="") as f:
        w = csv.DictWriter(f, CSV_FIELDS, extrasaction="ignore")
        w.writeheader()
        for k, (ok, value, *flag) in enumerate(picks, 1):
            explored = flag[0] if flag else bool(explored_every and k % explored_every == 0)
            if explored and not flag:
                ok, value = False, 0.99
            row = {"stage": "main", "step": k, "policy": "main", "success": int(ok)}
            w.writerow(row | {"value": value, "explored": int(explored)})


def test_main_evidence_judges_greedy_picks_from_metrics(tmp_path):
    _write_metrics(tmp_path / "m.csv", _learnt_picks(300), explored_every=3)
    verdict = main_evidence(tmp_path / "m.csv")
    assert verdict.outcomes == 200 and verdict.learnt


def test_the_gate_refuses_an_untrained_main_in_one_line(tmp_path):
    config = RunConfig(task=TASK.name, steps=10, gate=True)
    run = RunDir.create(tmp_path / "run", config)
    _write_metrics(run.metrics_path, [(False, 0.2)] * 150)
    with pytest.raises(MainNotLearnt) as refused:
        check_main_learnt(run)
    line = str(refused.value)
    assert "\n" not in line and "has not learnt" in line and "--resume --steps N" in line
    _write_metrics(run.metrics_path, _learnt_picks(150))
    assert check_main_learnt(run).learnt


SMALL = Rule(window=4, every=2, patience=2, min_auc=0.0, min_each=1, min_separation=0.0)


def test_stage_1_ends_before_its_cap_on_scripted_outcomes(workspace, tmp_path, monkeypatch):
    """Picks that succeed every other time (the scripted cell's outcome): the rule ends the
    stage at its plateau; the end step is checkpointed and run.json says why."""
    outcomes = iter([True, False] * 100)
    monkeypatch.setattr(supervisor, "pick_succeeded", lambda *a: next(outcomes))
    config = RunConfig(task=TASK.name, steps=60, train_start=4, epsilon_start=0.0)
    run = RunDir.create(tmp_path / "run", config)
    cell = make_cell("sim", workspace, TASK, 0)
    trainer = MainPolicyTrainer(config, TASK, cell, ASRAgent(config.agent, seed=0), run)
    trainer.s.tracker = Tracker(SMALL)
    try:
        trainer.train()
        report = trainer.end_report()
    finally:
        trainer.close()
        cell.close()
    assert trainer.done and trainer.step_count < 60, trainer.step_count
    assert report.startswith(f"stage 1 (main) ended on evidence at step {trainer.step_count}")
    assert run.checkpoint_files()[-1].name == f"main_{trainer.step_count:07d}.pt"
    ended = json.loads((run.path / "run.json").read_text())["stages"]["main"]
    assert ended["step"] == trainer.step_count and ended["learnt"] and ended["stalled"]


@pytest.mark.slow
def test_stage_1_without_evidence_runs_to_its_cap(workspace, tmp_path, monkeypatch):
    monkeypatch.setattr(supervisor, "pick_succeeded", lambda *a: False)
    config = RunConfig(task=TASK.name, steps=14, train_start=4, epsilon_start=0.0)
    cell = make_cell("sim", workspace, TASK, 0)
    trainer = MainPolicyTrainer(config, TASK, cell, ASRAgent(config.agent, seed=0))
    trainer.s.tracker = Tracker(SMALL)
    try:
        trainer.train()
    finally:
        trainer.close()
        cell.close()
    assert trainer.step_count == 14 and "reached its cap of 14" in trainer.end_report()


@pytest.mark.slow
def test_stage_2_keeps_its_best_weights_and_eval_loads_them(workspace, tmp_path, monkeypatch):
    """Joint success that rises, then falls: the best checkpoint is the one at the peak, and
    `load_agent` (eval, run) takes it rather than the last weights."""
    outcomes = iter([False] + [True] * 3 + [False] * 200)
    monkeypatch.setattr(supervisor, "pick_succeeded", lambda *a: next(outcomes))
    config = RunConfig(
        task=TASK.name,
        stages=("support",),
        support_steps=40,
        sigma=0.99,  # the main policy is never confident: every episode is supported
        max_support_episodes=1,
        train_start=4,
        support_epsilon_decay_steps=1,
        checkpoint_every=10,
    )
    run = RunDir.create(tmp_path / "run", config)
    cell = make_cell("sim", workspace, TASK, 0)
    main = ASRAgent(config.agent, seed=0)
    trainer = SupportTrainer(config, TASK, cell, main, ASRAgent(config.support_agent, seed=1), run)
    trainer.s.tracker = Tracker(SMALL, "supported episodes")
    try:
        trainer.train()
    finally:
        trainer.close()
        cell.close()
    best = run.load_best("support")[0]
    assert best is not None and "joint success 0.75" in best["evidence"]
    assert int(best["step"]) < trainer.step_count
    _, step = load_agent(run, "support", config.support_agent, 0)
    assert step == int(best["step"])
    assert trainer.s.ended is not None  # the rate stopped rising: the stage ended


def test_stage_2_ends_when_the_supporting_policy_gets_nothing_to_act_on(
    workspace, tmp_path, monkeypatch
):
    """A main policy confident on every scene (here: no supporting episode allowed) never
    spends a supporting step, so the step cap alone would never end the stage: the run of
    unsupported task episodes does, says why, and survives in the session state."""
    monkeypatch.setattr(SupportTrainer, "unsupported_limit", 4)
    config = RunConfig(
        task=TASK.name, stages=("support",), support_steps=40, max_support_episodes=0
    )
    run = RunDir.create(tmp_path / "run", config)
    cell = make_cell("sim", workspace, TASK, 0)
    main = ASRAgent(config.agent, seed=0)
    trainer = SupportTrainer(config, TASK, cell, main, ASRAgent(config.support_agent, seed=1), run)
    try:
        trainer.train()
        report = trainer.end_report()
    finally:
        trainer.close()
        cell.close()
    assert trainer.done and trainer.step_count == 0 and trainer.s.episode == 4
    assert "in each of the last 4 task episodes" in report, report
    saved = run.load_session_state("support")
    assert saved["unsupported"] == 4 and saved["ended"] == trainer.s.ended


def test_a_corrupt_best_checkpoint_falls_back_to_the_newest_with_a_warning(tmp_path, capsys):
    config = RunConfig(task=TASK.name, stages=("support",))
    run = RunDir.create(tmp_path / "run", config)
    agent = ASRAgent(config.support_agent, seed=1)
    run.save_checkpoint(7, {"agent": agent.state_dict()}, "support")
    run.best_path("support").write_bytes(b"not a checkpoint")
    _, step = load_agent(run, "support", config.support_agent, 1)
    assert step == 7
    said = capsys.readouterr().out.replace("\n", "")  # the terminal wraps it
    assert "best-support.pt is corrupt or truncated" in said and "using the newest" in said


def test_the_hand_over_keeps_the_task_s_sigma_where_it_separates():
    from app.training.calibration import choose_sigma

    picks = _learnt_picks(100)  # successes near 0.9, failures near 0.1: 0.5 splits them
    values = np.array([v for _, v in picks])
    successes = np.array([s for s, _ in picks])
    kept = choose_sigma(0.5, values, successes)
    assert kept.source == "task" and kept.sigma == 0.5 and kept.task_separation > 0.9
    # a main whose successes are valued 0.3 and its failures 0.05: 0.5 hands every scene
    # to the supporting policy, so the run's own threshold is taken
    low = np.where(successes, 0.3, 0.05) + RNG.normal(0, 0.02, len(values))
    taken = choose_sigma(0.5, low, successes)
    assert taken.source == "run" and 0.05 < taken.sigma < 0.3
    assert "J 0.00" in taken.reason and "this run's" in taken.reason
    # values that say nothing: no proposal, the task's stays
    noise = choose_sigma(0.5, RNG.random(len(values)), successes)
    assert noise.source == "task" and noise.proposal is None and "does not separate" in noise.reason


def test_stage_2_trains_eval_and_run_under_the_hand_over_s_sigma(workspace, tmp_path):
    """Stage 1's picks (metrics.csv) value its successes at 0.3: stage 2 starts at the run's
    own sigma, says why, and keeps it where `eval` and `run` read it (RunDir.trained_sigma)."""
    config = RunConfig(task=TASK.name, steps=100, support_steps=5, sigma_from_evidence=True)
    run = RunDir.create(tmp_path / "run", config)
    picks = [(ok, (0.3 if ok else 0.05) + RNG.normal(0, 0.02)) for ok, _ in _learnt_picks(150)]
    _write_metrics(run.metrics_path, picks)
    cell = make_cell("sim", workspace, TASK, 0)
    try:
        main = ASRAgent(config.agent, seed=0)
        trainer = SupportTrainer(config, TASK, cell, main, ASRAgent(config.support_agent), run)
        said = trainer.prepare()
    finally:
        cell.close()
    chosen = trainer.selector().sigma
    assert 0.05 < chosen < 0.3 and any("this run's" in line for line in said)
    handover = json.loads((run.path / "run.json").read_text())["handover"]
    assert handover["sigma"] == chosen and handover["source"] == "run"
    assert RunDir.open(run.path).trained_sigma(TASK.sigma) == chosen
    # an operator's --sigma is theirs: no choice made
    mine = RunDir.create(
        tmp_path / "mine", RunConfig(task=TASK.name, sigma=0.6, sigma_from_evidence=True)
    )
    _write_metrics(mine.metrics_path, picks)
    cell = make_cell("sim", workspace, TASK, 0)
    try:
        config = mine.config()
        trainer = SupportTrainer(config, TASK, cell, main, ASRAgent(config.support_agent), mine)
        assert trainer.prepare() == [] and trainer.selector().sigma == 0.6
    finally:
        cell.close()
    assert mine.trained_sigma(TASK.sigma) == 0.6


def test_a_main_no_better_than_its_random_picks_has_not_learnt():
    """Drawer-Pick 41: 5 greedy successes in 100 against random picks' 0.036, V^M ranking
    those few at AUC 0.92. Separating a handful of lucky picks is not learning to pick."""
    tracker = Tracker(MAIN_RULE)
    for k in range(200):
        tracker.add_chance(k % 25 == 0)  # random picks: 8 of 200 succeed
    lucky = [(k % 20 == 0, 0.9 if k % 20 == 0 else 0.1) for k in range(300)]  # 0.05
    verdict = _feed(tracker, lucky)
    assert verdict.auc == 1.0 and verdict.stalled
    assert not verdict.learnt and verdict.lost and verdict.chance == pytest.approx(0.04)
    assert "no better than its random picks' 0.04" in verdict.reason
    # the same picks beat a chance of nothing: learnt, as before this rule
    assert _feed(Tracker(MAIN_RULE), lucky).learnt
    # and a policy well above chance is learnt and not lost
    good = Tracker(MAIN_RULE)
    for k in range(200):
        good.add_chance(k % 25 == 0)
    assert _feed(good, _learnt_picks(300, rate=0.3)).learnt


def test_chance_survives_a_resume_and_the_gate_counts_it(tmp_path):
    tracker = Tracker(MAIN_RULE)
    for k in range(50):
        tracker.add_chance(k % 10 == 0)
    again = Tracker.from_state(MAIN_RULE, tracker.what, json.loads(json.dumps(tracker.state())))
    assert again.chance() == tracker.chance() == 0.1
    # the gate judges from metrics.csv: explored picks as chance, greedy ones as the policy
    config = RunConfig(task=TASK.name, steps=10, gate=True)
    run = RunDir.create(tmp_path / "run", config)
    lucky = [(k % 20 == 0, 0.9 if k % 20 == 0 else 0.1) for k in range(200)]
    explored = [(k % 4 == 0, 0.5, True) for k in range(100)]  # random picks at 0.25
    _write_metrics(run.metrics_path, [p for pair in zip(lucky, explored) for p in pair])
    with pytest.raises(MainNotLearnt) as refused:
        check_main_learnt(run)
    assert "no better than its random picks' 0.25" in str(refused.value)


@pytest.mark.slow
def test_a_lost_main_explores_again_at_its_floor(workspace, tmp_path, monkeypatch):
    """No pick ever succeeds: at the exploration's floor and stalled, stage 1 takes the whole
    decay again, says so once per decay (an "evidence" event: the terminal and the console
    show it), and a resume keeps where it restarted."""
    from app.events import EventBus, SessionEvent, StepEvent
    from app.session.runner import Session

    monkeypatch.setattr(supervisor, "pick_succeeded", lambda *a: False)
    config = RunConfig(
        task=TASK.name,
        steps=30,
        stages=("main",),
        train_start=4,
        epsilon_start=0.5,
        epsilon_end=0.05,
        epsilon_decay_steps=8,
    )
    run = RunDir.create(tmp_path / "run", config)
    cell = make_cell("sim", workspace, TASK, 0)
    trainer = MainPolicyTrainer(config, TASK, cell, ASRAgent(config.agent, seed=0), run)
    trainer.s.tracker = Tracker(SMALL)
    events, bus = [], EventBus()
    bus.subscribe(events.append, "test")
    try:
        Session(cell, [trainer], bus).run()
    finally:
        bus.close()
        cell.close()
    again = trainer.s.explored_again
    assert again and all(b - a >= 8 for a, b in zip(again, again[1:])), again
    notices = [e.text for e in events if isinstance(e, SessionEvent) and e.kind == "evidence"]
    assert len(notices) == len(again) and "explores again from step" in notices[0]
    assert "no better than its random picks'" in notices[0]
    epsilons = [e.epsilon for e in events if isinstance(e, StepEvent)]
    first = again[0]
    assert epsilons[first - 1] == pytest.approx(0.05) and epsilons[first] == 0.5
    assert run.load_session_state("main")["explored_again"] == again
    stage = json.loads((run.path / "run.json").read_text())["stages"]["main"]
    assert stage["explored_again_at"] == again and stage["lost"]


def test_a_main_whose_values_sit_below_any_sigma_has_not_learnt():
    """Drawer-Pick 42: V^M ranked its picks at AUC 0.91, every value between 0.03 and 0.045,
    under the selector's range: no sigma could hand its scenes over, so it has not learnt."""
    tracker = Tracker(MAIN_RULE)
    low = [(k % 5 == 0, 0.04 if k % 5 == 0 else 0.03) for k in range(300)]
    verdict = _feed(tracker, low)
    assert verdict.auc == 1.0 and not verdict.learnt and not verdict.lost
    assert "but no sigma from 0.05 up does (J 0.00, needs 0.20)" in verdict.reason
    # the same ranking at values a sigma can sit between: learnt
    assert _feed(Tracker(MAIN_RULE), [(ok, v * 10) for ok, v in low]).learnt


@pytest.mark.parametrize("metrics_row_written", [True, False])
def test_a_state_one_step_behind_the_journal_resumes_with_its_evidence(
    workspace, tmp_path, metrics_row_written
):
    """A kill between the journal's record of a step and the session state's save: the
    resume continues from that state (its RNG, its evidence), the step's outcome read back
    from metrics.csv where its row was written, and saves the state it continues from."""
    config = RunConfig(task=TASK.name, steps=20, stages=("main",), train_start=2)
    run = RunDir.create(tmp_path / "run", config)
    cell = make_cell("sim", workspace, TASK, 3)
    trainer = MainPolicyTrainer(config, TASK, cell, ASRAgent(config.agent, seed=3), run)
    state = run.path / "session-main.json"
    try:
        for _ in range(4):
            trainer.step()
        behind = state.read_bytes()  # as step 4 left it
        trainer.step()
        trainer.learner.drain()
    finally:
        trainer.close()
        cell.close()
    state.write_bytes(behind)
    if not metrics_row_written:
        lines = run.metrics_path.read_text().splitlines(keepends=True)
        run.metrics_path.write_text("".join(lines[:-1]))
    cell = make_cell("sim", workspace, TASK, 3)
    again = MainPolicyTrainer(config, TASK, cell, ASRAgent(config.agent, seed=3), run)
    try:
        (warning,) = again.restore()
        assert "one step behind the replay journal (step 4 of 5" in warning
        assert again.step_count == 5
        assert (
            again.agent.rng.bit_generator.state == json.loads(behind)["agent_rng"]
        )  # not the seed's
        seen = trainer.s.tracker
        kept = again.s.tracker
        if metrics_row_written:
            assert "read back from metrics.csv" in warning
            assert (kept.count, kept.chance_tries) == (seen.count, seen.chance_tries)
            assert list(again.s.recent) == list(trainer.s.recent)
        else:
            assert "not in the stage's evidence" in warning
            assert kept.count + kept.chance_tries == seen.count + seen.chance_tries - 1
        assert run.load_session_state("main")["step"] == 5  # a second kill now warns no more
    finally:
        again.close()
        cell.close()
