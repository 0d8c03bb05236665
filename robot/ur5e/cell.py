"""The real cell behind the HAL: one UR5e for both policies and the resets."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from robot.cell_file import CellFile
from robot.interfaces import Cell
from robot.types import RobotError
from robot.ur5e.arm import UR5eArm
from robot.ur5e.cameras import OpenCVSideCamera, ZividCamera
from robot.ur5e.robotiq import RobotiqGripper
from robot.workspace import Workspace


@dataclass
class RTDE:
    control: Any
    receive: Any
    dashboard: Any


def connect_rtde(ip: str) -> RTDE:
    """ur_rtde's three interfaces; a controller that does not answer is one clear error."""
    try:
        import dashboard_client
        import rtde_control
        import rtde_receive
    except ImportError:
        raise RobotError(
            "the UR5e backend needs ur_rtde: pip install 'symrl-robot[hardware]'"
        ) from None
    opened: list[Any] = []  # closed again when a later one fails: nothing left connected
    try:
        receive = rtde_receive.RTDEReceiveInterface(ip)
        opened.append(receive)
        control = rtde_control.RTDEControlInterface(ip)
        opened.append(control)
        dashboard = dashboard_client.DashboardClient(ip)
        dashboard.connect()
        opened.append(dashboard)
    except RuntimeError as exc:
        for part in opened:
            _quietly_disconnect(part)
        why = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        if opened:  # the controller answers, but would not run the control script
            raise RobotError(
                f"the UR controller at {ip} answers but refused the RTDE control interface "
                f"({why}); put the robot in remote control on the teach pendant (PolyScope "
                "> 5.5: Settings > System > Remote Control), then start again"
            ) from None
        raise RobotError(
            f"no UR controller answered at {ip} ({why}); check the cable, the IP "
            "in the cell file and that the robot is in remote control"
        ) from None
    return RTDE(control, receive, dashboard)


def _quietly_disconnect(part: Any) -> None:
    try:
        part.disconnect()
    except Exception:
        pass  # already gone


def disconnect_rtde(rtde: RTDE) -> None:
    """Close the three interfaces; one that is already gone is no reason to stop."""
    for part in (rtde.control, rtde.receive, rtde.dashboard):
        _quietly_disconnect(part)


# Seams for tests: fakes that speak like the real interfaces replace these.
CONNECT_RTDE: Callable[[str], RTDE] = connect_rtde


class UR5eCell(Cell):
    def __init__(
        self,
        cell_file: CellFile,
        connect: Callable[[str], RTDE] | None = None,
        open_side_capture: Callable[[Any], Any] | None = None,
        speed_scale: float = 1.0,
    ) -> None:
        self.file = cell_file
        self.speed_scale = speed_scale
        cell_file.depth_camera.require_hand_eye()  # before anything connects
        ws = cell_file.workspace
        # The HAL's z is the height above the table (as in the heightmap); the arm and the
        # camera add / remove the table's height in the base frame.
        self.workspace = Workspace(center_x_m=ws.center_x_m, center_y_m=ws.center_y_m)
        self.colour_thresholds = cell_file.colour
        self.scene_hook: Callable[[str], None] | None = None  # tests: the plant builds a scene
        self._closers: list[Callable[[], None]] = []
        try:
            g = cell_file.gripper
            self.gripper = RobotiqGripper(g.host, g.port, g.speed, g.force, g.timeout_s)
            self.gripper.connect()
            self._closers.append(self.gripper.close)
            self.gripper.activate()
            self.rtde = (connect or CONNECT_RTDE)(cell_file.arm.ip)
            self._closers.append(lambda: disconnect_rtde(self.rtde))
            arm = UR5eArm(
                self.workspace,
                cell_file.arm,
                ws.table_z_m,
                self.rtde.control,
                self.rtde.receive,
                self.rtde.dashboard,
                self.gripper,
                speed_scale=speed_scale,
            )
            self.main_arm = self.support_arm = arm
            self.depth_camera = ZividCamera(cell_file.depth_camera, ws.table_z_m)
            self._closers.append(self.depth_camera.close)
            self.side_camera = OpenCVSideCamera(cell_file.side_camera, open_side_capture)
            self._closers.append(self.side_camera.close)
            arm.home()
        except BaseException:
            self.close()
            raise

    def deliver_held(self) -> None:
        """A picked object to the output tray: the cell file's drop_pose, open, home."""
        drop = self.file.arm.drop_pose
        if drop is None:
            raise RobotError(
                "[robot] drop_pose is missing in the cell file: `run` needs a "
                "UR pose above the output tray for the picked objects"
            )
        arm = self.main_arm
        arm.move_ur(list(drop))
        self.gripper.open()
        arm.home()

    def request_scene(self, instruction: str) -> None:
        # A person set the scene up and confirmed in the console (app/session/runner.py).
        if self.scene_hook is not None:
            self.scene_hook(instruction)

    def close(self) -> None:
        while self._closers:
            try:
                self._closers.pop()()
            except Exception:
                pass
