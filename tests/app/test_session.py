"""The session state machine on the sim backend: commands between primitives, reset prompts
(auto and console operators), faults, the recording read back, and kill -9 then --resume."""

import dataclasses
import os
import signal
import subprocess
import sys
import threading
from pathlib import Path

import numpy as np
import pytest

from app.domains.backends import make_cell
from app.domains.tasks import get_task
from app.events import Command, EventBus, SessionEvent, State, StepEvent
from app.session.runner import Session, SessionOptions
from app.storage.journal import ReplayJournal
from app.storage.runs import RunConfig, RunDir
from app.training.supervisor import MainPolicyTrainer
from learning.agent import ASRAgent
from learning.replay import ReplayMemory
from robot.types import RobotError

REPO = Path(__file__).resolve().parents[2]


class Collector:
    """A bus subscriber that keeps every event and lets a test react to them."""

    def __init__(self, react=None):
        self.events = []
        self.react = react
        self.changed = threading.Condition()

    def __call__(self, event):
        with self.changed:
            self.events.append(event)
            self.changed.notify_all()
        if self.react is not None:
            self.react(event)

    def wait_for(self, predicate, timeout=60):
        with self.changed:
            assert self.changed.wait_for(lambda: predicate(self.events), timeout), self.events[-5:]

    def steps(self):
        return [e for e in self.events if isinstance(e, StepEvent)]

    def states(self):
        return [e.state for e in self.events if isinstance(e, SessionEvent) and e.state]


def _session(
    workspace, tmp_path, task="block-pick", steps=6, options=SessionOptions(), **task_changes
):
    spec = dataclasses.replace(get_task(task), **task_changes)
    config = RunConfig(
        task=spec.name, seed=4, steps=steps, stages=("main",), train_start=2, checkpoint_every=3
    )
    run = RunDir.create(tmp_path / "run", config)
    cell = make_cell("sim", workspace, spec, 4)
    trainer = MainPolicyTrainer(config, spec, cell, ASRAgent(config.agent, seed=4), run)
    bus = EventBus()
    return Session(cell, [trainer], bus, options), bus, run, trainer


def test_pause_stops_steps_until_resume_and_stop_checkpoints(workspace, tmp_path):
    session, bus, run, trainer = _session(workspace, tmp_path, steps=50)

    def react(e):
        if isinstance(e, StepEvent) and e.step == 2:
            session.send(Command("pause"))

    seen = Collector(react)
    bus.subscribe(seen, "test")
    thread = threading.Thread(target=session.run)
    thread.start()
    seen.wait_for(lambda ev: State.PAUSED in [e.state for e in ev if isinstance(e, SessionEvent)])
    paused_at = len(seen.steps())
    thread.join(1.0)  # the loop is blocked on the command queue: no step while paused
    assert thread.is_alive() and len(seen.steps()) == paused_at and session.state is State.PAUSED
    session.send(Command("resume"))
    seen.wait_for(lambda ev: len([e for e in ev if isinstance(e, StepEvent)]) >= paused_at + 2)
    session.send(Command("stop", source="terminal"))
    thread.join(60)
    bus.close()
    assert not thread.is_alive() and session.state is State.STOPPED
    states = seen.states()
    assert states[:3] == [State.IDLE, State.RUNNING, State.PAUSED]
    assert states[-2:] == [State.STOPPING, State.STOPPED]
    last = trainer.step_count
    assert 4 <= last < 50
    assert run.checkpoint_files()[-1].name == f"main_{last:07d}.pt"  # checkpointed at the stop
    assert any(
        e.kind == "operator" and "stop (terminal)" in e.text
        for e in seen.events
        if isinstance(e, SessionEvent)
    )


def test_wait_for_start_then_relabel_changes_replay(workspace, tmp_path):
    session, bus, run, trainer = _session(
        workspace, tmp_path, steps=3, options=SessionOptions(wait_for_start=True)
    )

    def react(e):
        if isinstance(e, StepEvent) and e.step == 1:
            session.send(Command("relabel", 0.0 if e.success else 1.0, step=1, episode=1))

    seen = Collector(react)
    bus.subscribe(seen, "test")
    thread = threading.Thread(target=session.run)
    thread.start()
    seen.wait_for(lambda ev: State.IDLE in [e.state for e in ev if isinstance(e, SessionEvent)])
    thread.join(0.5)
    assert session.state is State.IDLE and not seen.steps()
    session.send(Command("start"))
    thread.join(120)
    bus.close()
    first = seen.steps()[0]
    assert trainer.replay.reward_of(0) == (0.0 if first.success else 1.0)
    # and on disk: a resumed memory sees the corrected label
    memory = ReplayMemory()
    ReplayJournal(run.replay_path("main")).load_into(memory)
    assert memory.reward_of(0) == trainer.replay.reward_of(0) and len(memory) == 3
    assert any("relabelled" in e.text for e in seen.events if isinstance(e, SessionEvent))


def test_a_finished_main_stage_restores_without_warnings(workspace, tmp_path):
    session, bus, run, trainer = _session(workspace, tmp_path, steps=4)
    assert session.run() is State.STOPPED
    bus.close()
    session.cell.close()
    config = run.config()
    cell = make_cell("sim", workspace, get_task(config.task), 4)
    again = MainPolicyTrainer(
        config, get_task(config.task), cell, ASRAgent(config.agent, seed=4), run
    )
    assert again.restore() == []  # the session state matches the journal: RNGs restored
    assert (
        again.step_count == 4
        and again.agent.rng.bit_generator.state == trainer.agent.rng.bit_generator.state
    )
    cell.close()


def test_the_sigma_slider_changes_the_selector_and_refuses_a_bad_value(workspace, tmp_path):
    from app.domains.tasks import agent_config, support_agent_config
    from app.training.supervisor import SupportTrainer

    spec = get_task("block-push")
    config = RunConfig(
        task=spec.name,
        seed=4,
        stages=("support",),
        support_steps=3,
        train_start=2,
        support_agent=support_agent_config(spec.support),
    )
    run = RunDir.create(tmp_path / "run", config)
    cell = make_cell("sim", workspace, spec, 4)
    trainer = SupportTrainer(
        config,
        spec,
        cell,
        ASRAgent(agent_config(spec.main), seed=4),
        ASRAgent(config.support_agent, seed=5),
        run,
    )
    bus = EventBus()
    session = Session(cell, [trainer], bus)
    seen = Collector()
    bus.subscribe(seen, "test")
    session.send(Command("sigma", 1.0))  # the slider's top end: no main policy is that sure
    session.send(Command("sigma", 0.65))
    assert session.run() is State.STOPPED
    bus.close()
    cell.close()
    texts = [e.text for e in seen.events if isinstance(e, SessionEvent)]
    assert any(t.startswith("sigma refused: sigma must lie in (0, 1)") for t in texts)
    assert "sigma set to 0.65" in texts
    assert trainer.selector().sigma == 0.65 and run.load_session_state("support")["sigma"] == 0.65
    assert all(e.sigma == 0.65 for e in seen.steps()[1:])


@pytest.mark.parametrize("operator", ["auto", "console"])
def test_reset_prompts_block_until_answered(workspace, tmp_path, operator):
    # Targeted-Pick asks for a fresh (possibly buried) scene; here every second episode
    session, bus, run, trainer = _session(
        workspace,
        tmp_path,
        task="targeted-pick",
        steps=3,
        scene_every=2,
        options=SessionOptions(operator=operator),
    )
    answered = []

    def react(e):
        if (
            operator == "console"
            and isinstance(e, SessionEvent)
            and e.kind == "prompt"
            and e.state is State.AWAITING_OPERATOR
        ):
            answered.append(session.state)
            session.send(Command("reset-done", source="test"))

    seen = Collector(react)
    bus.subscribe(seen, "test")
    assert session.run() is State.STOPPED
    bus.close()
    prompts = [e for e in seen.events if isinstance(e, SessionEvent) and e.kind == "prompt"]
    done = [e for e in seen.events if isinstance(e, SessionEvent) and e.kind == "prompt-answered"]
    from app.domains.resets import targeted_scene

    assert len(prompts) == 1 and prompts[0].text == targeted_scene(2) and len(done) == 1
    source = "auto-operator" if operator == "auto" else "test"
    assert done[0].text.startswith(f"scene confirmed ({source}) after ")
    assert done[0].text.endswith(f"s: {targeted_scene(2)}")  # the answer and its time, recorded
    if operator == "console":
        assert answered == [State.AWAITING_OPERATOR]
        assert prompts[0].image is not None and prompts[0].image.ndim == 3  # the side camera
    assert len(seen.steps()) == 3


def test_targeted_pick_prompts_draw_buried_and_free_scenes_evenly():
    from app.domains.resets import targeted_scene

    scenes = [targeted_scene(e) for e in range(1, 401)]
    buried = sum(s.startswith("bury") for s in scenes)
    assert 160 <= buried <= 240 and buried + sum(s.startswith("leave") for s in scenes) == 400


def test_an_unanswered_prompt_pauses_the_session(workspace, tmp_path):
    session, bus, run, trainer = _session(
        workspace,
        tmp_path,
        task="targeted-pick",
        steps=2,
        scene_every=1,
        options=SessionOptions(operator="console", prompt_timeout_s=0.2),
    )

    def react(e):
        if isinstance(e, SessionEvent) and e.state is State.PAUSED:
            session.send(Command("reset-done"))

    seen = Collector(react)
    bus.subscribe(seen, "test")
    session.run()
    bus.close()
    texts = [e.text for e in seen.events if isinstance(e, SessionEvent)]
    assert any("no answer to the reset prompt within 0 s: session paused" in t for t in texts)
    assert trainer.step_count == 2


class _StopsMidPick:
    """A cell whose main arm reports a protective stop on the 3rd pick."""

    def __init__(self, pick, fail_on):
        self.pick, self.count, self.fail_on = pick, 0, fail_on

    def __call__(self, pose):
        self.count += 1
        if self.count == self.fail_on:
            raise RobotError("protective stop during the pick: clear the cell, then resume")
        return self.pick(pose)


@pytest.mark.parametrize("interactive", [False, True])
def test_a_fault_checkpoints_and_waits_or_ends(workspace, tmp_path, interactive):
    session, bus, run, trainer = _session(
        workspace, tmp_path, steps=5, options=SessionOptions(interactive=interactive)
    )
    arm = trainer.cell.main_arm
    arm.pick = _StopsMidPick(arm.pick, 3)

    def react(e):
        if isinstance(e, SessionEvent) and e.state is State.FAULTED:
            session.send(Command("resume"))

    seen = Collector(react)
    bus.subscribe(seen, "test")
    if interactive:
        assert session.run() is State.STOPPED
        assert trainer.step_count == 5  # retried after the operator's resume
    else:
        with pytest.raises(RobotError, match="protective stop"):
            session.run()
        assert trainer.step_count == 2 and run.checkpoint_files()[-1].name == "main_0000002.pt"
    bus.close()
    faults = [e for e in seen.events if isinstance(e, SessionEvent) and e.kind == "fault"]
    assert len(faults) == 1 and faults[0].state is State.FAULTED


def test_recording_holds_one_entry_per_step_and_the_events(workspace, tmp_path):
    from app.session.playback import read_chunks
    from app.session.recording import Recorder

    session, bus, run, trainer = _session(workspace, tmp_path, steps=5)
    recorder = Recorder(run.recording_path, "test", "block-pick")
    bus.subscribe(recorder, "recorder")
    session.run()
    bus.close()
    recorder.close()
    rows, events = {}, []
    for chunk in read_chunks(run.recording_path):
        rows[chunk.entity_path] = rows.get(chunk.entity_path, 0) + chunk.num_rows
        if chunk.entity_path == "/events":
            events += chunk.to_record_batch().column("TextLog:text").to_pylist()
    assert rows["/step"] == 5 and rows["/scene/heightmap"] == 5 and rows["/scene/q1"] == 5
    assert rows["/confidence/V_main"] == 5
    texts = [t[0] if isinstance(t, list) else t for t in events]
    assert any("session finished" in t for t in texts) and any(
        "session running" in t for t in texts
    )


_RECORD_THEN_DIE = """
import os, signal, sys
from pathlib import Path
import numpy as np
from app.events import StepEvent
from app.session.recording import Recorder
rec = Recorder(Path(sys.argv[1]), "killed", "block-pick")
for i in range(1, int(sys.argv[2]) + 1):
    rec(StepEvent(step=i, episode=i, stage="main", policy="main", primitive="pick", pixel=(3, 4),
        rotation_bin=0, reward=1.0, success=i % 2 == 0, explored=False, epsilon=0.5, value=0.5,
        main_value=0.5, sigma=0.5, losses={}, compute_ms=1.0, motion_ms=1.0, rolling_success=0.5,
        fault=None, heightmap=np.zeros((16, 16), np.float32), q1_map=np.ones((16, 16))))
rec.rec.flush()  # what the batcher's 200 ms tick writes in a session
os.kill(os.getpid(), signal.SIGKILL)
"""


def test_review_reads_the_recording_a_kill_9_left_and_the_resumed_one(tmp_path):
    """A killed session's file ends without rerun's footer (it is written at close); the
    resumed session's session-2.rrd follows. `review` reads both."""
    from app.session.playback import recordings_of, summarise
    from app.session.recording import Recorder, next_recording_path

    env = {**os.environ, "PYTHONPATH": str(REPO)}
    path = next_recording_path(tmp_path)
    died = subprocess.run(
        [sys.executable, "-c", _RECORD_THEN_DIE, str(path), "6"], env=env, timeout=120
    )
    assert died.returncode == -signal.SIGKILL and path.exists()
    again = Recorder(next_recording_path(tmp_path), "resumed", "block-pick")
    again(SessionEvent("state", "session running", 0, State.RUNNING))
    again.close()
    assert [p.name for p in recordings_of(tmp_path)] == ["session.rrd", "session-2.rrd"]
    summary = summarise(tmp_path)
    assert summary.steps == 6 and summary.main_picks == 6 and summary.main_successes == 3
    assert summary.last_step == {"main": 6} and summary.events["state"] == 1


def test_the_recorded_q_map_is_blue_where_low_and_red_where_high_as_in_the_console():
    import cv2

    from app.colours import colour_map
    from app.session.recording import q_map_png

    q = np.zeros((8, 8), np.float32)
    q[:, 4:] = 1.0
    q[0, 0] = np.nan  # an untrained map's NaN draws as the low end, not as garbage
    bgr = cv2.imdecode(np.frombuffer(q_map_png(q), np.uint8), cv2.IMREAD_COLOR)
    assert bgr.shape == (8, 8, 3)
    low, high = bgr[1, 1].astype(int), bgr[1, 6].astype(int)
    assert low[0] > low[2] and high[2] > high[0]  # blue dominates low, red high
    assert (bgr[0, 0] == bgr[1, 1]).all()
    assert np.array_equal(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB), colour_map(q))  # one colour map


def _journal_count(path):
    memory = ReplayMemory()
    return ReplayJournal(path).load_into(memory).transitions if path.exists() else 0


@pytest.mark.slow
@pytest.mark.parametrize("task", ["block-pick", "drag-pick"])
def test_kill_9_then_resume_loses_no_transition(tmp_path, task):
    """Drag-Pick's main policy too: its 6-DOF grasps' (z, phi, theta) bins survive."""
    run_dir = tmp_path / "run"
    exe = Path(sys.executable).with_name("symrl-robot")
    cmd = [str(exe)] if exe.exists() else [sys.executable, "-m", "app.cli"]
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    args = [
        "train",
        task,
        "--stage",
        "main",
        "--steps",
        "24",
        "--seed",
        "6",
        "--run-dir",
        str(run_dir),
        "--no-console",
        "--no-record",
    ]
    proc = subprocess.Popen(cmd + args, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    journal = run_dir / "replay" / "main.bin"
    try:  # wait (polling the file the session writes) until it is mid-way, then kill -9
        for _ in range(6000):
            if proc.poll() is not None or _journal_count(journal) >= 9:
                break
            threading.Event().wait(0.02)
        os.kill(proc.pid, signal.SIGKILL)
    finally:
        proc.wait(30)
    before = tmp_path / "before.bin"  # what was on disk at the kill (a torn last record
    before.write_bytes(journal.read_bytes())  # is set aside when loaded)
    killed_at = _journal_count(before)
    good = before.read_bytes()
    assert 9 <= killed_at < 24, "the session ended before it could be killed"
    refused = subprocess.run(cmd + args, env=env, capture_output=True, text=True, timeout=120)
    assert refused.returncode == 1 and "already exists" in refused.stderr
    resumed = subprocess.run(
        cmd + args + ["--resume"], env=env, capture_output=True, text=True, timeout=300
    )
    assert resumed.returncode == 0, resumed.stderr
    assert f"continuing at step {killed_at} with {killed_at} stored transitions" in resumed.stdout
    assert journal.read_bytes()[: len(good)] == good  # every transition stored before the kill
    memory = ReplayMemory()
    loaded = ReplayJournal(journal).load_into(memory)
    assert loaded.transitions == 24 and loaded.counters.step == 24
    six_dof = [item.pose_bins != (0, 0, 0) for item in memory.items()]
    assert sum(six_dof) >= 20 if task == "drag-pick" else not any(six_dof)
    import csv

    with (run_dir / "metrics.csv").open() as f:
        steps = [int(r["step"]) for r in csv.DictReader(f)]
    resumed_steps = steps[steps.index(killed_at + 1, killed_at - 1 if killed_at > 1 else 0) :]
    assert resumed_steps == list(range(killed_at + 1, 25))  # counters continue
    assert RunDir.open(run_dir).checkpoint_files()[-1].name == "main_0000024.pt"
