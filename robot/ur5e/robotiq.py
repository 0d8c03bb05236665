"""Robotiq 2F-140 through the Robotiq URCap's socket (robot_ip:63352, ASCII lines).

`SET ACT 1`, `SET GTO 1`, `SET POS n SPE n FOR n` (0-255) answer `ack`; `GET OBJ` answers
`OBJ n`: 0 moving, 1 / 2 stopped on an object while opening / closing, 3 arrived with no
object. The gripper is driven here, never by URScript (that would interrupt the RTDE
control script). Every read has a timeout; a dropped connection is re-opened once per command.
"""

from __future__ import annotations

import socket
import time
from typing import Callable

from robot.interfaces import Gripper
from robot.types import RobotError

STROKE_M = 0.140  # 2F-140: position 0 = open 140 mm, 255 = closed


class GripperError(RobotError):
    """The gripper did not answer or reported a fault; the message says what to check."""


def width_to_position(width_m: float) -> int:
    return int(round(255 * (1.0 - min(max(width_m, 0.0), STROKE_M) / STROKE_M)))


def position_to_width(position: int) -> float:
    return STROKE_M * (1.0 - min(max(position, 0), 255) / 255)


class RobotiqGripper(Gripper):
    max_width_m = STROKE_M

    def __init__(self, host: str, port: int = 63352, speed: int = 255, force: int = 100,
                 timeout_s: float = 5.0, sleep: Callable[[float], None] = time.sleep) -> None:
        self.host, self.port = host, port
        self.speed, self.force = speed, force
        self.timeout_s = timeout_s
        self.sleep = sleep
        self._sock: socket.socket | None = None
        self._buffer = b""

    # -- the line protocol ------------------------------------------------------------------------
    def connect(self) -> None:
        self.close()
        try:
            self._sock = socket.create_connection((self.host, self.port), timeout=self.timeout_s)
        except OSError as exc:
            raise GripperError(f"no Robotiq gripper at {self.host}:{self.port} ({exc}); is the "
                               "Robotiq URCap installed and the gripper powered?") from None
        self._sock.settimeout(self.timeout_s)
        self._buffer = b""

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
        while b"\n" not in self._buffer:
            chunk = self._sock.recv(1024)
            if not chunk:
                raise ConnectionResetError("the gripper closed the connection")
            self._buffer += chunk
        answer, self._buffer = self._buffer.split(b"\n", 1)
        return answer.decode().strip()

    def command(self, line: str) -> str:
        """One request/answer, re-connecting once if the connection dropped."""
        for attempt in (1, 2):
            try:
                return self._exchange(line)
            except socket.timeout:
                self.close()
                raise GripperError(f"the gripper did not answer {line!r} within "
                                   f"{self.timeout_s:.1f} s") from None
            except OSError:
                self.close()
                if attempt == 2:
                    raise GripperError(f"lost the gripper connection at {self.host}:{self.port} "
                                       f"during {line!r} (re-connected once)") from None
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
        if self.get("STA") == 3:
            return
        self._set("SET ACT 1")
        self._wait(lambda: self.get("STA") == 3, "activation")

    def move(self, width_m: float, wait: bool = True) -> int:
        """To an opening; returns the final OBJ status (1/2: stopped on an object)."""
        self._set(f"SET POS {width_to_position(width_m)} SPE {self.speed} FOR {self.force}")
        self._set("SET GTO 1")
        if not wait:
            return 0
        status = {}

        def arrived() -> bool:
            status["obj"] = self.get("OBJ")
            return status["obj"] != 0
        self._wait(arrived, f"the move to {width_m * 1000:.0f} mm")
        return status["obj"]

    def open(self) -> int:
        return self.move(STROKE_M)

    def close_jaws(self) -> int:
        return self.move(0.0)

    def _wait(self, done: Callable[[], bool], what: str, poll_s: float = 0.02) -> None:
        deadline = time.monotonic() + self.timeout_s
        while not done():
            if time.monotonic() > deadline:
                raise GripperError(f"the gripper did not finish {what} within "
                                   f"{self.timeout_s:.1f} s")
            self.sleep(poll_s)

    # -- the HAL ------------------------------------------------------------------------------------
    def width_m(self) -> float:
        return position_to_width(self.get("POS"))

    def object_detected(self) -> bool:
        return self.get("OBJ") in (1, 2)
