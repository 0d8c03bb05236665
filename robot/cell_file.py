"""The real cell's file (`cell.toml`): addresses, workspace box, home, limits, TCP and payload,
cameras, hand-eye transform, colour thresholds. See cell.example.toml.

Validated strictly on load, before anything connects: a wrong type, a value out of range, a
missing field or an unknown key (a typo would otherwise silently be a default, in a file
that holds safety limits) is named, every one of them, in one line. The hand-eye transform
may be missing - commissioning starts without it (`symrl-robot calibrate hand-eye` writes
it); only what turns a capture into robot-frame heights needs it.
"""

from __future__ import annotations

import ipaddress
import re
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated

import numpy as np
from pydantic import AfterValidator, BaseModel, Field

from robot.types import RobotError
from strict_toml import STRICT, validate


class CellFileError(RobotError):
    """A cell file that cannot be used; the message names each bad field."""


Six = tuple[float, float, float, float, float, float]
Text = Annotated[str, Field(min_length=1)]
_LABEL = re.compile(r"^(?!-)[A-Za-z0-9-]{1,63}(?<!-)$")


def _host(value: str) -> str:
    """An IP address or a hostname, nothing else: no port, scheme or path ("localhost:80"
    would otherwise be looked up as a name and fail only when the cell connects)."""
    try:
        ipaddress.ip_address(value)
        return value
    except ValueError:
        pass
    labels = value.rstrip(".").split(".")
    if len(value) <= 253 and all(_LABEL.match(label) for label in labels):
        if not all(label.isdigit() for label in labels):  # "192.168.1" is no address
            return value
    raise ValueError(f"{value!r} is neither an IP address nor a hostname (no port, no scheme)")


Host = Annotated[str, AfterValidator(_host)]


class ArmSettings(BaseModel):
    model_config = STRICT
    ip: Host
    home_joints: Six  # rad, base to wrist 3: clear of the top-down camera (`check` prints them)
    speed_mps: Annotated[float, Field(ge=0.005, le=0.5)] = 0.10
    accel_mps2: Annotated[float, Field(ge=0.01, le=1.5)] = 0.30
    joint_speed_rps: Annotated[float, Field(ge=0.05, le=3.0)] = 0.5  # moveJ home
    joint_accel_rps2: Annotated[float, Field(ge=0.05, le=5.0)] = 0.8
    approach_m: Annotated[float, Field(ge=0.02, le=0.3)] = 0.10  # above a target first
    tcp: Six = (0.0, 0.0, 0.232, 0.0, 0.0, 0.0)  # flange -> 2F-140 fingertips
    payload_kg: Annotated[float, Field(ge=0.0, le=5.0)] = 1.025
    payload_cog_m: tuple[float, float, float] = (0.0, 0.0, 0.077)
    move_timeout_s: Annotated[float, Field(ge=1.0, le=300.0)] = 30.0
    protective_stop_wait_s: Annotated[float, Field(ge=5.0, le=120.0)] = 5.5  # unlock refused < 5 s
    max_protective_stops: Annotated[int, Field(ge=1, le=100)] = 10  # in the window, then fault
    protective_stop_window_s: Annotated[float, Field(ge=10.0, le=7200.0)] = 600.0
    contact_speed_mps: Annotated[float, Field(ge=0.001, le=0.1)] = 0.02
    drop_pose: Six | None = None  # `run`: UR pose above the output tray for picked objects


class GripperSettings(BaseModel):
    model_config = STRICT
    host: Host | None = None  # default: the robot's IP (the Robotiq URCap serves the socket)
    port: Annotated[int, Field(ge=1, le=65535)] = 63352
    speed: Annotated[int, Field(ge=0, le=255)] = 255
    force: Annotated[int, Field(ge=0, le=255)] = 100
    timeout_s: Annotated[float, Field(ge=0.1, le=60.0)] = 5.0


class _DepthCameraFile(BaseModel):
    model_config = STRICT
    serial: Text
    settings_file: Text
    hand_eye: Text | tuple[tuple[float, ...], ...] | None = None


class SideCameraSettings(BaseModel):
    model_config = STRICT
    device: Annotated[int, Field(ge=0)] | Text  # OpenCV: a device index or a URL / file
    width: Annotated[int, Field(ge=16, le=8192)] = 640
    height: Annotated[int, Field(ge=16, le=8192)] = 480
    timeout_s: Annotated[float, Field(ge=0.1, le=60.0)] = 3.0


class ColourSettings(BaseModel):
    model_config = STRICT
    channel: Annotated[int, Field(ge=0, le=2)] = 0  # 0 red, 1 green, 2 blue
    min_value: Annotated[int, Field(ge=0, le=255)] = 110
    dominance: Annotated[float, Field(ge=1.0, le=10.0)] = 1.6
    min_fraction: Annotated[float, Field(ge=0.0, le=1.0)] = 0.01


class WorkspaceSettings(BaseModel):
    model_config = STRICT
    center_x_m: Annotated[float, Field(ge=-1.5, le=1.5)]
    center_y_m: Annotated[float, Field(ge=-1.5, le=1.5)]
    table_z_m: Annotated[float, Field(ge=-1.0, le=1.0)]


class _CellFileModel(BaseModel):
    model_config = STRICT
    robot: ArmSettings
    gripper: GripperSettings = GripperSettings()
    depth_camera: _DepthCameraFile
    side_camera: SideCameraSettings
    colour: ColourSettings = ColourSettings()
    workspace: WorkspaceSettings


@dataclass(frozen=True)
class DepthCameraSettings:
    serial: str
    settings_file: Path
    hand_eye: np.ndarray | None  # 4 x 4, camera -> robot base, metres; None: not calibrated
    hand_eye_file: Path | None = None  # where the cell file keeps it (calibrate writes here)

    def require_hand_eye(self) -> np.ndarray:
        if self.hand_eye is None:
            where = f" ({self.hand_eye_file} does not exist yet)" if self.hand_eye_file else ""
            raise CellFileError(
                f"[depth_camera] hand_eye is missing{where}: run `symrl-robot "
                "calibrate hand-eye` first"
            )
        return self.hand_eye


@dataclass(frozen=True)
class CellFile:
    path: Path
    arm: ArmSettings
    gripper: GripperSettings  # host filled in from the robot's IP
    depth_camera: DepthCameraSettings
    side_camera: SideCameraSettings
    colour: ColourSettings
    workspace: WorkspaceSettings


def load_cell_file(path: Path) -> CellFile:
    path = Path(path)
    try:
        raw = tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise CellFileError(f"cell file {path} not found (start from cell.example.toml)") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise CellFileError(f"{path} is not valid TOML: {exc}") from None
    errors: list[str] = []
    try:
        m = validate(_CellFileModel, raw, str(path))
    except ValueError as exc:
        raise CellFileError(str(exc)) from None
    hand_eye, hand_eye_file = _hand_eye(m.depth_camera.hand_eye, path, errors)
    if errors:
        raise CellFileError(f"{path}: " + "; ".join(errors))
    camera = DepthCameraSettings(
        m.depth_camera.serial,
        (path.parent / m.depth_camera.settings_file).resolve(),
        hand_eye,
        hand_eye_file,
    )
    gripper = m.gripper.model_copy(update={"host": m.gripper.host or m.robot.ip})
    return CellFile(path, m.robot, gripper, camera, m.side_camera, m.colour, m.workspace)


def _hand_eye(value, path: Path, errors: list[str]) -> tuple[np.ndarray | None, Path | None]:
    """A 4 x 4 list of rows, or the name of a .npy / .txt file beside the cell file; a named
    file that does not exist yet is a cell not calibrated yet, not an error."""
    where = "[depth_camera] hand_eye"
    if value is None:
        return None, None
    file = None
    try:
        if isinstance(value, str):
            file = (path.parent / value).resolve()
            if not file.exists():
                return None, file
            m = np.load(file) if file.suffix == ".npy" else np.loadtxt(file)
        else:
            m = np.asarray(value, dtype=np.float64)
    except (OSError, ValueError) as exc:
        errors.append(f"{where}: cannot read it ({exc})")
        return None, file
    if m.shape != (4, 4) or not np.all(np.isfinite(m)):
        errors.append(f"{where} must be a finite 4 x 4 matrix (got shape {m.shape})")
        return None, file
    rot = m[:3, :3]
    if (
        not np.allclose(rot @ rot.T, np.eye(3), atol=1e-3)
        or np.linalg.det(rot) < 0
        or not np.allclose(m[3], (0, 0, 0, 1))
    ):
        errors.append(f"{where} is not a rigid transform (rotation not orthonormal)")
        return None, file
    return m, file
