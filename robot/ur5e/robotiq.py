"""Robotiq 2F-140 through the Robotiq URCap's socket (robot_ip:63352).

Requests are ASCII lines: `SET ACT 1`, `SET GTO 1`, `SET POS n SPE n FOR n` (0-255) answer
`ack`; `GET VAR` answers `VAR n`. The URCap's replies carry no terminator (its own URScript
reads the ack as exactly 3 bytes), so a reply is whatever one request got back, with or
without trailing whitespace: it is complete when it has the shape of an answer and nothing
more arrives for a moment.

The registers are the gripper's (2F-140 instruction manual, "Robot input registers"):
`STA` 0 reset / 1 activating / 3 active; `OBJ` 0 moving, 1 / 2 stopped on an object while
opening / closing, 3 at the requested position; `PRE` echoes the registered position
request, and until it does `OBJ` still describes the previous move; `FLT` a fault code.
The gripper is driven here, never by URScript (that would interrupt the RTDE control
script). Every read has a timeout; a dropped connection is re-opened once per command.
"""

from __future__ import annotations

import re
import select
import socket
import time
from collections.abc import Callable

from robot.interfaces import Gripper
from robot.types import RobotError

STROKE_M = 0.140  # 2F-140: position 0 = open 140 mm, 255 = closed
SETTLE_S = 0.01  # a reply that may still grow (`POS 1` of `POS 128`) is waited on this long
_ANSWER = re.compile(rb"^(ack|[A-Z]{3} -?\d+|\?)\s*$")

# gFLT, from the 2F-140 instruction manual's fault-status table
FAULTS = {
    5: "action delayed: the activation must complete first",
    7: "the activation bit must be set before an action",
    8: "maximum operating temperature exceeded (let it cool)",
    9: "no communication for at least 1 s",
    10: "under the minimum operating voltage",
    11: "automatic release in progress",
    12: "internal fault (contact Robotiq support)",
    13: "activation fault: check that nothing blocks the fingers",
    14: "overcurrent triggered",
    15: "automatic release completed",
}


class GripperError(RobotError):
    """The gripper did not answer or reported a fault; the message says what to check."""


def width_to_position(width_m: float) -> int:
    return int(round(255 * (1.0 - min(max(width_m, 0.0), STROKE_M) / STROKE_M)))


def position_to_width(position: int) -> float:
    return STROKE_M * (1.0 - min(max(position, 0), 255) / 255)


def describe_fault(code: int) -> str:
    return f"fault {code:#04x}: {FAULTS.get(code, 'unknown fault code')}"


class RobotiqGripper(Gripper):
    max_width_m = STROKE_M

    def __init__(
        self,
        host: str,
        port: int = 63352,
        speed: int = 255,
        force: int = 100,
        timeout_s: float = 5.0,
        sleep: Callable[[float], None] = time.sleep,
    ) -> None:
        self.host, self.port = host, port
        self.speed, self.force = speed, force
        self.timeout_s = timeout_s
        self.sleep = sleep
        self._sock: socket.socket | None = None

    # -- the request / reply protocol -------------------------------------------------------------
    def connect(self) -> None:
        self.close()
        try:
            self._sock = socket.create_connection((self.host, self.port), timeout=self.timeout_s)
        except OSError as exc:
            raise GripperError(
                f"no Robotiq gripper at {self.host}:{self.port} ({exc}); is the "
                "Robotiq URCap installed and the gripper powered?"
            ) from None
        self._sock.settimeout(self.timeout_s)

    def close(self) -> None:
        if self._sock is not None:
            try:
                self._sock.close()
            finally:
                self._sock = None

    def _exchange(self, line: str) -> str:
        if self._sock is None:
            self.connect()
        assert self._sock is not None
        self._sock.sendall(line.encode() + b"\n")
        reply = self._recv()  # blocks up to the timeout for the first bytes
        while True:
            complete = _ANSWER.match(reply) is not None
            if complete and (
                reply.startswith(b"ack") or reply[-1:].isspace() or len(reply.split()[-1]) >= 3
            ):
                break  # nothing can follow: "ack", a terminated line, three digits
            # a number that may still grow, or a reply cut by the network: wait a moment
            ready, _, _ = select.select(
                [self._sock], [], [], SETTLE_S if complete else self.timeout_s
            )
            if not ready:
                if complete:
                    break
                raise TimeoutError()
            reply += self._recv()
        return reply.decode(errors="replace").strip()

    def _recv(self) -> bytes:
        assert self._sock is not None
        chunk = self._sock.recv(1024)
        if not chunk:
            raise ConnectionResetError("the gripper closed the connection")
        return chunk

    def command(self, line: str) -> str:
        """One request and its reply, re-connecting once if the connection dropped."""
        for attempt in (1, 2):
            try:
                return self._exchange(line)
            except TimeoutError:
                self.close()
                raise GripperError(
                    f"the gripper did not answer {line!r} within {self.timeout_s:.1f} s"
                ) from None
            except OSError:
                self.close()
                if attempt == 2:
                    raise GripperError(
                        f"lost the gripper connection at {self.host}:{self.port} "
                        f"during {line!r} (re-connected once)"
                    ) from None
        raise AssertionError("unreachable")

    def _set(self, line: str) -> None:
        answer = self.command(line)
        if answer != "ack":
            raise GripperError(f"the gripper answered {answer!r} to {line!r}")

    def get(self, var: str) -> int:
        answer = self.command(f"GET {var}")
        parts = answer.split()
        if len(parts) != 2 or parts[0] != var or not parts[1].lstrip("-").isdigit():
            raise GripperError(f"unexpected answer {answer!r} to GET {var}")
        return int(parts[1])

    # -- operations -------------------------------------------------------------------------------
    def activate(self) -> None:
        """Active and fault-free, or reset and re-activated as the URCap does it (ACT 0 until
        STA reads 0, then ACT 1 until STA reads 3); a fault that remains is an error."""
        if self.get("STA") == 3 and self.get("FLT") == 0:
            return
        self._set("SET ACT 0")
        self._wait(lambda: self.get("STA") == 0, "the reset before activation")
        self._set("SET ACT 1")
        self._wait(lambda: self.get("STA") == 3, "activation")
        fault = self.get("FLT")
        if fault:
            raise GripperError(f"the gripper activated with {describe_fault(fault)}")

    def move(self, width_m: float) -> int:
        """To an opening; returns the final OBJ status (1 / 2: stopped on an object). Waits
        until the gripper echoes the request (PRE), then until the fingers stopped (OBJ)."""
        position = width_to_position(width_m)
        self._set(f"SET POS {position} SPE {self.speed} FOR {self.force}")
        self._set("SET GTO 1")
        what = f"the move to {width_m * 1000:.0f} mm"
        self._wait(lambda: self.get("PRE") == position, f"registering {what}")
        status = {}

        def stopped() -> bool:
            status["obj"] = self.get("OBJ")
            return status["obj"] != 0

        self._wait(stopped, what)
        return status["obj"]

    def open(self) -> int:
        return self.move(STROKE_M)

    def close_jaws(self) -> int:
        return self.move(0.0)

    def _wait(self, done: Callable[[], bool], what: str, poll_s: float = 0.01) -> None:
        deadline = time.monotonic() + self.timeout_s
        while not done():
            if time.monotonic() > deadline:
                fault = self.get("FLT")
                raise GripperError(
                    f"the gripper did not finish {what} within "
                    f"{self.timeout_s:.1f} s" + (f" ({describe_fault(fault)})" if fault else "")
                )
            self.sleep(poll_s)

    # -- the HAL ----------------------------------------------------------------------------------
    def width_m(self) -> float:
        return position_to_width(self.get("POS"))

    def object_detected(self) -> bool:
        return self.get("OBJ") in (1, 2)
