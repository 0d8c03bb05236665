"""What the supervisor publishes (one StepEvent per primitive, SessionEvents for the rest)
and what it accepts back (Commands). The console and the recorder import only this module.

The bus hands each subscriber its events on its own queue: `publish` never blocks and never
runs a subscriber's code on the control loop's thread.
"""

from __future__ import annotations

import enum
import math
import os
import queue
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np


class State(str, enum.Enum):
    IDLE = "idle"
    RUNNING = "running"
    PAUSED = "paused"
    AWAITING_OPERATOR = "awaiting-operator"
    FAULTED = "faulted"
    STOPPING = "stopping"
    STOPPED = "stopped"


# An update's losses as charted (key, label, colour); Q3-Q5 only a 6-DOF main has
LOSSES = (
    ("loss_q1", "loss Q1", "#9467bd"),
    ("loss_q2", "loss Q2", "#8c564b"),
    ("loss_q3", "loss Q3 (z)", "#17becf"),
    ("loss_q4", "loss Q4 (phi)", "#bcbd22"),
    ("loss_q5", "loss Q5 (theta)", "#e377c2"),
)


@dataclass(frozen=True)
class StepEvent:
    """One primitive: what the terminal, metrics.csv, the console and the recording show."""

    step: int
    episode: int
    stage: str  # "main" (stage 1) or "support" (stage 2; its main picks included)
    policy: str  # which policy acted
    primitive: str
    pixel: tuple[int, int]
    rotation_bin: int  # psi's bin of a grasping primitive
    reward: float
    success: bool
    explored: bool
    epsilon: float
    value: float  # the acting policy's max Q
    main_value: float  # V^M(s) of the scene it acted on
    sigma: float
    losses: dict[str, float]
    compute_ms: float  # action selection and the learner's hand-off: the critical path
    motion_ms: float  # the primitive and the reset on the cell
    rolling_success: float
    fault: str | None
    level: int = 0  # a planar primitive's level (Targeted-Pick's skim: 1)
    # a 6-DOF grasp's fingertip height (m) and tilts (rad) as executed; None: top-down
    grasp_6dof: tuple[float, float, float] | None = None
    heightmap: np.ndarray | None = field(default=None, repr=False, compare=False)
    q1_map: np.ndarray | None = field(default=None, repr=False, compare=False)
    q2: np.ndarray | None = field(default=None, repr=False, compare=False)
    wall_time: float = field(default_factory=time.time, compare=False)

    def as_row(self) -> dict:
        return {
            "stage": self.stage,
            "step": self.step,
            "episode": self.episode,
            "wall_time_s": round(self.wall_time, 3),
            "policy": self.policy,
            "primitive": self.primitive,
            "row": self.pixel[0],
            "col": self.pixel[1],
            "rotation_bin": self.rotation_bin,
            "level": self.level,
            "reward": round(self.reward, 5),
            "success": int(self.success),
            "explored": int(self.explored),
            "epsilon": round(self.epsilon, 4),
            "value": round(self.value, 4),
            "main_value": round(self.main_value, 4),
            "sigma": self.sigma,
            "loss_q1": round(self.losses.get("loss_q1", math.nan), 5),
            "loss_q2": round(self.losses.get("loss_q2", math.nan), 5),
            "compute_ms": round(self.compute_ms, 2),
            "motion_ms": round(self.motion_ms, 2),
            "rolling_success": round(self.rolling_success, 4),
            "fault": self.fault or "",
            **(
                {}
                if self.grasp_6dof is None
                else {
                    "tip_z_m": round(self.grasp_6dof[0], 4),
                    "phi_deg": round(math.degrees(self.grasp_6dof[1]), 2),
                    "theta_deg": round(math.degrees(self.grasp_6dof[2]), 2),
                }
            ),
            **{  # a 6-DOF main's z and tilt heads (learning.six_dof), the last update's
                k: round(self.losses[k], 5) for k, _, _ in LOSSES[2:] if k in self.losses
            },
        }

    def grasp_text(self) -> str:
        """The chosen z and tilts of a 6-DOF grasp, for the console and the recording."""
        if self.grasp_6dof is None:
            return ""
        z, phi, theta = self.grasp_6dof
        return (
            f"6-DOF grasp: tips at z {z * 100:.1f} cm, phi {math.degrees(phi):+.1f} deg, "
            f"theta {math.degrees(theta):+.1f} deg"
        )


@dataclass(frozen=True)
class SessionEvent:
    """Everything that is not a step: state changes, resets, prompts, faults, operator acts."""

    # "state" | "prompt" | "prompt-answered" | "reset" | "fault" | "operator" | "info" |
    # "stage" (why a stage ended) | "evidence" (what a stage did on it, mid-stage) | "refused"
    kind: str
    text: str
    step: int
    state: State | None = None
    image: np.ndarray | None = field(default=None, repr=False, compare=False)  # a prompt's
    #                                                  last side-camera frame (RGB)
    wall_time: float = field(default_factory=time.time, compare=False)


@dataclass(frozen=True)
class Command:
    """What an operator asks: from the console, the terminal (Ctrl-C) or the auto-operator."""

    kind: str  # "start" | "pause" | "resume" | "stop" | "reset-done" | "relabel" | "sigma"
    value: float | None = None  # relabel: 1 success / 0 failure; sigma: the new threshold
    source: str = "console"
    step: int | None = None  # relabel: the step and episode of the pick it corrects (the
    episode: int | None = None  # one the operator saw; the loop may have moved on)

    KINDS = ("start", "pause", "resume", "stop", "reset-done", "relabel", "sigma")

    def __post_init__(self) -> None:
        if self.kind not in self.KINDS:
            raise ValueError(f"unknown command {self.kind!r}; one of: {', '.join(self.KINDS)}")


Event = StepEvent | SessionEvent


class EventBus:
    """Fan-out to subscribers, each with a bounded queue drained by its own thread.

    A subscriber that falls behind loses its oldest events (counted in `dropped`), never
    slows the publisher. The recorder's queue is deep enough that this does not happen in
    practice; the console keeps only the latest image anyway.
    """

    def __init__(self) -> None:
        self._subs: list[_Subscriber] = []

    def subscribe(
        self, handler: Callable[[Event], None], name: str, maxsize: int = 10_000
    ) -> _Subscriber:
        sub = _Subscriber(handler, name, maxsize)
        self._subs.append(sub)
        sub.start()
        return sub

    def publish(self, event: Event) -> None:
        for sub in self._subs:
            sub.offer(event)

    def close(self, timeout_s: float = 30.0) -> None:
        """Deliver what is queued, then stop the subscriber threads."""
        for sub in self._subs:
            sub.finish(timeout_s)
        self._subs.clear()


def lower_thread_priority(increment: int = 10) -> None:
    """Nice the calling thread (Linux: a thread is a schedulable task): on two shared cores
    the console and the recorder then take only the CPU the loop and the learner leave."""
    try:
        os.setpriority(
            os.PRIO_PROCESS,
            threading.get_native_id(),
            os.getpriority(os.PRIO_PROCESS, threading.get_native_id()) + increment,
        )
    except (AttributeError, OSError):  # not Linux: the threads keep the process's priority
        pass


class _Subscriber(threading.Thread):
    _END = object()

    def __init__(self, handler: Callable[[Event], None], name: str, maxsize: int) -> None:
        super().__init__(name=f"events-{name}", daemon=True)
        self.handler = handler
        self.queue: queue.Queue = queue.Queue(maxsize)
        self.dropped = 0
        self.errors: list[str] = []

    def offer(self, event: Event) -> None:
        while True:
            try:
                self.queue.put_nowait(event)
                return
            except queue.Full:
                try:
                    self.queue.get_nowait()
                    self.dropped += 1
                except queue.Empty:
                    pass

    def run(self) -> None:
        lower_thread_priority()
        while (event := self.queue.get()) is not self._END:
            try:
                self.handler(event)
            except Exception as exc:  # a broken subscriber must not take the session down
                if len(self.errors) < 10:
                    self.errors.append(f"{type(exc).__name__}: {exc}")

    def finish(self, timeout_s: float) -> None:
        self.queue.put(self._END)
        self.join(timeout_s)
