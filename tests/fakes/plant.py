"""Fakes of the real cell's interfaces, with the PyBullet cell as the plant behind them, so a
motion through the fake ur_rtde moves the mock's jaws, the fake Robotiq socket
(tests/fakes/robotiq.py) closes its fingers and the fake Zivid sees the result.

FakeControl / FakeReceive / FakeDashboard behave as ur_rtde 1.6 documents its interfaces
(the docstrings of rtde_control / rtde_receive / dashboard_client, FIELD-NOTES "Real cell"):
- An asynchronous moveL / moveJ returns True once accepted and runs on the controller's
  clock: it starts `start_delay_s` later, takes distance / speed, and only then does the TCP
  pose (or getActualQ) reach the target.
- getAsyncOperationProgress: < 0 while no operation runs, 0.. while one runs; the negative
  value toggles between -1 and -2 from one operation to the next ("the returned values of
  two consecutive async operations is never equal"), so until a new move has started it
  still reads the previous move's end.
- getActualTCPForce reads the sensor with a payload-dependent `ft_bias_n` until zeroFtSensor
  "subtracts the current measurement from the subsequent" ones.
- A protective stop makes moves return False (no exception); isPoseWithinSafetyLimits /
  isJointsWithinSafetyLimits answer for the controller's limits; getForwardKinematics uses
  the UR5e's nominal DH parameters.
- The dashboard refuses to unlock within 5 s of the stop, and DashboardClient
  .unlockProtectiveStop returns nothing but *raises* on any reply other than "Protective
  stop releasing" (ur_rtde's src/dashboard_client.cpp: `throw std::logic_error("Unlock
  protective stop failure: " + result)`, a RuntimeError in Python). After that reply the
  stop is still being released: the safety mode reads 3 for `release_s` more.
- setTcp / setPayload are commands to the running control script (src/rtde_control_interface
  .cpp: SET_TCP through sendCommand), so a new script — reuploadScript, or the script a
  control reconnect uploads (RTDEControlInterface::reconnect -> sendScript) — runs with the
  installation's TCP and payload until they are set again. getTCPOffset and
  RTDEReceiveInterface.getPayload read what is in force.
- An RTDE link can drop (`link_drops`: as that move is sent): the move stops where the arm
  is; the receive interface's thread ends and its getters keep returning the last state
  (src/rtde_receive_interface.cpp receiveCallback: disconnect, stop the thread; the getters
  read robot_state_), isConnected() turns False, and reconnect() raises while the
  controller cannot be reached; a control command raises while it cannot be reached
  (sendCommand's automatic reconnect() throws) and, once it can, reconnects with a new
  script (the TCP and payload lost). `link_down_s` is how long the controller is gone.
- A move that meets something keeps pushing: the TCP force reads the contact from then on
  while the move still runs (getAsyncOperationProgress >= 0); stopped within `blocked_s`
  (a force guard's stopL) it ends there, else the force exceeds the safety limits and the
  controller protective-stops (UR e-Series user manual, "Safety Configuration / Robot
  Limits": exceeding the Force limit triggers a protective stop; ur_rtde's own answer for
  motions that are meant to touch is a force-watched move, moveUntilContact).
A fake clock makes the controller's waits cost no wall time.

fake_zivid_module: a `zivid` module whose camera returns H x W x 3 millimetre clouds with
NaNs (Zivid's `copy_data("xyz")`), in the camera frame given by a hand-eye transform.
"""

from __future__ import annotations

import math
import time
import types
from dataclasses import dataclass, field

import cv2
import numpy as np

from robot.ur5e.poses import from_ur, matrix_from_ur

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


# UR5e nominal DH parameters (Universal Robots' published kinematics)
_DH_D = (0.1625, 0.0, 0.0, 0.1333, 0.0997, 0.0996)
_DH_A = (0.0, -0.425, -0.3922, 0.0, 0.0, 0.0)
_DH_ALPHA = (math.pi / 2, 0.0, 0.0, math.pi / 2, -math.pi / 2, 0.0)
DEFAULT_TCP = (0.0, 0.0, 0.232, 0.0, 0.0, 0.0)
INSTALLATION_TCP = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)  # PolyScope's default: the bare flange
INSTALLATION_PAYLOAD = (0.0, (0.0, 0.0, 0.0))


def forward_kinematics(q, tcp=DEFAULT_TCP) -> list[float]:
    """The UR5e's TCP pose (x, y, z, rotation vector) at joint angles q."""
    t = np.eye(4)
    for theta, d, a, alpha in zip(q, _DH_D, _DH_A, _DH_ALPHA):
        ct, st, ca, sa = math.cos(theta), math.sin(theta), math.cos(alpha), math.sin(alpha)
        t = t @ np.array(
            [
                [ct, -st * ca, st * sa, a * ct],
                [st, ct * ca, -ct * sa, a * st],
                [0, sa, ca, d],
                [0, 0, 0, 1],
            ]
        )
    t = t @ matrix_from_ur(list(tcp))
    return [*map(float, t[:3, 3]), *map(float, cv2.Rodrigues(t[:3, :3])[0].ravel())]


class WallClock:
    """The real clock, for fakes behind a UR5eCell (which waits with time.sleep)."""

    def __call__(self) -> float:
        return time.monotonic()

    def sleep(self, s: float) -> None:
        time.sleep(s)


@dataclass
class Robot:
    """The controller's state, shared by the three fake interfaces."""

    plant: object | None  # a SimCell, or None for a plant-less arm that just arrives
    table_z_m: float = 0.0
    clock: FakeClock | WallClock = field(default_factory=FakeClock)
    time_scale: float = (
        1.0  # motions take duration / time_scale (a fast controller on a wall clock)
    )
    stop_on_moves: set[int] = field(default_factory=set)  # protective stop on these moves
    start_delay_s: float = 0.0  # an accepted async move starts this much later
    ft_bias_n: float = 0.0  # the F/T sensor's reading at rest until zeroFtSensor
    obstacle_z_m: float | None = None  # plant-less: a descent below this meets something
    moves: int = 0
    protective_stop: bool = False
    stopped_at: float | None = None
    unlocks: int = 0
    refused_unlocks: int = 0
    reuploads: int = 0
    zeroings: int = 0
    contact_force_n: float = 0.0  # what the F/T sensor reads once the move meets something
    blocked_s: float = 0.1  # pushing on after contact this long trips the force limit
    collisions: list = field(default_factory=list)  # (speed, from, to) of moves the limit stopped
    ft_offset_n: float = 0.0
    q: list[float] = field(
        default_factory=lambda: [2.3077, -2.3639, 1.7656, -0.9725, -1.5708, -2.4047]
    )
    tcp_offset: tuple = DEFAULT_TCP
    payload: tuple = INSTALLATION_PAYLOAD  # (mass, cog) in force
    release_s: float = 0.5  # an unlocked stop reads 3 this long ("Protective stop releasing")
    released_at: float | None = None
    link_drops: set[int] = field(default_factory=set)  # the RTDE link drops as these go out
    link_down_s: float = 3.0
    link_down_until: float | None = None
    receive_stale: list[float] | None = None  # what the receive getters return while cut off
    tcp_at_moves: list[tuple] = field(default_factory=list)  # the TCP offset in force per move
    # a fault injector (the soak): inject(kind, move, speed) -> True makes it happen at this
    # move; kinds "stop" (a protective stop halfway) and "drop" (the RTDE link)
    inject: object | None = None
    payload_at_moves: list[float] = field(default_factory=list)
    tcp: list[float] = field(default_factory=list)
    safety_checks: int = 0
    unsafe_above_z_m: float = 0.9  # isPoseWithinSafetyLimits says no above this
    speeds: list[float] = field(default_factory=list)  # every move's commanded speed
    # the current operation: (starts at, ends at, tcp before, tcp after, q after)
    _op: tuple | None = None
    _end_value: int = -1  # getAsyncOperationProgress's value once the last operation ended
    _op_speed: float = 0.0  # the current operation's commanded speed

    def __post_init__(self) -> None:
        if not self.tcp:
            self.tcp = forward_kinematics(self.q, self.tcp_offset)

    # -- the controller's timeline ----------------------------------------------------------------
    def _begin(
        self,
        before: list[float],
        after: list[float],
        q_after: list[float] | None,
        speed: float,
        linear: bool,
    ) -> None:
        start = self.clock() + self.start_delay_s
        if linear:
            duration = float(np.linalg.norm(np.subtract(after[:3], before[:3]))) / max(speed, 1e-6)
        else:
            duration = float(np.max(np.abs(np.subtract(q_after, self.q)))) / max(speed, 1e-6)
        self._op = (start, start + duration / self.time_scale, list(before), list(after), q_after)
        self._op_speed = speed

    def _settle(self) -> None:
        if self._op is None or self.clock() < self._op[1]:
            return
        _, end, before, after, q_after = self._op
        if self.contact_force_n:  # at the obstacle
            if self.clock() < end + self.blocked_s:
                return  # still pushing: the move has not ended
            self.collisions.append((self._op_speed, before[:3], after[:3]))
            self.protective_stop, self.stopped_at = True, self.clock()  # the force limit
        self.tcp = list(after)
        if q_after is not None:
            self.q = list(q_after)
        self._op = None
        self._end_value = -2 if self._end_value == -1 else -1

    def progress(self) -> int:
        self._settle()
        if self._op is not None and self.clock() >= self._op[0]:
            return 0
        return self._end_value  # none running; accepted but not started reads the same

    def actual_tcp(self) -> list[float]:
        self._settle()
        if self._op is None or self.clock() < self._op[0]:
            return list(self.tcp)
        start, end, before, after, _ = self._op
        f = min((self.clock() - start) / max(end - start, 1e-9), 1.0)  # 1: pushing
        return [b + f * (a - b) for a, b in zip(after[:3], before[:3])] + list(after[3:])

    def force_z(self) -> float:
        self._settle()
        touching = (self._op is None or self.clock() >= self._op[1]) and self.contact_force_n
        return self.ft_bias_n + (touching or 0.0) - self.ft_offset_n

    def stop(self) -> None:
        """stopL / stopJ: the arm stays where it is now."""
        if self._op is not None:
            self.tcp = self.actual_tcp()
            self._op = None
            self._end_value = -2 if self._end_value == -1 else -1

    # -- motions ----------------------------------------------------------------------------------
    def _accepts(self, speed: float) -> bool:
        """Every move is counted; none runs while protectively stopped (it returns False)."""
        self.moves += 1
        self.speeds.append(speed)
        self.tcp_at_moves.append(tuple(self.tcp_offset))
        self.payload_at_moves.append(self.payload[0])
        self._settle()
        if self.moves in self.link_drops or self._injected("drop", speed):
            self.drop_link()
            raise RuntimeError("RTDEControlInterface: Lost connection to robot (Broken pipe)")
        return not self.protective_stop and not self.releasing()

    def _injected(self, kind: str, speed: float) -> bool:
        return self.inject is not None and bool(self.inject(kind, self.moves, speed))

    def releasing(self) -> bool:
        """Still being released after an accepted unlock: the safety mode reads 3."""
        return self.released_at is not None and self.clock() - self.released_at < self.release_s

    def safety_mode(self) -> int:
        return 3 if self.protective_stop or self.releasing() else 1

    # -- the link -------------------------------------------------------------------------------
    def drop_link(self) -> None:
        self.stop()  # the control script loses its RTDE input and halts the arm where it is
        self.receive_stale = list(self.tcp)
        self.link_down_until = self.clock() + self.link_down_s

    def reachable(self) -> bool:
        return self.link_down_until is None or self.clock() >= self.link_down_until

    def new_script(self) -> None:
        """A control script starts: the installation's TCP and payload are in force."""
        self.reuploads += 1
        self.tcp_offset, self.payload = INSTALLATION_TCP, INSTALLATION_PAYLOAD

    def move(self, target: list[float], speed: float) -> bool:
        if not self._accepts(speed):
            return False
        before = list(self.tcp)
        if self.moves in self.stop_on_moves or self._injected("stop", speed):  # a collision
            self.protective_stop, self.stopped_at = True, self.clock()
            self.tcp = [(a + b) / 2 for a, b in zip(before[:3], target[:3])] + list(target[3:])
            return True  # asynchronous start succeeded; the watcher sees the stop
        self.contact_force_n = 0.0
        after = list(target)
        if self.plant is None:
            if self.obstacle_z_m is not None and target[2] < self.obstacle_z_m + self.table_z_m:
                after[2] = self.obstacle_z_m + self.table_z_m
                self.contact_force_n = -30.0
        else:
            after = self._plant_move(target)
        self._begin(before, after, None, speed, linear=True)
        return True

    def _plant_move(self, target: list[float]) -> list[float]:
        pose = from_ur(target, self.table_z_m)
        jaws = self.plant.jaws
        holding = self.plant.gripper.object_detected()
        x, y, z, yaw = jaws.tcp()
        if not holding and pose.z_m > 0.12 and z > 0.12:
            jaws.teleport((pose.x_m, pose.y_m, pose.z_m), pose.yaw_rad)
        else:
            jaws.move_linear(
                (pose.x_m, pose.y_m, pose.z_m),
                DESCEND_MPS if abs(pose.z_m - z) > abs(pose.x_m - x) else TRANSPORT_MPS,
                yaw_rad=pose.yaw_rad,
            )
        x, y, z, yaw = jaws.tcp()
        if z > pose.z_m + 0.004:  # the jaws stopped on something: the force sensor sees it
            self.contact_force_n = -30.0
            return [x, y, z + self.table_z_m, *target[3:]]
        return list(target)  # within tolerance: report the commanded pose

    def move_joints(self, q: list[float], speed: float) -> bool:
        if not self._accepts(speed):
            return False
        after = forward_kinematics(q, self.tcp_offset)
        if self.plant is not None:
            self._plant_move(after)
        self.contact_force_n = 0.0
        self._begin(list(self.tcp), after, list(q), speed, linear=False)
        return True


class FakeControl:
    def __init__(self, robot: Robot) -> None:
        self.r = robot
        self.calls: list[str] = []
        self.tcp_set = self.payload = None
        self.reconnects = 0

    def _command(self) -> None:
        """sendCommand: an unreachable controller raises (its automatic reconnect throws); a
        reachable one after a drop is reconnected, with a new control script."""
        if not self.r.reachable():
            raise RuntimeError(
                "RTDEControlInterface: Robot is disconnected, reconnecting... failed"
            )
        if self.r.link_down_until is not None and not self._connected:
            self._connected = True
            self.reconnects += 1
            self.r.new_script()

    _connected = True

    def isConnected(self):
        return self._connected and self.r.reachable()

    def reconnect(self):
        if not self.r.reachable():
            raise RuntimeError("Connection refused")
        self._connected = True
        self.reconnects += 1
        self.r.new_script()  # RTDEControlInterface::reconnect uploads the script anew
        return True

    def setTcp(self, tcp):
        self._command()
        self.tcp_set = tcp
        self.r.tcp_offset = tuple(tcp)
        return True

    def getTCPOffset(self):
        self._command()
        return list(self.r.tcp_offset)

    def setPayload(self, mass, cog):
        self._command()
        self.payload = (mass, cog)
        self.r.payload = (float(mass), tuple(cog))
        return True

    def isPoseWithinSafetyLimits(self, pose):
        self._command()
        self.r.safety_checks += 1
        return pose[2] < self.r.unsafe_above_z_m

    def isJointsWithinSafetyLimits(self, q):
        self._command()
        self.r.safety_checks += 1
        return all(abs(v) <= 2 * math.pi for v in q)

    def getForwardKinematics(self, q=(), tcp_offset=()):
        return forward_kinematics(q or self.r.q, tcp_offset or self.r.tcp_offset)

    def moveL(self, pose, speed, acc, asynchronous=False):
        self._command()
        self.calls.append("moveL")
        return self._sent(lambda: self.r.move(list(pose), speed))

    def moveJ(self, q, speed, acc, asynchronous=False):
        self._command()
        self.calls.append("moveJ")
        return self._sent(lambda: self.r.move_joints(list(q), speed))

    def _sent(self, move):
        try:
            return move()
        except RuntimeError:
            self._connected = False  # the link dropped as the move went out
            raise

    def getAsyncOperationProgress(self):
        self._command()
        return self.r.progress()

    def zeroFtSensor(self):
        self._command()
        self.calls.append("zeroFtSensor")
        self.r.zeroings += 1
        self.r.ft_offset_n = self.r.ft_bias_n + (0.0 if self.r._op else self.r.contact_force_n)
        return True

    def stopL(self, acc=10.0):
        self._command()
        self.calls.append("stopL")
        self.r.stop()
        return True

    def stopJ(self, acc=2.0):
        self._command()
        self.calls.append("stopJ")
        self.r.stop()
        return True

    def reuploadScript(self):
        self._command()
        self.r.new_script()  # a new script: setTcp / setPayload from before are gone
        return True

    def disconnect(self):
        self.calls.append("disconnect")


class FakeReceive:
    def __init__(self, robot: Robot) -> None:
        self.r = robot
        self._connected = True
        self.reconnects = 0

    def _fresh(self) -> bool:
        """The receive thread ended at a drop: until reconnect() the state is stale."""
        if self.r.receive_stale is not None and self._connected:
            self._connected = False
        return self._connected

    def isConnected(self):
        return self._fresh()

    def reconnect(self):
        if not self.r.reachable():
            raise RuntimeError("Connection refused")
        self._connected, self.r.receive_stale = True, None
        self.reconnects += 1
        return True

    def getActualTCPPose(self):
        return self.r.actual_tcp() if self._fresh() else list(self.r.receive_stale)

    def getActualQ(self):
        self.r._settle()
        return list(self.r.q)

    def getActualTCPForce(self):
        return [0.0, 0.0, self.r.force_z() if self._fresh() else 0.0, 0.0, 0.0, 0.0]

    def getPayload(self):
        return self.r.payload[0]

    def isProtectiveStopped(self):
        return self.r.safety_mode() == 3

    def getSafetyMode(self):
        return self.r.safety_mode()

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
        """Returns None; raises on any reply but "Protective stop releasing" (the real
        client's std::logic_error, a RuntimeError in Python)."""
        if self.r.stopped_at is not None and self.r.clock() - self.r.stopped_at < 5.0:
            self.r.refused_unlocks += 1  # as the real dashboard: not within 5 s of the stop
            raise RuntimeError(
                "Unlock protective stop failure: "
                "Cannot unlock protective stop until 5s after occurrence. Always inspect cause "
                "of protective stop before unlocking"
            )
        if not self.r.protective_stop:
            raise RuntimeError("Unlock protective stop failure: Robot is not protective stopped")
        self.r.unlocks += 1
        self.r.protective_stop = False
        self.r.released_at = self.r.clock()

    def disconnect(self):
        pass


def rtde_fakes(robot: Robot):
    from robot.ur5e.cell import RTDE

    return RTDE(FakeControl(robot), FakeReceive(robot), FakeDashboard(robot))


# -- zivid ---------------------------------------------------------------------------------------
def fake_zivid_module(
    capture_mm, fail_connect: bool = False, failing_captures: int = 0, color: bool = False
) -> types.ModuleType:
    """A stand-in for the `zivid` package; `capture_mm()` returns the H x W x 3 mm cloud.
    As zivid-python documents it (FIELD-NOTES "Turn-3"): `capture_2d_3d` throws when the
    settings carry no `color` (a 3D-only settings file, what `Settings.load` gives here),
    `capture_3d` is the point-cloud call; a timed-out capture throws RuntimeError; a
    disconnected camera captures nothing until connected again; `Camera.disconnect()` and
    `Application.release()` free them. `failing_captures`: that many captures time out;
    `color`: the settings file has a colour section (the hand-eye board needs it)."""
    zivid = types.ModuleType("zivid")
    state = {"failing": failing_captures, "cameras": [], "released": 0}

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
            self.connected = True

        def _capture(self):
            if not self.connected:
                raise RuntimeError("The camera is not connected")
            if state["failing"] > 0:
                state["failing"] -= 1
                raise RuntimeError("Camera acquisition timeout")
            self.captures += 1
            return Frame(capture_mm())

        def capture_3d(self, settings):
            return self._capture()

        def capture_2d_3d(self, settings):
            if settings.color is None:
                raise RuntimeError("Settings.color is not set: a 2D+3D capture needs it")
            return self._capture()

        def disconnect(self):
            self.connected = False

    class Settings:
        def __init__(self, path):
            self.path, self.color = path, ({"exposure": "auto"} if color else None)

        @staticmethod
        def load(path):
            return Settings(path)

    class Application:
        def connect_camera(self, serial_number=None):
            if fail_connect:
                raise RuntimeError(f"No camera found with serial number {serial_number}")
            camera = Camera(serial_number)
            state["cameras"].append(camera)
            return camera

        def release(self):
            state["released"] += 1

    zivid.Application, zivid.Settings = Application, Settings
    zivid.calibration = _fake_calibration()
    zivid.state = state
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
        Pose=lambda m: np.array(m),
        calibrate_eye_to_hand=calibrate_eye_to_hand,
        inputs=inputs,
    )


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
