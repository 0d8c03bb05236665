"""Commissioning the real cell: try each device (`check`), visit the box's corners
(`check --motion`), eye-to-hand calibration with Zivid's calibration API (`calibrate
hand-eye`), and sampling the target colour from the side camera (`calibrate colour`). None of
them needs the hand-eye transform: commissioning starts from a cell file without one."""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from robot.cell_file import CellFile
from robot.types import Pose, RobotError
from robot.ur5e.arm import UR5eArm
from robot.ur5e.cameras import CameraError, OpenCVSideCamera, ZividCamera, import_zivid
from robot.ur5e.cell import disconnect_rtde
from robot.ur5e.poses import matrix_from_ur
from robot.ur5e.robotiq import RobotiqGripper
from robot.workspace import Workspace


@dataclass(frozen=True)
class DeviceCheck:
    device: str
    state: str  # "yes": it answered; "no": it did not; "missing": a step still to do
    detail: str
    seconds: float

    @property
    def ok(self) -> bool:
        return self.state != "no"


def _timed(device: str, probe: Callable[[], str]) -> DeviceCheck:
    t0 = time.monotonic()
    try:
        return DeviceCheck(device, "yes", probe(), time.monotonic() - t0)
    except RobotError as exc:
        return DeviceCheck(device, "no", str(exc), time.monotonic() - t0)


def _fmt(values, digits: int = 4) -> str:
    return "[" + ", ".join(f"{v:.{digits}f}" for v in values) + "]"


def check_devices(
    cell: CellFile,
    connect: Callable[[str], Any],
    open_side_capture: Callable[[Any], Any] | None = None,
) -> list[DeviceCheck]:
    """Each device on its own, so one that is down does not hide the others; the hand-eye
    transform is a row of its own (missing until `calibrate hand-eye` wrote it)."""

    def robot() -> str:
        rtde = connect(cell.arm.ip)
        try:
            tcp = rtde.receive.getActualTCPPose()
            mode = rtde.receive.getSafetyMode()
            q = rtde.receive.getActualQ()
            home = list(cell.arm.home_joints)
            home_ok = rtde.control.isJointsWithinSafetyLimits(home)
            home_tcp = rtde.control.getForwardKinematics(home, list(cell.arm.tcp))
            return (
                f"{cell.arm.ip}: safety mode {mode}, TCP at ({tcp[0]:.3f}, {tcp[1]:.3f}, "
                f"{tcp[2]:.3f}) m, joints {_fmt(q)}; home joints "
                f"{'within' if home_ok else 'OUTSIDE'} the safety limits, TCP there "
                f"({home_tcp[0]:.3f}, {home_tcp[1]:.3f}, {home_tcp[2]:.3f}) m"
            )
        finally:
            disconnect_rtde(rtde)

    def gripper() -> str:
        g = cell.gripper
        grip = RobotiqGripper(g.host, g.port, g.speed, g.force, g.timeout_s)
        try:
            grip.connect()
            grip.activate()
            return (
                f"{g.host}:{g.port}: activated, opening {grip.width_m() * 1000:.0f} mm, "
                f"OBJ {grip.get('OBJ')}"
            )
        finally:
            grip.close()

    def depth() -> str:
        camera = ZividCamera(cell.depth_camera, cell.workspace.table_z_m)
        try:
            xyz = camera.capture_xyz_mm()
            valid = int(np.isfinite(xyz).all(axis=-1).sum())
            if cell.depth_camera.hand_eye is None:
                return (
                    f"{cell.depth_camera.serial}: {valid} valid points (camera frame; the "
                    "hand-eye transform places them in the box)"
                )
            points = camera.capture_points()
            ws = _workspace(cell)
            sample = points[:: max(1, len(points) // 5000)]
            inside = sum(ws.contains(x, y, z) for x, y, z in sample)
            hm = ws.heightmap_from_points(points)
            return (
                f"{cell.depth_camera.serial}: {valid} valid points "
                f"(~{inside / max(len(sample), 1):.0%} in the box), highest "
                f"{hm.max() * 100:.1f} cm above the table"
            )
        finally:
            camera.close()

    def side() -> str:
        cam = OpenCVSideCamera(cell.side_camera, open_side_capture)
        try:
            image = cam.capture()
            return f"{cell.side_camera.device!r}: {image.shape[1]} x {image.shape[0]} frame"
        finally:
            cam.close()

    return [
        _timed("robot (ur_rtde)", robot),
        _timed("gripper (Robotiq socket)", gripper),
        _timed("depth camera (Zivid)", depth),
        hand_eye_row(cell),
        _timed("side camera (OpenCV)", side),
    ]


def hand_eye_row(cell: CellFile) -> DeviceCheck:
    settings = cell.depth_camera
    if settings.hand_eye is None:
        where = settings.hand_eye_file or cell.path.parent / HAND_EYE_FILE
        return DeviceCheck(
            "hand-eye transform",
            "missing",
            f"{where} not written yet: run `symrl-robot calibrate hand-eye`",
            0.0,
        )
    detail = "found" + (
        f" ({settings.hand_eye_file.name})" if settings.hand_eye_file else " (inline)"
    )
    report = residuals_file(settings.hand_eye_file) if settings.hand_eye_file else None
    if report is not None and report.is_file():
        try:
            r = json.loads(report.read_text())
            detail += (
                f", calibrated {r['date']} over {r['poses']} poses: residuals median "
                f"{r['rotation_deg_median']:.2f} deg / {r['translation_mm_median']:.1f} mm"
            )
        except (KeyError, ValueError, TypeError):
            detail += f"; {report.name} is unreadable"
    return DeviceCheck("hand-eye transform", "yes", detail, 0.0)


def _workspace(cell: CellFile) -> Workspace:
    return Workspace(cell.workspace.center_x_m, cell.workspace.center_y_m)


def connect_arm(
    cell: CellFile, connect: Callable[[str], Any], speed_scale: float = 1.0, **kw
) -> tuple[UR5eArm, Any]:
    """The arm alone (no gripper, no cameras): for commissioning's motions."""
    rtde = connect(cell.arm.ip)
    arm = UR5eArm(
        _workspace(cell),
        cell.arm,
        cell.workspace.table_z_m,
        rtde.control,
        rtde.receive,
        rtde.dashboard,
        None,
        speed_scale=speed_scale,
        **kw,
    )
    return arm, rtde


@dataclass(frozen=True)
class CornerVisit:
    corner: str
    commanded_m: tuple[float, float, float]
    reached_m: tuple[float, float, float]

    @property
    def error_mm(self) -> float:
        return float(np.linalg.norm(np.subtract(self.commanded_m, self.reached_m)) * 1000)


def visit_corners(arm: UR5eArm, above_m: float) -> list[CornerVisit]:
    """`check --motion`: the empty arm to the box's four corners, `above_m` over the table,
    and home, so the operator sees the box where the cell file says it is."""
    ws = arm.workspace
    arm.home()
    visits = []
    x0, y0, s = ws.x_min_m, ws.y_min_m, ws.size_m
    for name, x, y in (
        ("x-min y-min", x0, y0),
        ("x-max y-min", x0 + s, y0),
        ("x-max y-max", x0 + s, y0 + s),
        ("x-min y-max", x0, y0 + s),
    ):
        pose = ws.check_pose(Pose(x, y, above_m, 0.0))
        arm.move_to(pose)
        reached = arm.tcp_pose()
        visits.append(CornerVisit(name, (x, y, above_m), (reached.x_m, reached.y_m, reached.z_m)))
    arm.home()
    return visits


@dataclass(frozen=True)
class HandEyeResult:
    transform: np.ndarray  # camera -> robot base, metres
    residuals: list[tuple[float, float]]  # per pose: rotation (deg), translation (mm)


HAND_EYE_FILE = "hand_eye.npy"


def residuals_file(transform_file: Path) -> Path:
    return transform_file.with_suffix(".json")


def calibrate_hand_eye(
    cell: CellFile,
    arm_move: Callable[[list[float]], None],
    tcp_pose: Callable[[], list[float]],
    ur_poses: list[list[float]],
) -> HandEyeResult:
    """Eye-to-hand: the board is on the flange; at each robot pose the Zivid captures it.
    Zivid's API works in millimetres, UR poses in metres: converted both ways. Needs no
    earlier hand-eye transform."""
    if len(ur_poses) < 6:
        raise RobotError(
            f"hand-eye calibration needs at least 6 robot poses (got "
            f"{len(ur_poses)}); more, and more varied, is better"
        )
    zivid = import_zivid()
    camera = ZividCamera(cell.depth_camera, cell.workspace.table_z_m)
    inputs = []
    try:
        for i, pose in enumerate(ur_poses, 1):
            arm_move(pose)
            try:  # the board is found in the colour image: a 2D + 3D capture
                frame = camera.camera.capture_2d_3d(camera.capture_settings)
            except RuntimeError as exc:
                raise CameraError(
                    f"pose {i}: the Zivid 2D + 3D capture failed ({str(exc).splitlines()[0]}); "
                    "hand-eye calibration needs a settings file with a colour section"
                ) from None
            detection = zivid.calibration.detect_calibration_board(frame)
            if not detection.valid():
                raise CameraError(
                    f"pose {i}: no calibration board detected; check that the "
                    "board is in view and lit"
                )
            m = matrix_from_ur(tcp_pose())
            m[:3, 3] *= 1000.0
            inputs.append(zivid.calibration.HandEyeInput(zivid.calibration.Pose(m), detection))
    finally:
        camera.close()
    result = zivid.calibration.calibrate_eye_to_hand(inputs)
    if not result.valid():
        raise CameraError("Zivid's eye-to-hand calibration did not converge; use more varied poses")
    transform = np.array(result.transform(), dtype=np.float64)
    transform[:3, 3] /= 1000.0
    residuals = [(float(r.rotation()), float(r.translation())) for r in result.residuals()]
    return HandEyeResult(transform, residuals)


def write_hand_eye(cell: CellFile, result: HandEyeResult) -> tuple[Path, bool]:
    """The transform where the cell file names it (else hand_eye.npy beside it) and its
    residuals beside that; when the cell file named none, the line is added to its
    [depth_camera] table. Returns the path and whether the cell file was changed."""
    target = cell.depth_camera.hand_eye_file or cell.path.parent / HAND_EYE_FILE
    if target.suffix == ".npy":
        np.save(target, result.transform)
    else:
        np.savetxt(target, result.transform)
    rot = [r for r, _ in result.residuals]
    trans = [t for _, t in result.residuals]
    residuals_file(target).write_text(
        json.dumps(
            {
                "date": time.strftime("%Y-%m-%d %H:%M"),
                "poses": len(result.residuals),
                "rotation_deg_median": float(np.median(rot)) if rot else float("nan"),
                "translation_mm_median": float(np.median(trans)) if trans else float("nan"),
                "residuals_deg_mm": result.residuals,
            },
            indent=1,
        )
    )
    if cell.depth_camera.hand_eye_file is not None or cell.depth_camera.hand_eye is not None:
        return target, False
    lines = cell.path.read_text().splitlines(keepends=True)
    for i, line in enumerate(lines):
        if line.split("#")[0].strip() == "[depth_camera]":
            lines.insert(i + 1, f'hand_eye = "{target.name}"  # written by calibrate hand-eye\n')
            cell.path.write_text("".join(lines))
            return target, True
    return target, False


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
    roi = image[h // 2 - dh : h // 2 + dh, w // 2 - dw : w // 2 + dw].reshape(-1, 3).astype(float)
    med = np.median(roi, axis=0)
    channel = int(np.argmax(med))
    others = np.delete(med, channel)
    ratio = med[channel] / max(float(others.max()) + 1.0, 1.0)
    if ratio < 1.25:
        raise CameraError(
            f"the middle of the side camera's frame is not dominated by one "
            f"colour (median RGB {tuple(int(v) for v in med)}); hold the target "
            "there"
        )
    return ColourSample(
        channel,
        int(0.7 * med[channel]),
        round(max(1.2, 0.8 * ratio), 2),
        tuple(int(v) for v in med),
    )
