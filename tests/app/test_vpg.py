"""VPG-Equi: VPG's selector (the higher best Q-value acts, no threshold) and both policies
learnt together from scratch, for twice the sequential methods' primitives."""

import json
import time

import numpy as np
import pytest

from app.cli import main
from app.domains.backends import make_cell
from app.domains.tasks import agent_config, get_task, support_agent_config
from app.experiments.manifest import Manifest, expand
from app.storage.runs import RunConfig, RunDir
from app.training.declutter import evaluate
from app.training.parallel import ParallelTrainer
from learning.agent import ASRAgent
from learning.selector import ThresholdSelector, ValueSelector
from robot.workspace import Workspace


def test_the_value_selector_compares_the_two_best_q_values():
    vpg = ValueSelector(max_support_episodes=2)
    assert vpg.choose(0.9, 0, 1.0) == "support"  # above any sigma, yet the supporting is higher
    assert vpg.choose(0.2, 0, 0.1) == "main"
    assert vpg.choose(0.2, 2, 1.0) == "main"  # the cap holds
    assert ThresholdSelector(0.5).choose(0.9, 0, 1.0) == "main"
    assert (
        ThresholdSelector(0.5).choose(0.1, 0) == "support" and not ThresholdSelector.compares_values
    )


def test_vpg_s_selector_explores_its_choice_as_vpg_does():
    """With probability `explore` a fair coin picks the policy (VPG's explore_prob); the
    cap on supporting episodes holds regardless."""
    rng = np.random.default_rng(0)
    exploring = ValueSelector(max_support_episodes=2, explore=0.5, rng=rng)
    choices = [exploring.choose(0.9, 0, 0.1) for _ in range(2000)]
    assert 0.2 < choices.count("support") / len(choices) < 0.3  # half of the explored half
    assert all(exploring.choose(0.1, 2, 0.9) == "main" for _ in range(100))
    assert {ValueSelector(2).choose(0.9, 0, 0.1) for _ in range(100)} == {"main"}


def test_vpg_tries_a_supporting_policy_whose_values_start_below_the_main_s(tmp_path):
    """Without the explored choice, a supporting policy valued below the main policy from
    the start was never chosen, so it never learnt (scripts/vpg_check.py: 0 supporting
    primitives of 120)."""
    trainer, _ = support_valued_below_main(tmp_path)
    assert trainer.step_count > 0 and trainer.picker.step_count > 0
    assert trainer.primitives == trainer.budget


def test_a_resumed_vpg_run_continues_the_selector_s_coin(tmp_path):
    """The explored choice's coin is session state as the policies' RNGs are: a resumed run
    draws what the uninterrupted run would have drawn next, not the seed's first draws."""
    trainer, run = support_valued_below_main(tmp_path)
    drawn = trainer.choice_rng.bit_generator.state
    assert drawn != np.random.default_rng([run.config().seed, 7]).bit_generator.state
    main_agent, support = agents(trainer.s.task)
    cell = make_cell("sim", Workspace(), trainer.s.task, 0)
    again = ParallelTrainer(run.config(), trainer.s.task, cell, main_agent, support, run)
    try:
        assert again.restore() == [] and again.primitives == trainer.primitives
    finally:
        again.close()
        cell.close()
    assert again.choice_rng.bit_generator.state == drawn


def support_valued_below_main(tmp_path):
    """A whole 3 + 3 VPG-Equi run (no updates) whose main is valued 0.9, its support -1."""
    trainer, cell, run = vpg_trainer(tmp_path, 3, 8)
    valued(trainer.main, 0.9)
    valued(trainer.support, -1.0)
    try:
        trainer.train()
    finally:
        trainer.close()
        cell.close()
    return trainer, run


def valued(agent, value):
    """The agent, its V(s) pinned: what the selectors compare."""
    agent.value = lambda heightmap, flag: value
    return agent


def agents(task):
    main_agent = ASRAgent(agent_config(task.main), seed=0)
    support = ASRAgent(support_agent_config(task.support), seed=1)
    return main_agent, support


@pytest.mark.parametrize("compare_values,supported", [(False, False), (True, True)])
def test_evaluation_under_vpg_s_selector_lets_the_higher_value_act(compare_values, supported):
    task = get_task("block-push")
    main_agent, support = agents(task)
    valued(main_agent, 0.9)  # confident: sigma's selector lets the main policy pick at once
    valued(support, 1.0)
    cell = make_cell("sim", Workspace(), task, 3)
    try:
        result = evaluate(task, cell, main_agent, support, 2, compare_values=compare_values)
    finally:
        cell.close()
    assert (result.support_actions > 0) == supported


def vpg_trainer(tmp_path, steps, train_start):
    """A VPG-Equi trainer on Block-Push for `steps` picks and as many supporting steps."""
    task = get_task("block-push")
    config = RunConfig(
        task=task.name,
        method="vpg-equi",
        support_reward="scene",
        steps=steps,
        support_steps=steps,
        train_start=train_start,
        agent=agent_config(task.main),
        support_agent=support_agent_config(task.support),
    )
    run = RunDir.create(tmp_path / "vpg", config)
    main_agent, support = agents(task)
    cell = make_cell("sim", Workspace(), task, 0)
    return ParallelTrainer(config, task, cell, main_agent, support, run), cell, run


@pytest.mark.slow  # a real VPG-Equi run with slowed updates
def test_the_selector_reads_both_values_with_no_update_in_flight(tmp_path):
    """Both policies learn on the learner threads while the arm moves: V^M and V^S are read
    for the selector only once those updates are done (before, a value could be read from
    weights being written, and one seeded sweep run gave two different runs)."""
    trainer, cell, _ = vpg_trainer(tmp_path, 3, 1)
    main_agent, support = trainer.main, trainer.support
    reads = []

    def slowed(agent, learner):
        update = agent.update

        def slow_update(batch):
            time.sleep(0.2)  # longer than a primitive: an update is in flight at the next read
            return update(batch)

        agent.update = slow_update
        value = agent.value

        def watched(heightmap, flag):
            reads.append(learner._in_flight is None)  # nothing writing these weights
            return value(heightmap, flag)

        agent.value = watched

    slowed(main_agent, trainer.picker.s.learner)
    slowed(support, trainer.s.learner)
    try:
        trainer.train()
    finally:
        trainer.close()
        cell.close()
    assert main_agent.updates > 0 and support.updates > 0
    assert len(reads) > 4 and all(reads)


@pytest.mark.slow
def test_both_policies_learn_together_for_twice_the_primitives(tmp_path):
    trainer, cell, run = vpg_trainer(tmp_path, 6, 2)
    main_agent, support = trainer.main, trainer.support
    values = iter([0.0, 1.0] * 50)  # the supporting policy first, then the main, and so on
    valued(support, 0.5)
    learnt_value = main_agent.value
    main_agent.value = lambda hm, flag: next(values) if flag == 0 else learnt_value(hm, flag)
    try:
        trainer.train()
    finally:
        trainer.close()
        cell.close()
    assert trainer.primitives == 2 * (6 + 6) and trainer.done
    assert trainer.picker.step_count >= 2 and trainer.step_count >= 2
    assert trainer.picker.replay.added == trainer.picker.step_count  # the picks learn too
    assert main_agent.updates > 0 and support.updates > 0
    assert run.checkpoint_files("main") and run.checkpoint_files("support")
    rows = (tmp_path / "vpg" / "metrics.csv").read_text().splitlines()[1:]
    assert {r.split(",")[0] for r in rows} == {"main", "support"}


@pytest.mark.slow
def test_vpg_through_the_cli_and_the_sweep(tmp_path, capsys):
    argv = [
        "train",
        "block-push",
        "--no-gate",
        "--method",
        "vpg-equi",
        "--steps",
        "3",
        "--support-steps",
        "3",
    ]
    run = tmp_path / "vpg"
    assert main([*argv, "--run-dir", str(run), "--no-console", "--no-record"]) == 0
    capsys.readouterr()
    assert main(["eval", str(run), "--episodes", "2", "--json"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert set(result) >= {"VPG-Equi", "support_checkpoint_step"} and "M-Equi" not in result
    assert "ratio" not in result
    assert main([*argv, "--stage", "main", "--run-dir", str(tmp_path / "x")]) == 1
    assert "trains both policies together" in capsys.readouterr().err
    runs = expand(Manifest(tasks=("block-pick",), methods=("vpg-equi", "m-equi"), seeds=(0,)))
    vpg = next(r for r in runs if r.method == "vpg-equi")
    assert vpg.kind == "parallel" and vpg.needs is None


@pytest.mark.slow
def test_vpg_killed_with_9_resumes_both_policies_and_loses_no_transition(tmp_path):
    """Both journals keep every transition stored before the kill, and the resumed run
    ends on the method's budget, 2 x (steps + support steps) primitives in all."""
    import os
    import signal
    import subprocess
    import sys
    import threading
    from pathlib import Path

    from tests.app.test_session import REPO, _journal_count

    run_dir = tmp_path / "vpg"
    exe = Path(sys.executable).with_name("symrl-robot")
    cmd = [str(exe)] if exe.exists() else [sys.executable, "-m", "app.cli"]
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    args = [
        "train",
        "block-push",
        "--no-gate",
        "--method",
        "vpg-equi",
        "--steps",
        "6",
        "--support-steps",
    ]
    args += ["6", "--seed", "3", "--run-dir", str(run_dir), "--no-console", "--no-record"]
    journals = [run_dir / "replay" / f"{policy}.bin" for policy in ("main", "support")]
    proc = subprocess.Popen(cmd + args, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        for _ in range(6000):
            if proc.poll() is not None or sum(_journal_count(j) for j in journals) >= 8:
                break
            threading.Event().wait(0.02)
        os.kill(proc.pid, signal.SIGKILL)
    finally:
        proc.wait(30)
    before = [j.read_bytes() if j.exists() else b"" for j in journals]
    copies = [tmp_path / f"before-{i}.bin" for i in range(2)]
    for copy, data in zip(copies, before):
        copy.write_bytes(data)
    killed_at = sum(_journal_count(c) for c in copies)
    assert 8 <= killed_at < 24, "the session ended before it could be killed"
    resumed = subprocess.run(
        cmd + args + ["--resume"], env=env, capture_output=True, text=True, timeout=300
    )
    assert resumed.returncode == 0, resumed.stderr
    for journal, copy in zip(journals, copies):  # the intact records before the kill stay
        good = copy.read_bytes()[: _intact_length(copy)]
        assert journal.read_bytes()[: len(good)] == good
    assert sum(_journal_count(j) for j in journals) == 24
    assert "(resumed)" in resumed.stdout


def _intact_length(path) -> int:
    """Bytes of a journal up to its last whole record (a kill may tear the last one)."""
    import struct
    import zlib

    data, offset = path.read_bytes(), 0
    while offset + 9 <= len(data):
        _, length, crc = struct.unpack_from("<BII", data, offset)
        payload = data[offset + 9 : offset + 9 + length]
        if len(payload) < length or zlib.crc32(payload) != crc:
            break
        offset += 9 + length
    return offset


@pytest.mark.slow  # 600 primitives of a real VPG-Equi run: 5-10 minutes on one core
def test_vpg_equi_learns_the_scripted_push_then_pick(tmp_path):
    """The block always out of the main arm's reach: a pick there fails until a push brings
    it in. From scratch, with its choice explored, both of VPG-Equi's policies act and learn:
    the main's pick of a block in reach and the whole push-then-pick episode rise from 0
    (scripts/vpg_check.py, seeds 0 / 1 / 2: the episode 0.85 / 0.00 / 0.15, the main's pick
    0.60 / 0.95 / 0.50). Its supporting policy is paid for changing the scene, not for
    bringing the block into reach, which is why its episodes are a matter of luck: that is
    the method's result on the tasks, not a broken trainer."""
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parents[2]
    done = subprocess.run(
        [sys.executable, str(root / "scripts" / "vpg_check.py"), "--steps", "150"]
        + ["--support-steps", "150", "--episodes", "20", "--seeds", "0"],
        capture_output=True,
        text=True,
        timeout=1800,
        cwd=root,
    )
    assert done.returncode == 0, done.stderr[-2000:]
    (run,) = json.loads(done.stdout)["runs"]
    before, after = run["before"], run["after"]
    assert before["vpg_episode"] == 0.0  # out of reach, the main policy alone never holds it
    assert run["support_steps"] > 100 and run["main_picks"] > 50  # both policies acted
    assert run["main_updates"] > 0 and run["support_updates"] > 0
    assert after["main_pick_in_reach"] > before["main_pick_in_reach"]
    assert after["vpg_episode"] >= 0.5
