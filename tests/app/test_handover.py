"""Which main checkpoint stage 2, eval and calibrate-sigma use: the newest whose V^M on the
main stage's last successful picks holds up (app.training.handover)."""

import numpy as np
import pytest
import torch

from app.cli import main as cli
from app.domains.backends import make_cell
from app.domains.tasks import agent_config, get_task, support_agent_config
from app.events import EventBus, SessionEvent, State
from app.session.runner import Session, SessionOptions
from app.storage.journal import Counters, ReplayJournal
from app.storage.runs import RunConfig, RunDir
from app.training.handover import choose_main
from app.training.supervisor import SupportTrainer
from learning.agent import ASRAgent
from learning.replay import ReplayMemory, Transition

TASK = get_task("block-pick")


def _scene(rng):
    hm = np.zeros((128, 128), np.float32)
    r, c = rng.integers(40, 80, size=2)
    hm[r : r + 32, c : c + 11] = 0.035
    return hm


def _agent(value_shift: float) -> ASRAgent:
    """A main policy whose Q1 map is its fresh one moved by `value_shift` everywhere."""
    agent = ASRAgent(agent_config(TASK.main), seed=0)
    with torch.no_grad():
        agent.net.q1.head.bias += value_shift
    return agent


def _run(tmp_path, shifts, journal=True):
    """A main-stage run: picks in its journal (every other one a success), then one
    checkpoint per value shift, oldest first."""
    run = RunDir.create(
        tmp_path / "run",
        RunConfig(task=TASK.name, steps=40, stages=("main",), agent=agent_config(TASK.main)),
    )
    if journal:
        rng = np.random.default_rng(0)
        log = ReplayJournal(run.replay_path("main"), fsync=False)
        for i in range(40):
            hm = _scene(rng)
            log.append(
                ReplayMemory.encode(Transition(hm, 0, (60, 60), 0, float(i % 2), hm, 0, True)),
                Counters(i + 1, i + 1),
            )
        log.close()
    for k, shift in enumerate(shifts):
        run.save_checkpoint(10 * (k + 1), {"agent": _agent(shift).state_dict()}, "main")
    return run


def test_a_main_policy_that_collapsed_hands_over_its_last_good_checkpoint(tmp_path):
    run = _run(tmp_path, [1.0, 1.0, 0.05])  # steps 10, 20, 30: the last one went flat
    handover = choose_main(run, agent_config(TASK.main), 0)
    assert handover.state["step"] == 20
    assert handover.medians[30] < 0.2 < 0.8 < handover.medians[20]
    assert len(handover.warnings) == 1 and "collapsed" in handover.warnings[0]
    assert "step 30" in handover.warnings[0] and "step 20" in handover.warnings[0]


def test_a_main_policy_that_holds_hands_over_its_newest_checkpoint(tmp_path):
    run = _run(tmp_path, [1.0, 0.05, 0.9])  # an earlier dip does not matter
    handover = choose_main(run, agent_config(TASK.main), 0)
    assert handover.state["step"] == 30 and handover.warnings == ()


def test_without_a_journal_or_anything_learnt_the_newest_is_used(tmp_path):
    handover = choose_main(_run(tmp_path, [1.0, 0.05], journal=False), agent_config(TASK.main), 0)
    assert handover.state["step"] == 20 and handover.medians == {}
    untrained = choose_main(_run(tmp_path / "b", [-0.3, -0.5]), agent_config(TASK.main), 0)
    assert untrained.state["step"] == 20 and untrained.warnings == ()


def test_the_check_reads_the_journal_and_leaves_it_as_it_was(tmp_path):
    run = _run(tmp_path, [1.0, 0.05])
    path = run.replay_path("main")
    with path.open("ab") as f:
        f.write(b"\x01\x00torn")  # a session killed mid-write
    before = path.read_bytes()
    assert choose_main(run, agent_config(TASK.main), 0).state["step"] == 10
    assert path.read_bytes() == before and not list(path.parent.glob("*.damaged-*"))


def test_stage_2_of_a_two_stage_run_freezes_the_chosen_checkpoint(tmp_path, workspace):
    run = _run(tmp_path, [1.0, 0.05])
    config = RunConfig(
        task=TASK.name,
        support_steps=2,
        agent=agent_config(TASK.main),
        support_agent=support_agent_config(TASK.support),
    )
    main = _agent(0.05)  # the weights stage 1 ended with
    cell = make_cell("sim", workspace, TASK, 0)
    try:
        trainer = SupportTrainer(
            config, TASK, cell, main, ASRAgent(config.support_agent, seed=1), run
        )
        warnings = trainer.prepare()
        hm = _scene(np.random.default_rng(5))
        assert len(warnings) == 1 and "collapsed" in warnings[0]
        assert main.value(hm, 0) == pytest.approx(_agent(1.0).value(hm, 0), abs=1e-6)
        trainer.close()
    finally:
        cell.close()


def test_eval_says_which_main_checkpoint_it_uses_and_why(tmp_path, capsys):
    run = _run(tmp_path, [1.0, 0.05])
    assert cli(["eval", str(run.path), "--episodes", "1"]) == 0
    out = " ".join(capsys.readouterr().out.split())
    assert "weights collapsed; using the one at step 10" in out


def test_the_session_says_so_before_stage_2_as_information_not_a_fault(tmp_path, workspace):
    run = _run(tmp_path, [1.0, 0.05])
    config = RunConfig(
        task=TASK.name,
        support_steps=0,
        stages=("support",),
        agent=agent_config(TASK.main),
        support_agent=support_agent_config(TASK.support),
    )
    cell = make_cell("sim", workspace, TASK, 0)
    trainer = SupportTrainer(
        config, TASK, cell, _agent(0.05), ASRAgent(config.support_agent, seed=1), run
    )
    bus, seen = EventBus(), []
    bus.subscribe(seen.append, "test")
    try:
        assert Session(cell, [trainer], bus, SessionOptions()).run() is State.STOPPED
    finally:
        bus.close()
        cell.close()
    said = [e for e in seen if isinstance(e, SessionEvent) and "collapsed" in e.text]
    assert len(said) == 1 and said[0].kind == "info"
    assert not any(isinstance(e, SessionEvent) and e.kind == "fault" for e in seen)
