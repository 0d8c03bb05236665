"""Commissioning the real cell: try each device (`check`), eye-to-hand calibration with
Zivid's calibration API (`calibrate hand-eye`), and sampling the target colour from the side
camera (`calibrate colour`)."""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any, Callable

import numpy as np

from robot.cell_file import CellFile
from robot.types import RobotError
from robot.ur5e.cameras import CameraError, OpenCVSideCamera, ZividCamera, import_zivid
from robot.ur5e.poses import matrix_from_ur
from robot.ur5e.robotiq import RobotiqGripper
from robot.workspace import Workspace


@dataclass(frozen=True)
class DeviceCheck:
    device: str
    ok: bool
    detail: str
    seconds: float


def _timed(device: str, probe: Callable[[], str]) -> DeviceCheck:
    t0 = time.monotonic()
    try:
        return DeviceCheck(device, True, probe(), time.monotonic() - t0)
    except RobotError as exc:
        return DeviceCheck(device, False, str(exc), time.monotonic() - t0)


def check_devices(cell: CellFile, connect: Callable[[str], Any],
                  open_side_capture: Callable[[Any], Any] | None = None) -> list[DeviceCheck]:
    """Each device on its own, so one that is down does not hide the others."""

    def robot() -> str:
        rtde = connect(cell.arm.ip)
        try:
            tcp = rtde.receive.getActualTCPPose()
            mode = rtde.receive.getSafetyMode()
            home_ok = rtde.control.isPoseWithinSafetyLimits(list(cell.arm.home_pose))
            return (f"{cell.arm.ip}: safety mode {mode}, TCP at "
                    f"({tcp[0]:.3f}, {tcp[1]:.3f}, {tcp[2]:.3f}) m, home pose "
                    f"{'within' if home_ok else 'OUTSIDE'} the safety limits")
        finally:
            for part in (rtde.control, rtde.receive):
                part.disconnect()

    def gripper() -> str:
        g = cell.gripper
        grip = RobotiqGripper(g.host, g.port, g.speed, g.force, g.timeout_s)
        try:
            grip.connect()
            grip.activate()
            return (f"{g.host}:{g.port}: activated, opening {grip.width_m() * 1000:.0f} mm, "
                    f"OBJ {grip.get('OBJ')}")
        finally:
            grip.close()

    def depth() -> str:
        camera = ZividCamera(cell.depth_camera, cell.workspace.table_z_m)
        try:
            points = camera.capture_points()
            ws = Workspace(cell.workspace.center_x_m, cell.workspace.center_y_m)
            inside = sum(ws.contains(x, y, z) for x, y, z in points[:: max(1, len(points) // 5000)])
            hm = ws.heightmap_from_points(points)
            return (f"{cell.depth_camera.serial}: {len(points)} valid points "
                    f"(~{inside / min(len(points), 5000):.0%} in the box), highest "
                    f"{hm.max() * 100:.1f} cm above the table")
        finally:
            camera.close()

    def side() -> str:
        cam = OpenCVSideCamera(cell.side_camera, open_side_capture)
        try:
            image = cam.capture()
            return f"{cell.side_camera.device!r}: {image.shape[1]} x {image.shape[0]} frame"
        finally:
            cam.close()

    return [_timed("robot (ur_rtde)", robot), _timed("gripper (Robotiq socket)", gripper),
            _timed("depth camera (Zivid)", depth), _timed("side camera (OpenCV)", side)]


@dataclass(frozen=True)
class HandEyeResult:
    transform: np.ndarray  # camera -> robot base, metres
    residuals: list[tuple[float, float]]  # per pose: rotation (deg), translation (mm)


def calibrate_hand_eye(cell: CellFile, arm_move: Callable[[list[float]], None],
                       tcp_pose: Callable[[], list[float]],
                       ur_poses: list[list[float]]) -> HandEyeResult:
    """Eye-to-hand: the board is on the flange; at each robot pose the Zivid captures it.
    Zivid's API works in millimetres, UR poses in metres: converted both ways."""
    if len(ur_poses) < 6:
        raise RobotError(f"hand-eye calibration needs at least 6 robot poses (got "
                         f"{len(ur_poses)}); more, and more varied, is better")
    zivid = import_zivid()
    camera = ZividCamera(cell.depth_camera, cell.workspace.table_z_m)
    inputs = []
    for i, pose in enumerate(ur_poses, 1):
        arm_move(pose)
        frame = camera.camera.capture_2d_3d(camera.capture_settings)
        detection = zivid.calibration.detect_calibration_board(frame)
        if not detection.valid():
            raise CameraError(f"pose {i}: no calibration board detected; check that the board "
                              "is in view and lit")
        m = matrix_from_ur(tcp_pose())
        m[:3, 3] *= 1000.0
        inputs.append(zivid.calibration.HandEyeInput(zivid.calibration.Pose(m), detection))
    result = zivid.calibration.calibrate_eye_to_hand(inputs)
    if not result.valid():
        raise CameraError("Zivid's eye-to-hand calibration did not converge; use more varied "
                          "poses")
    transform = np.array(result.transform(), dtype=np.float64)
    transform[:3, 3] /= 1000.0
    residuals = [(float(r.rotation()), float(r.translation())) for r in result.residuals()]
    return HandEyeResult(transform, residuals)


@dataclass(frozen=True)
class ColourSample:
    channel: int
    min_value: int
    dominance: float
    median_rgb: tuple[int, int, int]


def sample_colour(image: np.ndarray, roi_fraction: float = 0.3) -> ColourSample:
    """The target's colour from the middle of a side-camera frame (hold the target there):
    the dominant channel, and thresholds at 70 % of its level and 80 % of its dominance."""
    h, w = image.shape[:2]
    dh, dw = max(1, int(h * roi_fraction / 2)), max(1, int(w * roi_fraction / 2))
    roi = image[h // 2 - dh:h // 2 + dh, w // 2 - dw:w // 2 + dw].reshape(-1, 3).astype(float)
    med = np.median(roi, axis=0)
    channel = int(np.argmax(med))
    others = np.delete(med, channel)
    ratio = med[channel] / max(float(others.max()) + 1.0, 1.0)
    if ratio < 1.25:
        raise CameraError(f"the middle of the side camera's frame is not dominated by one "
                          f"colour (median RGB {tuple(int(v) for v in med)}); hold the target "
                          "there")
    return ColourSample(channel, int(0.7 * med[channel]), round(max(1.2, 0.8 * ratio), 2),
                        tuple(int(v) for v in med))
