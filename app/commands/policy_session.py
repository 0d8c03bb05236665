"""What `eval` and `run` share: a run's trained policies (`load_trained`), where a session of
them shows itself (`ConsoleOptions`) and the wiring around it (`run_session`: console,
recording, terminal)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from app.commands.common import Wiring, load_agent, one_torch_thread, resolve_operator
from app.storage.runs import RunDir


@dataclass(frozen=True)
class Trained:
    """A run's policies as `eval` and `run` act with them, and their checkpoints' steps."""

    main: object  # learning.agent.ASRAgent
    main_step: int
    support: object | None  # None: no supporting policy trained yet
    support_step: int | None


def load_trained(run: RunDir, where) -> Trained:
    """The main policy as the hand-over chooses it (VPG-Equi's newest), the supporting policy's
    best where one was trained, on `where`; then the session's one torch thread."""
    config = run.config()
    main, main_step = load_agent(
        run.main_policy_run(config),
        "main",
        config.agent,
        config.seed,
        where,
        config.the_method().parallel,
    )
    support = support_step = None
    if run.checkpoint_files("support"):
        support, support_step = load_agent(run, "support", config.support_agent, config.seed, where)
    one_torch_thread()
    return Trained(main, main_step, support, support_step)


@dataclass(frozen=True)
class ConsoleOptions:
    """The console and who answers the session's prompts, as the command's options give them."""

    console: bool = True
    operator: str | None = None  # auto | console; None: the backend's default
    host: str = "127.0.0.1"
    port: int = 8080
    token: str | None = None  # None: a random one when `host` is not loopback


def run_session(
    cell,
    stages: list,
    task: str,
    sigma: float,
    view: ConsoleOptions,
    backend: str,
    totals: dict[str, int | None],
    record: tuple[Path, str] | None = None,
    report=None,
) -> None:
    """`stages` as one session (no learning) with the console, the recording (`record`: its
    directory and the run's name) and the terminal; `report`: a stage whose reports become the
    session's info events."""
    from app.events import SessionEvent
    from app.session.runner import Session, SessionOptions

    operator = resolve_operator(view.operator, backend, view.console)
    wiring = Wiring()
    try:
        session = Session(
            cell, stages, wiring.bus, SessionOptions(operator=operator, interactive=view.console)
        )
        if record is not None:
            wiring.record(record[0], record[1], task)
        if view.console:
            wiring.open_console(task, sigma, view.host, view.port, view.token, cell.speed_scale)
        wiring.show_in_terminal(totals, task)
        if report is not None:
            report.report = lambda text: wiring.bus.publish(
                SessionEvent("info", text, report.step_count)
            )
        wiring.run(session)
    finally:
        wiring.close()
