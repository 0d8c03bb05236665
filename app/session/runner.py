"""One training session: the state machine around the trainers, on the thread that owns
the cell.

    idle -> running <-> paused -> stopping -> stopped,  plus awaiting-operator and faulted

Commands (console, terminal Ctrl-C, the automatic operator) arrive on a queue and are acted
on between primitives: a stop lets the current primitive finish, checkpoints, sends the arm
home and ends the session. Each primitive is published once on the bus (console, recorder);
state changes, prompts, faults and operator actions are published as SessionEvents.
"""

from __future__ import annotations

import queue
import time
from collections.abc import Callable
from dataclasses import dataclass

from app.events import Command, EventBus, SessionEvent, State, StepEvent
from app.training.evidence import MainNotLearnt
from app.training.stage import StopRequested
from app.training.supervisor import MainPolicyTrainer, SupportTrainer
from robot.interfaces import Cell
from robot.types import RobotError

Trainer = MainPolicyTrainer | SupportTrainer


@dataclass(frozen=True)
class SessionOptions:
    operator: str = "auto"  # "auto": the sim's automatic operator answers prompts; "console"
    prompt_timeout_s: float = 300.0  # an unanswered prompt pauses the session
    wait_for_start: bool = False  # stay idle until a start command
    interactive: bool = False  # faults wait for the operator (console) instead of ending


class Session:
    def __init__(
        self,
        cell: Cell,
        trainers: list[Trainer],
        bus: EventBus,
        options: SessionOptions = SessionOptions(),
    ) -> None:
        self.cell = cell
        self.trainers = trainers
        self.bus = bus
        self.options = options
        self.commands: queue.Queue[Command] = queue.Queue()
        self.state = State.IDLE
        self.current: Trainer | None = None
        self.refused: str | None = None  # the gate's line, when stage 2 refused its main policy
        for t in trainers:
            t.set_request_scene(self._request_scene)

    # -- called from any thread ---------------------------------------------------------------
    def send(self, command: Command) -> None:
        self.commands.put(command)

    # -- the session, on the cell's thread ------------------------------------------------------
    def run(self) -> State:
        """Runs every stage to its end or until stopped; returns the final state. A fault
        that the operator cannot answer (no console) is re-raised after the checkpoint."""
        try:
            self._set(State.IDLE, "session ready")
            if self.options.wait_for_start:
                self._wait_for({"start"})
            self._set(State.RUNNING, "session running")
            for trainer in self.trainers:
                self.current = trainer
                self._run_stage(trainer)
        except StopRequested:
            pass
        except MainNotLearnt as exc:  # the gate: the session ends here, saying why
            self.refused = str(exc)
            self._publish(SessionEvent("refused", self.refused, self._step()))
        finally:
            self._shutdown()
        return self.state

    def _run_stage(self, trainer: Trainer) -> None:
        for warning in trainer.prepare():  # not a fault: nothing at the cell to clear
            self._publish(SessionEvent("info", warning, self._step()))
        while True:
            try:
                trainer.train(self._on_step)
                if hasattr(trainer, "end_report"):  # a learning stage: why it ended
                    self._publish(SessionEvent("stage", trainer.end_report(), self._step()))
                return
            except RobotError as exc:
                self._set(State.FAULTED, f"{exc}", kind="fault")
                if not self.options.interactive:
                    raise  # the shutdown checkpoints
                trainer.checkpoint()  # the operator may end the process instead of answering
                self._wait_for({"resume"})  # then retry the stage
                self._set(State.RUNNING, "resumed after the fault")

    def _shutdown(self) -> None:
        self._set(State.STOPPING, "checkpointing and sending the arm home")
        for trainer in self.trainers:
            try:
                # VPG-Equi's supporting policy may not have acted yet while its main did
                if trainer.step_count or getattr(trainer, "primitives", 0):
                    trainer.checkpoint()
            finally:
                trainer.close()
        try:
            self.cell.support_arm.home()
        except RobotError as exc:
            self._publish(SessionEvent("fault", f"homing at stop failed: {exc}", self._step()))
        finished = all(t.done for t in self.trainers)
        self._set(State.STOPPED, "session finished" if finished else "session stopped")

    def _on_step(self, event: StepEvent) -> None:
        self.bus.publish(event)
        # learning stages say what they did on their evidence; eval and production stages don't
        for notice in getattr(self.current, "take_notices", list)():
            self._publish(SessionEvent("evidence", notice, self._step()))
        self._poll()

    def _poll(self) -> None:
        while True:
            try:
                command = self.commands.get_nowait()
            except queue.Empty:
                return
            self._handle(command)

    def _handle(self, command: Command) -> None:
        """Applies one command; raises StopRequested on stop."""
        kind = command.kind
        if kind == "stop":
            self._publish(SessionEvent("operator", f"stop ({command.source})", self._step()))
            raise StopRequested
        if kind == "pause" and self.state is State.RUNNING:
            self._set(State.PAUSED, f"paused ({command.source})")
            self._wait_for({"resume"})
            self._set(State.RUNNING, "resumed")
        elif kind == "relabel" and self.current is not None:
            try:
                if command.step is None or command.episode is None:
                    raise IndexError("the relabel names no step")
                text = self.current.relabel(command.step, command.episode, bool(command.value))
            except IndexError as exc:
                text = f"relabel refused: {exc}"
            self._publish(SessionEvent("operator", text, self._step()))
        elif kind == "sigma" and command.value is not None:
            text = f"sigma set to {command.value:.2f}"
            try:
                for t in self.trainers:
                    if isinstance(t, SupportTrainer):
                        t.set_sigma(float(command.value))
            except ValueError as exc:
                text = f"sigma refused: {exc}"
            self._publish(SessionEvent("operator", text, self._step()))

    def _wait_for(self, kinds: set[str]) -> None:
        """Blocks (not running) until a command of `kinds`; stop raises StopRequested."""
        while True:
            command = self.commands.get()
            if command.kind in kinds:
                return
            if command.kind == "pause":
                continue  # already not running
            self._handle(command)

    def _request_scene(self, instruction: str) -> None:
        """A reset prompt: the operator sets up a scene and confirms; the automatic operator
        (sim) confirms at once and the mock cell builds the scene. Unanswered within the
        timeout, the session pauses until it is answered."""
        image = None
        if self.options.operator == "console":  # what the operator looks at: the side camera
            try:
                image = self.cell.side_camera.capture()
            except RobotError:
                image = None
        self.state = State.AWAITING_OPERATOR
        self._publish(SessionEvent("prompt", instruction, self._step(), self.state, image))
        asked = time.monotonic()
        if self.options.operator == "auto":
            self.send(Command("reset-done", source="auto-operator"))
        deadline = time.monotonic() + self.options.prompt_timeout_s
        timed_out = False
        while True:
            timeout = None if timed_out else max(0.0, deadline - time.monotonic())
            try:
                command = self.commands.get(timeout=timeout)
            except queue.Empty:
                timed_out = True
                self._set(
                    State.PAUSED,
                    f"no answer to the reset prompt within "
                    f"{self.options.prompt_timeout_s:.0f} s: session paused",
                    kind="prompt",
                )
                continue
            if command.kind == "reset-done":
                break
            if command.kind in ("pause", "resume"):
                continue  # the prompt stays open; it is the reset that unblocks
            self._handle(command)
        self.cell.request_scene(instruction)
        self._set(
            State.RUNNING,
            f"scene confirmed ({command.source}) after "
            f"{time.monotonic() - asked:.1f} s: {instruction}",
            kind="prompt-answered",
        )

    # -- publishing ------------------------------------------------------------------------------
    def _step(self) -> int:
        return 0 if self.current is None else self.current.step_count

    def _set(self, state: State, text: str, kind: str = "state") -> None:
        self.state = state
        self._publish(SessionEvent(kind, text, self._step(), state))

    def _publish(self, event: SessionEvent) -> None:
        self.bus.publish(event)


def send_stop_on_interrupt(session: Session, say: Callable[[str], None]):
    """A SIGINT handler: the first Ctrl-C asks for a clean stop, the second aborts."""
    import signal

    def handler(signum, frame):
        if getattr(handler, "fired", False):
            raise KeyboardInterrupt
        handler.fired = True
        say("stopping after this primitive: checkpoint, arm home (Ctrl-C again to abort)")
        session.send(Command("stop", source="terminal"))

    return signal.signal(signal.SIGINT, handler)
