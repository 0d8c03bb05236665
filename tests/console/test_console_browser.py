"""The operator console in a real headless browser (Debian chromium driven by playwright;
no downloaded browser): it loads offline, the Q-map follows the steps, confirm answers a reset
prompt, pause stops the steps, stop ends the session."""

import dataclasses
import math
import os
import re
import shutil
import threading

import pytest

from app.domains.backends import make_cell
from app.domains.tasks import get_task
from app.events import EventBus, State, StepEvent
from app.session.runner import Session, SessionOptions
from app.storage.runs import RunConfig, RunDir
from app.training.supervisor import MainPolicyTrainer
from learning.agent import ASRAgent

CHROMIUM = shutil.which("chromium") or "/usr/bin/chromium"
REQUIRED = os.environ.get("SYMRL_REQUIRE_BROWSER") == "1"  # CI: a missing browser fails
try:
    from playwright.sync_api import sync_playwright
except ImportError:  # pragma: no cover
    sync_playwright = None

pytestmark = [
    pytest.mark.skipif(
        not REQUIRED and (sync_playwright is None or not os.path.exists(CHROMIUM)),
        reason="needs playwright and Debian's chromium (apt install chromium)",
    ),
    pytest.mark.slow,  # a real browser: left out of the quick loop (-m "not slow")
]

ARGS = [
    "--headless=new",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-background-networking",
    "--disable-component-update",
    "--no-first-run",
]


def _wait(predicate, timeout_s=60.0):
    done = threading.Event()
    for _ in range(int(timeout_s / 0.05)):
        if predicate():
            return
        done.wait(0.05)
    raise AssertionError("condition not reached in time")


def end_session(thread, session, bus, console, cell) -> None:
    """Stop a session that a failed test left running, then release what it held."""
    if thread.is_alive():
        from app.events import Command

        session.send(Command("stop"))
        thread.join(60)
    bus.close()
    console.close()
    cell.close()


def test_console_drives_a_session(workspace, tmp_path):
    from console.server import Console

    spec = dataclasses.replace(get_task("targeted-pick"), scene_every=3)
    config = RunConfig(task=spec.name, seed=8, steps=200, stages=("main",), train_start=2)
    run = RunDir.create(tmp_path / "run", config)
    cell = make_cell("sim", workspace, spec, 8)
    trainer = MainPolicyTrainer(config, spec, cell, ASRAgent(config.agent, seed=8), run)
    bus = EventBus()
    session = Session(cell, [trainer], bus, SessionOptions(operator="console", interactive=True))
    console = Console(session.send, spec.name, spec.sigma, port=8765)
    bus.subscribe(console, "console", maxsize=256)
    steps = []
    bus.subscribe(lambda e: steps.append(e) if isinstance(e, StepEvent) else None, "count")
    thread = threading.Thread(target=session.run, daemon=True)
    hosts = set()
    try:
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=CHROMIUM, args=ARGS)
            page = browser.new_page()
            page.on(
                "request",
                lambda r: hosts.add(
                    r.url.split("/")[2]
                    if "://" in r.url and not r.url.startswith(("data:", "blob:"))
                    else "local"
                ),
            )
            page.goto(console.url)
            page.get_by_text("state:").first.wait_for(timeout=30_000)
            thread.start()

            def qmap_src():
                return page.eval_on_selector_all(
                    "img", "els => els.filter(e => e.src.startsWith('blob:')).map(e => e.src)"
                )

            # episode 3 asks the operator for a fresh scene: the modal blocks the supervisor
            confirm = page.get_by_role("button", name="Scene is ready: confirm")
            confirm.wait_for(timeout=60_000)
            page.get_by_text(re.compile("bury the target|leave the target free")).first.wait_for()
            page.get_by_text("side camera, last frame").first.wait_for()
            assert session.state is State.AWAITING_OPERATOR
            held = len(steps)
            thread.join(0.5)
            assert len(steps) == held
            _wait(lambda: len(qmap_src()) >= 1)
            at_prompt = qmap_src()
            confirm.click()
            _wait(lambda: len(steps) > held)
            # Pause at once: three episodes on, the next scene prompt would block the button
            # (a loaded machine renders slower than the sim steps)
            page.get_by_role("button", name="Pause").click()
            _wait(lambda: session.state is State.PAUSED)
            thread.join(0.5)  # the step published just before the pause reaches `steps` late
            paused_at = len(steps)
            thread.join(1.0)
            assert len(steps) == paused_at and thread.is_alive()
            _wait(lambda: qmap_src() != at_prompt)  # the Q-map image follows the steps
            page.get_by_text("state: paused").first.wait_for(timeout=10_000)
            page.get_by_role("button", name="Stop").click()
            thread.join(60)
            assert not thread.is_alive() and session.state is State.STOPPED
            browser.close()
    finally:
        end_session(thread, session, bus, console, cell)
    assert hosts <= {f"127.0.0.1:{console.port}", "local"}, hosts  # nothing from the network
    assert console.renders <= len(steps) + 5


def test_a_console_with_a_token_refuses_a_browser_without_it():
    """Bound beyond loopback the console needs its token (here forced on 127.0.0.1): the
    printed URL opens it, the bare address gets 403, and the refusal is logged."""
    from console.server import Console

    logged = []
    console = Console(
        lambda command: None, "block-push", 0.5, port=8767, token="s3cret", log=logged.append
    )
    try:
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=CHROMIUM, args=ARGS)
            stranger = browser.new_context().new_page()
            response = stranger.goto(f"http://127.0.0.1:{console.port}/")
            assert response.status == 403 and "token" in stranger.content()
            operator = browser.new_context().new_page()
            operator.goto(console.url)  # http://127.0.0.1:PORT/?token=s3cret
            operator.get_by_text("state: idle").first.wait_for(timeout=30_000)
            assert "token=" not in operator.url  # the token went into a cookie
            operator.get_by_role("button", name="Stop").wait_for(timeout=10_000)
            browser.close()
    finally:
        console.close()
    assert logged and "refused a connection from 127.0.0.1" in logged[0]


def test_the_console_states_a_6dof_grasp_s_z_and_tilts():
    """Drag-Pick's main policy: the Q1 map as for every grasp, and the chosen z and tilts
    written under the status line."""
    import numpy as np

    from console.server import Console

    console = Console(lambda command: None, "drag-pick", 0.6, port=8768)
    hm = np.zeros((128, 128), np.float32)
    hm[60:70, 60:70] = 0.04
    event = StepEvent(
        step=3,
        episode=2,
        stage="main",
        policy="main",
        primitive="pick",
        pixel=(64, 64),
        rotation_bin=5,
        reward=1.0,
        success=True,
        explored=False,
        epsilon=0.1,
        value=0.7,
        main_value=0.7,
        sigma=0.6,
        losses={f"loss_q{k}": 0.1 * k for k in range(1, 6)},
        compute_ms=20.0,
        motion_ms=900.0,
        rolling_success=0.5,
        fault=None,
        heightmap=hm,
        q1_map=hm,
        q2=np.zeros(16, np.float32),
        grasp_6dof=(0.031, math.radians(5.6), math.radians(-9.4)),
    )
    try:
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=CHROMIUM, args=ARGS)
            page = browser.new_page()
            page.goto(console.url)
            page.get_by_text("state: idle").first.wait_for(timeout=30_000)
            console(event)
            page.get_by_text(
                "6-DOF grasp: tips at z 3.1 cm, phi +5.6 deg, theta -9.4 deg"
            ).first.wait_for(timeout=30_000)
            # the losses chart names the z and tilt heads beside Q1 and Q2
            losses = page.get_by_text("loss Q5 (theta)").first
            losses.wait_for(timeout=30_000)
            assert losses.is_visible() and "phi +5.6 deg" in page.content()
            browser.close()
    finally:
        console.close()


def test_the_console_says_why_a_stage_ended_and_that_stage_2_was_refused():
    """The stopping rule's line under the status, and the gate's banner, which stays up
    through the stop that follows."""
    from app.events import SessionEvent
    from console.server import Console

    console = Console(lambda command: None, "block-pick", 0.5, port=8769)
    ended = "stage 1 (main) reached its cap of 5 steps: 3 greedy picks, fewer than the 100"
    refused = "the main policy in runs/x has not learnt (3 greedy picks); try another --seed"
    again = "stage 1 explores again from step 3 (epsilon 0.50): no better than chance"
    try:
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=CHROMIUM, args=ARGS)
            page = browser.new_page()
            page.goto(console.url)
            page.get_by_text("state: idle").first.wait_for(timeout=30_000)
            console(SessionEvent("evidence", again, 3))
            note = page.get_by_text(f"Evidence. {again}").first
            note.wait_for(timeout=30_000)
            assert note.is_visible()
            console(SessionEvent("stage", ended, 5))
            console(SessionEvent("refused", refused, 5))
            console(SessionEvent("state", "session stopped", 5, State.STOPPED))
            page.get_by_text(f"Stage ended. {ended}").first.wait_for(timeout=30_000)
            banner = page.get_by_text(f"Stage 2 not started: {refused}").first
            banner.wait_for(timeout=30_000)
            assert banner.is_visible() and console.ui.banner.visible
            browser.close()
    finally:
        console.close()
