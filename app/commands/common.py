"""What the commands share: the terminal, user errors, loading policies, and the wiring of a
session (event bus, console, recording, terminal view) around the control loop."""

from __future__ import annotations

import json
from pathlib import Path

from rich.console import Console
from rich.markup import escape
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

from app.domains.backends import backend_options, get_backend
from app.domains.methods import MethodError
from app.domains.tasks import TaskError
from app.experiments.manifest import SweepError
from app.session.memory import give_back_large_blocks
from app.storage.journal import JournalError
from app.storage.runs import RunConfig, RunDir, RunError
from app.training.builder import load_policy
from console.access import ConsoleError
from learning.agent import AgentConfig
from learning.device import DeviceError
from robot.types import RobotError

out = Console()
USER_ERRORS = (
    TaskError,
    RobotError,
    RunError,
    JournalError,
    ConsoleError,
    DeviceError,
    MethodError,
    SweepError,
)


def one_torch_thread() -> None:
    """The process of a session: one torch thread, and freed large blocks given back."""
    # The simulator and torch share two cores: 2 torch threads beside a busy simulator ran
    # 9-11x slower (FIELD-NOTES); one thread is unaffected.
    import torch

    torch.set_num_threads(1)
    give_back_large_blocks()


def device_option():
    """`--device`, the same on every command that runs a policy."""
    import typer

    from learning.device import DEVICE_HELP

    return typer.Option("auto", help=f"where the networks run: {DEVICE_HELP}")


def say(text: str) -> None:
    """A line for the user, printed as written (no markup, no highlighting)."""
    out.print(text, highlight=False, soft_wrap=True, markup=False)


def warn(text: str) -> None:
    out.print(f"[yellow]warning:[/] {escape(text)}", highlight=False)


def cell_options(
    config: RunConfig, backend: str | None, cell: Path | None, production: bool = False
) -> tuple[str, dict]:
    """The backend a trained policy runs on now (default: the one it was trained on) and
    its options: a real cell's file may be given anew (a policy trained in the sim)."""
    name = backend or config.backend
    if name == config.backend and cell is None:
        cell = config.backend_options.get("cell_file")
        if cell is None:
            return name, dict(config.backend_options)
    return name, backend_options(name, None if cell is None else Path(cell), production)


def load_agent(
    run: RunDir, stage: str, config: AgentConfig, seed: int, device="cpu", newest: bool = False
):
    """app.training.builder.load_policy, its warnings printed: (agent, checkpoint step)."""
    agent, step, warnings = load_policy(run, stage, config, seed, device, newest)
    for w in warnings:
        warn(w)
    return agent, step


def write_json(run_path: Path, stem: str, summary: dict) -> Path:
    path, n = run_path / f"{stem}.json", 1
    while path.exists():  # an earlier evaluation is never overwritten
        n += 1
        path = run_path / f"{stem}-{n}.json"
    path.write_text(json.dumps(summary, indent=1) + "\n")
    return path


class TerminalView:
    """Progress bars and session messages in the terminal: one more bus subscriber."""

    def __init__(
        self,
        totals: dict[str, int | None],
        task: str,
        start: dict[str, tuple[int, float]] | None = None,
    ) -> None:
        """`start`: a resumed stage's (step, epsilon), where its bar begins."""
        narrow = out.width < 110  # an 80-column terminal: shorter names, no elapsed time
        columns = [
            TextColumn("[bold]{task.description}"),
            BarColumn(bar_width=10 if narrow else 30),
            TextColumn("{task.completed}/{task.fields[shown_total]} {task.fields[unit]}"),
            TextColumn("success {task.fields[success]:.2f}"),
            TextColumn("eps {task.fields[eps]:.2f}"),
            TextColumn("V {task.fields[value]:.2f}"),
            TimeRemainingColumn(),
        ]
        if not narrow:
            columns.insert(-1, TimeElapsedColumn())
        self.progress = Progress(*columns, console=out, transient=False)
        start = start or {}
        self.bars = {
            stage: self.progress.add_task(
                stage if narrow else f"{task} {stage}",
                total=total,
                completed=start.get(stage, (0, 1.0))[0],
                success=0.0,
                eps=start.get(stage, (0, 1.0))[1],
                value=0.0,
                shown_total="-" if total is None else total,
                unit="steps" if stage in ("main", "support") else "episodes",
            )
            for stage, total in totals.items()
        }
        self.progress.start()

    def __call__(self, event) -> None:
        from app.events import StepEvent

        if isinstance(event, StepEvent):
            by_episode = event.stage not in ("main", "support")  # eval, run: episodes
            self.progress.update(
                self.bars[event.stage],
                completed=event.episode if by_episode else event.step,
                success=event.rolling_success,
                eps=event.epsilon,
                value=event.main_value,
            )
        elif (
            event.kind in ("prompt", "fault", "operator", "info", "stage", "evidence", "refused")
            or event.state is not None
        ):
            style = {
                "fault": "red",
                "refused": "red",
                "prompt": "yellow",
                "info": "yellow",
                "stage": "green",
                "evidence": "yellow",
            }.get(event.kind, "dim")
            state = f"[{event.state.value}] " if event.state is not None else ""
            self.progress.console.print(
                f"[{style}]{escape(state + event.text)}[/]", highlight=False
            )

    def close(self) -> None:
        self.progress.stop()


def open_console(
    send, task: str, sigma: float, host: str, port: int, token: str | None, speed_scale: float
):
    from console.server import Console

    return Console(
        send,
        task,
        sigma,
        host=host,
        port=port,
        speed_scale=speed_scale,
        token=token,
        log=lambda m: out.print(f"[yellow]{escape(m)}[/]"),
    )


def announce(view, asked_port: int, extra: str = "") -> None:
    out.print(
        f"console: {view.url}"
        + ("" if view.port == asked_port else f" (port {asked_port} was busy)")
        + extra,
        highlight=False,
        soft_wrap=True,
        markup=False,
    )
    if view.public:
        out.print(
            "[yellow]the console is reachable from the network: anyone with this URL "
            "(its token included) can drive the cell[/]"
        )


def stay_up(url: str) -> None:
    """The console stays up with the session's summary until Ctrl-C."""
    import threading

    try:  # a Ctrl-C right after the line is printed is caught too
        out.print(
            f"the console stays up at {url} with the summary; Ctrl-C to exit",
            highlight=False,
            soft_wrap=True,
            markup=False,
        )
        threading.Event().wait()
    except KeyboardInterrupt:
        pass


def resolve_operator(operator: str | None, backend: str, console: bool) -> str:
    """Who answers the session's prompts: the one asked for, else the backend's own."""
    if operator not in (None, "auto", "console"):
        raise RunError(f"unknown operator {operator!r}; choose auto or console")
    if operator == "console" and not console:
        raise RunError("--operator console needs the console (drop --no-console)")
    operator = operator or get_backend(backend).operator
    if operator == "console" and not console:
        raise RunError(
            f"--backend {backend} needs the console to answer reset prompts (drop "
            "--no-console, or pass --operator auto)"
        )
    return operator


class Wiring:
    """The event bus and its subscribers around one session: the console (which may start
    before the session exists), the recording and the terminal view; `close` ends them."""

    def __init__(self) -> None:
        from app.events import EventBus

        self.bus = EventBus()
        self.view = None
        self._asked_port = 0
        self._closers: list = []
        self._send = None  # the session's, once there is one

    def open_console(
        self, task: str, sigma: float, host: str, port: int, token: str | None, speed_scale: float
    ):
        self.view = open_console(
            lambda command: self._send(command) if self._send else None,
            task,
            sigma,
            host,
            port,
            token,
            speed_scale,
        )
        self._asked_port = port
        self._closers.append(self.view.close)
        return self.view

    def record(self, run_path: Path, run_name: str, task: str) -> None:
        from app.session.recording import Recorder, next_recording_path

        recorder = Recorder(next_recording_path(run_path), run_name, task)
        self.bus.subscribe(recorder, "recorder")
        self._closers.append(recorder.close)
        say(f"recording: {recorder.path}")

    def show_in_terminal(
        self,
        totals: dict[str, int | None],
        task: str,
        start: dict[str, tuple[int, float]] | None = None,
    ) -> None:
        terminal = TerminalView(totals, task, start)
        self.bus.subscribe(terminal, "terminal", maxsize=256)
        self._closers.insert(0, terminal.close)

    def run(self, session, hint: str = ""):
        """The session until it ends (Ctrl-C asks it to stop cleanly); its final state."""
        import signal

        from app.session.runner import send_stop_on_interrupt

        self._send = session.send
        if self.view is not None:
            self.bus.subscribe(self.view, "console", maxsize=256)
            announce(self.view, self._asked_port, hint)
        previous = send_stop_on_interrupt(session, lambda m: out.print(f"[yellow]{escape(m)}[/]"))
        try:
            return session.run()
        finally:
            signal.signal(signal.SIGINT, previous)
            self.bus.close()

    def close(self) -> None:
        self.bus.close()
        for close in self._closers:
            close()


def read_cell_file(cell: Path):
    from robot.cell_file import load_cell_file

    return load_cell_file(cell)
