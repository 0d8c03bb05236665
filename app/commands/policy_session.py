"""What `eval` and `run` share: where a session of trained policies shows itself
(`ConsoleOptions`) and the wiring around it (`run_session`: console, recording, terminal)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from app.commands.common import Wiring, resolve_operator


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
