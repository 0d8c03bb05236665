"""A Robotiq 2F-140 behind the Robotiq URCap's socket, on 127.0.0.1, in wall-clock time.

Each behaviour is the device's, with where it is documented:
- Replies `ack` and `VAR n` are sent bare, without a terminator: the URCap's own URScript
  reads an ack as exactly 3 bytes, and drivers used against real URCaps compare one recv()
  to b"ack" (FIELD-NOTES, "Robotiq URCap socket"). `terminator` adds one, for the variants.
- Registers are the 2F-140 instruction manual's ("Robot input registers & status"):
  STA 0 reset / 1 activation in progress / 3 activation completed; OBJ 0 fingers in motion,
  1 / 2 stopped on contact while opening / closing, 3 at the requested position (also: the
  object was lost); PRE is the position request echo, "the command was well received and
  the gripper status is valid" - until it echoes a new request, OBJ and POS still describe
  the previous move. A request registers `latency_s` after `GTO 1`.
- Motion takes time proportional to the stroke (`stroke_s` for 0-255), OBJ 0 and POS moving
  meanwhile; an object stops the closing fingers at its width (OBJ 2).
- Activation needs a rising edge of ACT (manual, rACT: a reset, ACT 0, then ACT 1, clears
  faults); a move before activation is ignored and raises FLT 0x07 (manual, fault table).
- A slip after the lift turns OBJ 2 into 3 and the fingers close; a connection can drop; an
  answer can be slow.
With a `plant` (the PyBullet cell), a registered move drives its jaws and where they stop
is the object's width.
"""

from __future__ import annotations

import socket
import threading
import time

from robot.ur5e.robotiq import position_to_width, width_to_position


class FakeRobotiqServer:
    def __init__(
        self,
        plant=None,
        object_width_m: float | None = None,
        latency_s: float = 0.0,
        stroke_s: float = 0.05,
        activation_s: float = 0.02,
        terminator: bytes = b"",
        sta: int = 0,
        flt: int = 0,
    ) -> None:
        self.plant = plant
        self.object_width_m = object_width_m
        self.latency_s, self.stroke_s, self.activation_s = latency_s, stroke_s, activation_s
        self.terminator = terminator
        self.delay_s = 0.0  # every answer this late
        self.drop_after: int | None = None  # the connection drops at this many commands
        self.slip_after_gets: int | None = None  # OBJ 2 this many more reads, then it slips
        self.persistent_fault: int | None = None  # a fault that a re-activation does not clear
        self.commands: list[str] = []
        self._lock = threading.Lock()
        self.act, self.sta, self.flt, self.gto = int(sta == 3), sta, flt, 0
        self._activated_at: float | None = None
        self.pre, self.staged = 0, 0  # the registered request, the one sent but not yet GTO'd
        self._pending: tuple[int, float] | None = None  # (position, registers at)
        self.obj = 3 if sta == 3 else 0
        self._from_pos = self._to_pos = 0
        self._start = self._end = 0.0
        self._final_obj = 3
        self.sock = socket.socket()
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.listen(4)
        self.port = self.sock.getsockname()[1]
        self._stop = threading.Event()
        threading.Thread(target=self._serve, daemon=True).start()

    def close(self) -> None:
        self._stop.set()
        try:
            self.sock.shutdown(socket.SHUT_RDWR)  # wakes the accept() so the port is freed
        except OSError:
            pass
        self.sock.close()

    # -- the socket -------------------------------------------------------------------------------
    def _serve(self) -> None:
        while not self._stop.is_set():
            try:
                conn, _ = self.sock.accept()
            except OSError:
                return
            threading.Thread(target=self._client, args=(conn,), daemon=True).start()

    def _client(self, conn: socket.socket) -> None:
        buf = b""
        with conn:
            while True:
                try:
                    chunk = conn.recv(1024)
                except OSError:
                    return
                if not chunk:
                    return
                buf += chunk
                while b"\n" in buf:  # requests are lines (the URCap reads up to "\n")
                    line, buf = buf.split(b"\n", 1)
                    request = line.decode().strip()
                    self.commands.append(request)
                    if self.drop_after is not None and len(self.commands) > self.drop_after:
                        self.drop_after = None
                        return  # the connection drops; the command was not executed
                    with self._lock:
                        answer = self._answer(request, time.monotonic())
                    if self.delay_s:
                        time.sleep(self.delay_s)
                    try:
                        conn.sendall(answer.encode() + self.terminator)
                    except OSError:
                        return

    # -- the device -------------------------------------------------------------------------------
    def _answer(self, line: str, now: float) -> str:
        self._advance(now)
        parts = line.split()
        if parts[:1] == ["GET"] and len(parts) == 2:
            var = parts[1]
            if var == "OBJ":
                self._maybe_slip(now)
            value = {
                "STA": self.sta,
                "POS": self._pos(now),
                "OBJ": self.obj,
                "PRE": self.pre,
                "FLT": self.flt,
                "ACT": self.act,
                "GTO": self.gto,
            }.get(var)
            return "?" if value is None else f"{var} {value}"
        if parts[:1] == ["SET"] and len(parts) >= 3 and len(parts) % 2 == 1:
            kv = dict(zip(parts[1::2], parts[2::2]))
            if "ACT" in kv:
                self._set_act(int(kv["ACT"]), now)
            if "POS" in kv:  # SPE and FOR are accepted; the fake moves at one speed
                self.staged = max(0, min(255, int(kv["POS"])))
            if "GTO" in kv:
                self.gto = int(kv["GTO"])
                if self.gto == 1:
                    if self.sta != 3:
                        self.flt = 7  # the activation bit must be set before an action
                    else:
                        self._pending = (self.staged, now + self.latency_s)
            return "ack"
        return "?"

    def _set_act(self, act: int, now: float) -> None:
        if act == 0:
            self.act, self.sta, self.gto, self._pending = 0, 0, 0, None
            self._activated_at = None
        elif self.act == 0:  # activation needs a rising edge
            self.act, self.sta = 1, 1
            self._activated_at = now + self.activation_s
            self.flt = self.persistent_fault or 0

    def _advance(self, now: float) -> None:
        if self.sta == 1 and self._activated_at is not None and now >= self._activated_at:
            self.sta = 3
            self.obj = 3
        if self._pending is not None and now >= self._pending[1]:
            position, _ = self._pending
            self._pending = None
            self._register(position, now)
        if self.obj == 0 and self.sta == 3 and now >= self._end:
            self.obj = self._final_obj

    def _register(self, position: int, now: float) -> None:
        """The request is registered: PRE echoes it, the fingers start moving."""
        self.pre = position
        start = self._pos(now)
        closing = position > start
        target = position
        final_obj = 3
        if self.plant is not None:
            self.plant.jaws.set_opening(position_to_width(position))
            self.plant.grasping = closing
            stopped = width_to_position(self.plant.jaws.opening_m())
            if abs(position_to_width(stopped) - position_to_width(position)) > 0.004:
                target, final_obj = stopped, 2 if closing else 1
        elif (
            closing
            and self.object_width_m is not None
            and position_to_width(position) < self.object_width_m
        ):
            target, final_obj = width_to_position(self.object_width_m), 2
        self._from_pos, self._to_pos = start, target
        self._start, self._end = now, now + self.stroke_s * abs(target - start) / 255
        self._final_obj = final_obj
        self.obj = 0 if self._end > now else final_obj

    def _pos(self, now: float) -> int:
        if now >= self._end:
            return self._to_pos
        f = (now - self._start) / max(self._end - self._start, 1e-9)
        return int(round(self._from_pos + f * (self._to_pos - self._from_pos)))

    def _maybe_slip(self, now: float) -> None:
        if self.slip_after_gets is None or self.obj not in (1, 2):
            return
        if self.slip_after_gets > 0:
            self.slip_after_gets -= 1
            return
        self.slip_after_gets = None
        self.obj = 3  # "object has been lost / dropped": the fingers close to the request
        self._from_pos = self._to_pos = self.pre
        self._end = now
        if self.plant is not None:
            self.plant.jaws.set_opening(0.0)
            self.plant.grasping = False
