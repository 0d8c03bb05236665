"""The UR5e through ur_rtde's control, receive and dashboard interfaces (injected, so tests
pass fakes that behave like them).

Every move is started asynchronously and watched: ur_rtde returns False (it does not raise)
on a protective stop, so each result is checked, the safety state polled, and every wait has
a timeout; `abort()` (any thread) stops the motion. A move has ended when
getAsyncOperationProgress turns negative *and differs from its value before the move* (its
documented toggle between -1 and -2), so a move that has not started yet is not mistaken for
one that has finished. Safety in layers: the HAL refuses NaN and out-of-box targets before
anything moves (robot/interfaces.py), a z floor above the table, then the controller's own
`isPoseWithinSafetyLimits` / `isJointsWithinSafetyLimits`. The force/torque reading is
zeroed before every force-guarded descent (its bias depends on payload and pose). A
protective stop is waited out (> 5 s: the dashboard refuses an earlier unlock), unlocked
through the dashboard (its refusal raises: retried, then one line), waited on until the
safety mode leaves 3, the control script re-uploaded and the move retried; more than
`max_protective_stops` in the window faults. The TCP and payload are commands to the
running control script, so after every new script (a re-upload, a reconnect) they are set
again and read back before the next move. A lost RTDE link (ur_rtde raises, or the receive
side goes stale) is reconnected a bounded number of times per move, then the fault is one
line for the operator. Force-guarded descents run at `contact_speed_mps`. `speed_scale`
slows every move (first sessions).
"""

from __future__ import annotations

import functools
import threading
import time
from collections import deque
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import replace
from typing import Any

import numpy as np

from robot.cell_file import ArmSettings
from robot.fingers import PREGRASP_WIDTH_M
from robot.interfaces import Arm
from robot.types import Pose, RobotError, WorkspaceError
from robot.ur5e.poses import from_ur, to_ur
from robot.ur5e.robotiq import RobotiqGripper
from robot.workspace import Workspace

SAFETY_NORMAL, SAFETY_REDUCED, SAFETY_PROTECTIVE_STOP = 1, 2, 3
Z_FLOOR_M = 0.002  # fingertips never commanded below 2 mm above the table
CONTACT_FORCE_N = 15.0  # |Fz| that ends a guarded descent
AT_TARGET_M = 0.003
AT_JOINTS_RAD = 0.01
UNLOCK_TRIES = 3  # dashboard refusals before the operator is asked
UNLOCK_RETRY_S = 1.0
RELEASE_TIMEOUT_S = 10.0  # "Protective stop releasing" until the safety mode leaves 3
RELINKS = 3  # reconnects of a lost RTDE link within one move, then the operator
RELINK_WAIT_S = 2.0


class ProtectiveStop(RobotError):
    """Too many protective stops: a person must look at the cell."""


class MotionAborted(RobotError):
    """A stop was requested while the arm moved."""


class LinkLost(RobotError):
    """ur_rtde's link to the controller is gone and did not come back."""


class _Relink(Exception):
    """Inside a move: the RTDE link failed (ur_rtde's error as its cause, or the stale
    receive side as its message); reconnect and retry."""


def _one_line(method):
    """A motion hook whose ur_rtde error outside a move (a safety-limit query, a TCP read)
    surfaces as LinkLost's one line instead of a traceback."""

    @functools.wraps(method)
    def wrapped(self, *args, **kwargs):
        with self._link():
            return method(self, *args, **kwargs)

    return wrapped


class UR5eArm(Arm):
    def __init__(
        self,
        workspace: Workspace,
        settings: ArmSettings,
        table_z_m: float,
        control: Any,
        receive: Any,
        dashboard: Any,
        gripper: RobotiqGripper | None,
        speed_scale: float = 1.0,
        clock: Callable[[], float] = time.monotonic,
        sleep: Callable[[float], None] = time.sleep,
    ) -> None:
        super().__init__(workspace)
        if not 0.0 < speed_scale <= 1.0:
            raise RobotError(f"the speed scale must lie in (0, 1], got {speed_scale}")
        self.s = settings
        self.speed_scale = speed_scale
        self.table_z_m = table_z_m
        self.control, self.receive, self.dashboard = control, receive, dashboard
        self.gripper = gripper
        self.clock, self.sleep = clock, sleep
        self.stops: deque[float] = deque()
        self._abort = threading.Event()
        self.relinks = 0  # reconnects of the RTDE link so far (the session's count)
        with self._link():
            self._set_tool()

    # -- the controller's state -------------------------------------------------------------------
    def _set_tool(self) -> None:
        """The cell file's TCP and payload into the running control script, read back: a new
        script (re-upload, reconnect) starts with the installation's."""
        self.control.setTcp(list(self.s.tcp))
        self.control.setPayload(self.s.payload_kg, list(self.s.payload_cog_m))
        wrong = self._tool_not_in_force()
        if wrong is not None:
            raise RobotError(
                f"the UR controller runs with {wrong} after setting the cell file's TCP "
                f"{list(self.s.tcp)} and payload {self.s.payload_kg:.3f} kg; check the "
                "installation on the teach pendant"
            )

    def _check_tool(self) -> None:
        """Before every move: ur_rtde reconnects a dropped control link by itself inside the
        next command (sendCommand -> reconnect, which uploads a new script), so a move may
        otherwise run with the installation's TCP without any error having been seen."""
        if self._tool_not_in_force() is not None:
            self._set_tool()

    def _tool_not_in_force(self) -> str | None:
        """What the controller runs with, when it is not the cell file's TCP and payload."""
        tcp = list(self.control.getTCPOffset())
        payload = float(self.receive.getPayload())
        if np.allclose(tcp, self.s.tcp, atol=1e-4) and abs(payload - self.s.payload_kg) <= 1e-3:
            return None
        return f"TCP {np.round(tcp, 4).tolist()} and payload {payload:.3f} kg"

    @contextmanager
    def _link(self) -> Iterator[None]:
        """ur_rtde's errors (RuntimeError from the C++ side) as one line, not a traceback."""
        try:
            yield
        except RuntimeError as exc:
            raise LinkLost(
                f"the UR controller's RTDE link failed ({str(exc).splitlines()[0]}); check the "
                "robot's network cable and that it is in remote control, then resume"
            ) from None

    def _relink(self, cause: BaseException, attempt: int) -> None:
        """Reconnect what is down, start a new control script, set the tool again."""
        if attempt > RELINKS:
            raise LinkLost(
                f"the UR controller's RTDE link is lost ({cause}) and {RELINKS} reconnects "
                "failed; check the robot's network cable and that it is in remote control, "
                "then resume"
            )
        self.sleep(RELINK_WAIT_S)
        try:
            if not self.receive.isConnected():
                self.receive.reconnect()
            if not self.control.isConnected():
                self.control.reconnect()  # it uploads a new control script
            elif not self.control.reuploadScript():
                return
            self._set_tool()
            self.relinks += 1
        except RuntimeError:
            return  # still down: the next attempt waits again

    # -- motion ---------------------------------------------------------------------------------
    def abort(self) -> None:
        """From any thread: stop the current motion (the primitive then raises MotionAborted)."""
        self._abort.set()

    def _target(self, pose: Pose) -> list[float]:
        if not pose.is_finite():
            raise WorkspaceError(f"refused pose with a non-finite value: {pose}")
        if pose.z_m < Z_FLOOR_M:
            pose = replace(pose, z_m=Z_FLOOR_M)
        target = to_ur(pose, self.table_z_m)
        if not self.control.isPoseWithinSafetyLimits(target):
            raise WorkspaceError(f"refused pose outside the robot's safety limits: {pose}")
        return target

    def _move(
        self, target: list[float], guard_force_n: float | None = None, joints: bool = False
    ) -> bool:
        """A watched moveL to a UR pose (moveJ to joint angles with `joints`); True when a
        force guard ended it early (contact)."""
        failures = 0
        while True:
            if self._abort.is_set():
                raise MotionAborted("stop requested: the arm was not moved")
            try:
                with self._rtde_errors():
                    outcome = self._start_and_watch(target, guard_force_n, joints)
                    if outcome in ("arrived", "contact"):
                        return outcome == "contact"
                    if self._protective_stopped():
                        self._recover()
                        continue  # retry the move
                    mode = self.receive.getSafetyMode()
            except _Relink as lost:
                failures += 1
                self._relink(lost.__cause__ or lost, failures)
                continue  # retry the move from where the arm stopped
            what = "refused the move" if outcome == "refused" else "ended the move short of it"
            raise RobotError(
                f"the controller {what} ({self._off_target(target, joints)}, safety mode "
                f"{mode}); check the teach pendant"
            )

    def _off_target(self, target: list[float], joints: bool) -> str:
        if joints:
            off = np.max(np.abs(np.subtract(self.receive.getActualQ(), target)))
            return f"{np.degrees(off):.1f} degrees from the target joints"
        off = np.linalg.norm(np.subtract(self.receive.getActualTCPPose()[:3], target[:3]))
        return f"{off * 1000:.0f} mm from the target"

    @contextmanager
    def _rtde_errors(self) -> Iterator[None]:
        """Within a move, a RuntimeError from ur_rtde means the link: reconnect and retry."""
        try:
            yield
        except RuntimeError as exc:
            raise _Relink() from exc

    def _start_and_watch(
        self, target: list[float], guard_force_n: float | None, joints: bool
    ) -> str:
        self._check_tool()
        if guard_force_n is not None:
            self.control.zeroFtSensor()  # the arm is still: the bias is what it reads now
        before = self.control.getAsyncOperationProgress()
        if joints:
            started = self.control.moveJ(
                target,
                self.s.joint_speed_rps * self.speed_scale,
                self.s.joint_accel_rps2 * self.speed_scale,
                True,
            )
        else:
            # a guarded descent at the contact speed: at transport speed the table would
            # trip a protective stop before the 8 ms poll saw the force
            speed = self.s.speed_mps if guard_force_n is None else self.s.contact_speed_mps
            started = self.control.moveL(
                target, speed * self.speed_scale, self.s.accel_mps2 * self.speed_scale, True
            )
        return self._watch(target, guard_force_n, before, joints) if started else "refused"

    def _watch(
        self, target: list[float], guard_force_n: float | None, before: int, joints: bool
    ) -> str:
        deadline = self.clock() + self.s.move_timeout_s
        while True:
            if self._abort.is_set():
                self._stop(joints)
                raise MotionAborted("stop requested: motion aborted")
            if self._protective_stopped():
                return "stopped"
            if not self.receive.isConnected():  # its getters now return a stale state
                self._stop(joints)
                raise _Relink("the receive interface lost the controller")
            if (
                guard_force_n is not None
                and abs(self.receive.getActualTCPForce()[2]) > guard_force_n
            ):
                self._stop(joints)
                return "contact"
            progress = self.control.getAsyncOperationProgress()
            if progress < 0 and progress != before:  # this move has ended
                return "arrived" if self._reached(target, joints) else "stopped"
            if self.clock() > deadline:
                self._stop(joints)
                raise RobotError(
                    f"a move did not finish within {self.s.move_timeout_s:.0f} s; "
                    "the arm was stopped"
                )
            self.sleep(0.008)

    def _reached(self, target: list[float], joints: bool) -> bool:
        if joints:
            return (
                float(np.max(np.abs(np.subtract(self.receive.getActualQ(), target))))
                < AT_JOINTS_RAD
            )
        return (
            float(np.linalg.norm(np.subtract(self.receive.getActualTCPPose()[:3], target[:3])))
            < AT_TARGET_M
        )

    def _stop(self, joints: bool) -> None:
        if joints:
            self.control.stopJ(2.0)
        else:
            self.control.stopL(2.0)

    def _protective_stopped(self) -> bool:
        return (
            bool(self.receive.isProtectiveStopped())
            or self.receive.getSafetyMode() == SAFETY_PROTECTIVE_STOP
        )

    def _recover(self) -> None:
        now = self.clock()
        self.stops.append(now)
        while self.stops and now - self.stops[0] > self.s.protective_stop_window_s:
            self.stops.popleft()
        if len(self.stops) > self.s.max_protective_stops:
            raise ProtectiveStop(
                f"{len(self.stops)} protective stops in "
                f"{self.s.protective_stop_window_s:.0f} s: check the cell for "
                "collisions and the payload setting, then resume"
            )
        self.sleep(self.s.protective_stop_wait_s)  # the dashboard refuses an unlock < 5 s
        self._unlock()
        if not self.control.reuploadScript():
            raise RobotError(
                "could not re-upload the RTDE control script after a protective "
                "stop; is the robot in remote control?"
            )
        self._set_tool()  # the new script runs with the installation's TCP and payload

    def _unlock(self) -> None:
        """The dashboard's unlock (it raises on any reply but "Protective stop releasing"),
        retried; then the release itself, which takes a while, waited out."""
        reply = ""
        for attempt in range(UNLOCK_TRIES):
            try:
                self.dashboard.closeSafetyPopup()
                self.dashboard.unlockProtectiveStop()
                break
            except RuntimeError as exc:
                reply = str(exc).splitlines()[0]
                if attempt + 1 < UNLOCK_TRIES:
                    self.sleep(UNLOCK_RETRY_S)
        else:
            raise ProtectiveStop(
                f"the dashboard refused to unlock the protective stop {UNLOCK_TRIES} times "
                f"({reply}); clear it on the teach pendant, then resume"
            )
        deadline = self.clock() + RELEASE_TIMEOUT_S
        while self._protective_stopped():
            if self.clock() > deadline:
                raise ProtectiveStop(
                    f"the protective stop was still not released {RELEASE_TIMEOUT_S:.0f} s "
                    "after the dashboard's unlock; clear it on the teach pendant, then resume"
                )
            self.sleep(0.05)

    @_one_line
    def move_ur(self, ur_pose: list[float]) -> None:
        """A watched moveL to a UR pose (calibration poses), inside the safety limits."""
        if not all(np.isfinite(ur_pose)) or len(ur_pose) != 6:
            raise WorkspaceError(f"refused UR pose {ur_pose}: six finite numbers needed")
        if not self.control.isPoseWithinSafetyLimits(list(ur_pose)):
            raise WorkspaceError(f"refused UR pose outside the robot's safety limits: {ur_pose}")
        self._move(list(ur_pose))

    @_one_line
    def move_to(self, pose: Pose) -> None:
        """A watched moveL to a HAL pose (commissioning), inside the box and the limits."""
        self._move(self._target(self.workspace.check_pose(pose)))

    def _above(self, pose: Pose) -> Pose:
        """Where the approach starts: up the tool's axis, so a tilted grasp goes in along it."""
        return pose.backed_off(self.s.approach_m)

    # -- the motions ----------------------------------------------------------------------------
    @_one_line
    def _go_home(self) -> None:
        """Straight up at the tool's orientation, clear of the objects, then a moveJ to the
        cell file's home joints."""
        self._abort.clear()
        tcp = self.tcp_pose()
        if tcp.z_m < self.s.approach_m:
            self._move(self._target(replace(tcp, z_m=self.s.approach_m)))
        self.move_joints(list(self.s.home_joints))

    @_one_line
    def move_joints(self, q: list[float]) -> None:
        """A watched moveJ, inside the controller's joint and safety limits."""
        if len(q) != 6 or not all(np.isfinite(q)):
            raise WorkspaceError(f"refused joint target {q}: six finite angles needed")
        if not self.control.isJointsWithinSafetyLimits(list(q)):
            raise WorkspaceError(f"refused joint target outside the robot's safety limits: {q}")
        self._move(list(q), joints=True)

    def gripper_width_m(self) -> float:
        return 0.0 if self.gripper is None else self.gripper.width_m()

    @_one_line
    def tcp_pose(self) -> Pose:
        return from_ur(self.receive.getActualTCPPose(), self.table_z_m)

    def _jaws(self) -> RobotiqGripper:
        if self.gripper is None:
            raise RobotError(
                "this arm was connected without its gripper (commissioning); "
                "it moves but runs no primitive"
            )
        return self.gripper

    @_one_line
    def _grasp(self, pose: Pose) -> tuple[bool, bool]:
        target, above = self._target(pose), self._target(self._above(pose))
        self._jaws().move(PREGRASP_WIDTH_M)
        self._move(above)
        contact = self._move(target, CONTACT_FORCE_N)
        closed_on_object = self._jaws().close_jaws() in (1, 2)
        self._move(above)
        return contact, closed_on_object and self._jaws().object_detected()  # after lifting

    @_one_line
    def _release(self, pose: Pose) -> bool:
        target, above = self._target(pose), self._target(self._above(pose))
        self._move(above)
        contact = self._move(target, CONTACT_FORCE_N)
        self._jaws().move(PREGRASP_WIDTH_M)
        self._move(above)
        return contact

    @_one_line
    def _descend_closed(self, pose: Pose) -> bool:
        target, above = self._target(pose), self._target(self._above(pose))
        self._jaws().close_jaws()
        self._move(above)
        return self._move(target, CONTACT_FORCE_N)

    @_one_line
    def _slide(self, pose: Pose, press_m: float) -> None:
        tcp = self.tcp_pose()
        self._move(self._target(Pose(pose.x_m, pose.y_m, max(tcp.z_m - press_m, 0.0), tcp.yaw_rad)))
