"""Fakes of the real cell's interfaces, with the PyBullet cell as the plant behind them, so a
motion through the fake ur_rtde moves the mock's jaws, the fake Robotiq socket closes its
fingers and the fake Zivid sees the result.

- FakeControl / FakeReceive / FakeDashboard: the ur_rtde calls the backend makes, with
  scripted protective stops (`stop_on_moves`), refusal to unlock within 5 s of a stop, and a
  fake clock so waits cost no time.
- FakeRobotiqServer: the URCap's ASCII protocol on a loopback socket, with slow answers,
  a dropped connection and an object that slips after the lift.
- fake_zivid_module: a `zivid` module whose camera returns H x W x 3 millimetre clouds with
  NaNs, in the camera frame given by a hand-eye transform.
"""

from __future__ import annotations

import socket
import threading
import time
import types
from dataclasses import dataclass, field

import numpy as np

from robot.types import Pose
from robot.ur5e.poses import from_ur

DESCEND_MPS, TRANSPORT_MPS = 0.25, 0.8


class FakeClock:
    def __init__(self) -> None:
        self.t = 1000.0
        self.slept: list[float] = []

    def __call__(self) -> float:
        return self.t

    def sleep(self, s: float) -> None:
        self.slept.append(s)
        self.t += s


@dataclass
class Robot:
    """The controller's state, shared by the three fake interfaces."""

    plant: object | None  # a SimCell, or None for a plant-less arm that just arrives
    table_z_m: float = 0.0
    clock: FakeClock = field(default_factory=FakeClock)
    stop_on_moves: set[int] = field(default_factory=set)  # protective stop on these moveL
    moves: int = 0
    protective_stop: bool = False
    stopped_at: float | None = None
    unlocks: int = 0
    refused_unlocks: int = 0
    reuploads: int = 0
    force_z: float = 0.0
    tcp: list[float] = field(default_factory=lambda: [0.18, 0.0, 0.35, 3.14159, 0.0, 0.0])
    safety_checks: int = 0
    unsafe_above_z_m: float = 0.9  # isPoseWithinSafetyLimits says no above this

    def move(self, target: list[float], speed: float) -> bool:
        self.moves += 1
        if self.protective_stop:
            return False
        if self.moves in self.stop_on_moves:  # a collision halfway: the arm stops there
            self.protective_stop, self.stopped_at = True, self.clock()
            self.tcp = [(a + b) / 2 for a, b in zip(self.tcp[:3], target[:3])] + list(target[3:])
            return True  # asynchronous start succeeded; the watcher sees the stop
        self.force_z = 0.0
        if self.plant is None:
            self.tcp = list(target)
            return True
        pose = from_ur(target, self.table_z_m)
        jaws = self.plant.jaws
        holding = self.plant.gripper.object_detected()
        x, y, z, yaw = jaws.tcp()
        if not holding and pose.z_m > 0.12 and z > 0.12:
            jaws.teleport((pose.x_m, pose.y_m, pose.z_m), pose.yaw_rad)
        else:
            jaws.move_linear((pose.x_m, pose.y_m, pose.z_m), DESCEND_MPS if abs(pose.z_m - z) >
                             abs(pose.x_m - x) else TRANSPORT_MPS, yaw_rad=pose.yaw_rad)
        x, y, z, yaw = jaws.tcp()
        if z > pose.z_m + 0.004:  # the jaws stopped on something: the force sensor sees it
            self.force_z = -30.0
        self.tcp = [x, y, z + self.table_z_m, *target[3:]]
        if self.force_z == 0.0:
            self.tcp[:3] = target[:3]  # within tolerance: report the commanded pose
        return True


class FakeControl:
    def __init__(self, robot: Robot) -> None:
        self.r = robot
        self.calls: list[str] = []
        self.tcp_set = self.payload = None

    def setTcp(self, tcp):
        self.tcp_set = tcp
        return True

    def setPayload(self, mass, cog):
        self.payload = (mass, cog)
        return True

    def isPoseWithinSafetyLimits(self, pose):
        self.r.safety_checks += 1
        return pose[2] < self.r.unsafe_above_z_m

    def moveL(self, pose, speed, acc, asynchronous=False):
        self.calls.append("moveL")
        return self.r.move(list(pose), speed)

    def getAsyncOperationProgress(self):
        return -1  # the plant moved synchronously inside moveL

    def stopL(self, acc=10.0):
        self.calls.append("stopL")
        return True

    def reuploadScript(self):
        self.r.reuploads += 1
        return True

    def disconnect(self):
        self.calls.append("disconnect")


class FakeReceive:
    def __init__(self, robot: Robot) -> None:
        self.r = robot

    def getActualTCPPose(self):
        return list(self.r.tcp)

    def getActualTCPForce(self):
        return [0.0, 0.0, self.r.force_z, 0.0, 0.0, 0.0]

    def isProtectiveStopped(self):
        return self.r.protective_stop

    def getSafetyMode(self):
        return 3 if self.r.protective_stop else 1

    def disconnect(self):
        pass


class FakeDashboard:
    def __init__(self, robot: Robot) -> None:
        self.r = robot

    def connect(self):
        pass

    def closeSafetyPopup(self):
        pass

    def unlockProtectiveStop(self):
        if self.r.stopped_at is not None and self.r.clock() - self.r.stopped_at < 5.0:
            self.r.refused_unlocks += 1  # as the real dashboard: not within 5 s of the stop
            return "Cannot unlock protective stop until 5s after occurrence."
        self.r.unlocks += 1
        self.r.protective_stop = False
        return "Protective stop releasing"

    def disconnect(self):
        pass


def rtde_fakes(robot: Robot):
    from robot.ur5e.cell import RTDE

    return RTDE(FakeControl(robot), FakeReceive(robot), FakeDashboard(robot))


# -- Robotiq URCap socket --------------------------------------------------------------------------
class FakeRobotiqServer:
    """The URCap's line protocol on 127.0.0.1. With a plant, SET GTO moves its fingers and OBJ
    comes from where they stopped; without one, `object_width_m` is what the jaws close on."""

    def __init__(self, plant=None, object_width_m: float | None = None) -> None:
        self.plant = plant
        self.object_width_m = object_width_m
        self.delay_s = 0.0
        self.drop_after: int | None = None  # close the connection after this many commands
        self.slip_after_gets: int | None = None  # OBJ 2 this many more times, then it slips
        self.commands: list[str] = []
        self.sta, self.pos, self.req, self.obj = 0, 0, 0, 3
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
                while b"\n" in buf:
                    line, buf = buf.split(b"\n", 1)
                    self.commands.append(line.decode().strip())
                    if self.drop_after is not None and len(self.commands) > self.drop_after:
                        self.drop_after = None
                        return  # the connection drops; the command was not executed
                    answer = self._answer(line.decode().strip())
                    if self.delay_s:
                        time.sleep(self.delay_s)
                    try:
                        conn.sendall(answer.encode() + b"\n")
                    except OSError:
                        return

    def _answer(self, line: str) -> str:
        parts = line.split()
        if parts[:1] == ["GET"] and len(parts) == 2:
            var = parts[1]
            if var == "OBJ" and self.slip_after_gets is not None and self.obj in (1, 2):
                if self.slip_after_gets == 0:
                    self.obj = 3
                    if self.plant is not None:
                        self.plant.jaws.set_opening(0.0)  # it fell out: the fingers close
                else:
                    self.slip_after_gets -= 1
            value = {"STA": self.sta, "POS": self._pos(), "OBJ": self.obj,
                     "ACT": int(self.sta > 0), "GTO": 1}.get(var)
            return "?" if value is None else f"{var} {value}"
        if parts[:1] == ["SET"]:
            kv = dict(zip(parts[1::2], parts[2::2]))
            if "ACT" in kv:
                self.sta = 3 if kv["ACT"] == "1" else 0
            if "POS" in kv:
                self.req = int(kv["POS"])
            if kv.get("GTO") == "1":
                self._go()
            return "ack"
        return "?"

    def _pos(self) -> int:
        if self.plant is not None:
            from robot.ur5e.robotiq import width_to_position
            return width_to_position(self.plant.jaws.opening_m())
        return self.pos

    def _go(self) -> None:
        from robot.ur5e.robotiq import position_to_width, width_to_position
        target = position_to_width(self.req)
        if self.plant is not None:
            before = self.plant.jaws.opening_m()
            closing = target < before
            self.plant.jaws.set_opening(target)
            self.plant.grasping = closing
            after = self.plant.jaws.opening_m()
            on_object = abs(after - target) > 0.004
            self.obj = (2 if closing else 1) if on_object else 3
            return
        closing = self.req > self.pos
        if closing and self.object_width_m is not None and target < self.object_width_m:
            self.pos, self.obj = width_to_position(self.object_width_m), 2
        else:
            self.pos, self.obj = self.req, 3


# -- zivid ---------------------------------------------------------------------------------------------
def fake_zivid_module(capture_mm, fail_connect: bool = False) -> types.ModuleType:
    """A stand-in for the `zivid` package; `capture_mm()` returns the H x W x 3 mm cloud."""
    zivid = types.ModuleType("zivid")

    class PointCloud:
        def __init__(self, xyz):
            self.xyz = xyz

        def copy_data(self, kind):
            assert kind == "xyz"
            return self.xyz

    class Frame:
        def __init__(self, xyz):
            self._pc = PointCloud(xyz)

        def point_cloud(self):
            return self._pc

    class Camera:
        def __init__(self, serial):
            self.serial = serial
            self.captures = 0

        def capture_2d_3d(self, settings):
            self.captures += 1
            return Frame(capture_mm())

    class Settings:
        @staticmethod
        def load(path):
            return {"path": path}

    class Application:
        def connect_camera(self, serial_number=None):
            if fail_connect:
                raise RuntimeError(f"No camera found with serial number {serial_number}")
            return Camera(serial_number)

    zivid.Application, zivid.Settings = Application, Settings
    zivid.calibration = _fake_calibration()
    return zivid


def _fake_calibration(transform_mm: np.ndarray | None = None) -> types.SimpleNamespace:
    """zivid.calibration: detection always valid; the eye-to-hand result is `transform_mm`
    (default: the tests' HAND_EYE-like camera 1.1 m up), with the inputs kept for checks."""
    inputs: list = []

    class Detection:
        def valid(self):
            return True

    class Residual:
        def __init__(self, i):
            self.i = i

        def rotation(self):
            return 0.1 + 0.01 * self.i

        def translation(self):
            return 0.5 + 0.1 * self.i

    class Result:
        def valid(self):
            return True

        def transform(self):
            if transform_mm is not None:
                return transform_mm
            m = np.array([[0.0, -1, 0, 500], [-1, 0, 0, 0], [0, 0, -1, 1100], [0, 0, 0, 1]])
            return m

        def residuals(self):
            return [Residual(i) for i in range(len(inputs))]

    def calibrate_eye_to_hand(given):
        inputs.extend(given)
        return Result()

    return types.SimpleNamespace(
        detect_calibration_board=lambda frame: Detection(),
        HandEyeInput=lambda pose, detection: (pose, detection),
        Pose=lambda m: np.array(m), calibrate_eye_to_hand=calibrate_eye_to_hand, inputs=inputs)


def plant_cloud_mm(plant, hand_eye: np.ndarray, table_z_m: float, shape=(120, 160)):
    """What a top-down Zivid would return over the plant: its depth camera's points in the
    camera frame (mm), on a grid, with NaN holes."""
    pts = plant.depth_camera.capture_points()  # HAL frame, metres
    pts = pts[np.all(np.isfinite(pts), axis=1)].copy()
    pts[:, 2] += table_z_m  # robot base frame
    inv = np.linalg.inv(hand_eye)
    cam = pts @ inv[:3, :3].T + inv[:3, 3]
    n = shape[0] * shape[1]
    grid = np.full((n, 3), np.nan)
    take = min(n, len(cam))
    idx = np.random.default_rng(0).choice(len(cam), size=take, replace=False)
    grid[:take] = cam[idx] * 1000.0
    grid[::97] = np.nan  # holes where nothing was measured
    return grid.reshape(*shape, 3)
