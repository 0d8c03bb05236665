"""The real cell's file (`cell.toml`): addresses, workspace box, home, limits, TCP and payload,
camera, hand-eye transform, side camera, colour thresholds. Validated on load: every wrong or
missing field is named, all of them in one message. See cell.example.toml.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from robot.types import RobotError


class CellFileError(RobotError):
    """A cell file that cannot be used; the message names each bad field."""


@dataclass(frozen=True)
class ArmSettings:
    ip: str
    home_pose: tuple[float, ...]  # UR pose: x, y, z (m), rotation vector (rad), base frame
    speed_mps: float = 0.10
    accel_mps2: float = 0.30
    approach_m: float = 0.10  # above a target before descending onto it
    tcp: tuple[float, ...] = (0.0, 0.0, 0.232, 0.0, 0.0, 0.0)  # flange -> 2F-140 fingertips
    payload_kg: float = 1.025
    payload_cog_m: tuple[float, ...] = (0.0, 0.0, 0.077)
    move_timeout_s: float = 30.0
    protective_stop_wait_s: float = 5.5  # the dashboard refuses an unlock within 5 s
    max_protective_stops: int = 10  # in `protective_stop_window_s`, then the session faults
    protective_stop_window_s: float = 600.0
    contact_speed_mps: float = 0.02  # Pre-Drag descends this fast until contact


@dataclass(frozen=True)
class GripperSettings:
    host: str  # the robot's IP (the Robotiq URCap serves the socket)
    port: int = 63352
    speed: int = 255  # 0-255
    force: int = 100  # 0-255
    timeout_s: float = 5.0


@dataclass(frozen=True)
class DepthCameraSettings:
    serial: str
    settings_file: Path
    hand_eye: np.ndarray  # 4 x 4, camera -> robot base, metres


@dataclass(frozen=True)
class SideCameraSettings:
    device: int | str  # OpenCV: a device index or a URL / file
    width: int = 640
    height: int = 480
    timeout_s: float = 3.0


@dataclass(frozen=True)
class ColourSettings:
    channel: int = 0  # 0 red, 1 green, 2 blue
    min_value: int = 110
    dominance: float = 1.6
    min_fraction: float = 0.01


@dataclass(frozen=True)
class WorkspaceSettings:
    center_x_m: float
    center_y_m: float
    table_z_m: float


@dataclass(frozen=True)
class CellFile:
    path: Path
    arm: ArmSettings
    gripper: GripperSettings
    depth_camera: DepthCameraSettings
    side_camera: SideCameraSettings
    colour: ColourSettings
    workspace: WorkspaceSettings


class _Fields:
    """Reads typed fields from a table, collecting a message for each problem."""

    def __init__(self, raw: dict[str, Any], errors: list[str]) -> None:
        self.raw, self.errors = raw, errors

    def table(self, name: str) -> dict[str, Any]:
        value = self.raw.get(name)
        if not isinstance(value, dict):
            self.errors.append(f"[{name}] is missing" if value is None else
                               f"[{name}] must be a table")
            return {}
        return value

    def get(self, table: str, t: dict[str, Any], key: str, kind: str, default: Any = ...,
            lo: float | None = None, hi: float | None = None, length: int | None = None):
        where = f"[{table}] {key}"
        if key not in t:
            if default is ...:
                self.errors.append(f"{where} is missing")
            return None if default is ... else default
        value = t[key]
        try:
            if kind == "str":
                if not isinstance(value, str) or not value:
                    raise TypeError("a non-empty string")
                return value
            if kind in ("float", "int"):
                if isinstance(value, bool) or not isinstance(value, (int, float)):
                    raise TypeError("a number")
                if kind == "int" and not isinstance(value, int):
                    raise TypeError("an integer")
                if not math.isfinite(value):
                    raise TypeError("a finite number")
                if (lo is not None and value < lo) or (hi is not None and value > hi):
                    raise TypeError(f"within [{lo}, {hi}]")
                return value
            if kind == "floats":
                if not isinstance(value, list) or (length is not None and len(value) != length) \
                        or not all(isinstance(v, (int, float)) and not isinstance(v, bool)
                                   and math.isfinite(v) for v in value):
                    raise TypeError(f"a list of {length} finite numbers")
                return tuple(float(v) for v in value)
            if kind == "device":
                if isinstance(value, bool) or not isinstance(value, (int, str)) or value == "":
                    raise TypeError("a device index or a URL")
                return value
        except TypeError as exc:
            self.errors.append(f"{where} must be {exc} (got {value!r})")
        return None


def load_cell_file(path: Path) -> CellFile:
    path = Path(path)
    try:
        raw = tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise CellFileError(f"cell file {path} not found (start from cell.example.toml)") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise CellFileError(f"{path} is not valid TOML: {exc}") from None
    errors: list[str] = []
    f = _Fields(raw, errors)
    r, g, d = f.table("robot"), f.table("gripper"), f.table("depth_camera")
    s, c, w = f.table("side_camera"), raw.get("colour", {}), f.table("workspace")
    limits = dict(speed_mps=(0.005, 0.5), accel_mps2=(0.01, 1.5), approach_m=(0.02, 0.3),
                  move_timeout_s=(1.0, 300.0), protective_stop_wait_s=(5.0, 120.0),
                  protective_stop_window_s=(10.0, 7200.0), contact_speed_mps=(0.001, 0.1),
                  payload_kg=(0.0, 5.0))
    arm_kw: dict[str, Any] = {"ip": f.get("robot", r, "ip", "str"),
                              "home_pose": f.get("robot", r, "home_pose", "floats", length=6)}
    for key, (lo, hi) in limits.items():
        arm_kw[key] = f.get("robot", r, key, "float", getattr(ArmSettings, key), lo, hi)
    arm_kw["tcp"] = f.get("robot", r, "tcp", "floats", ArmSettings.tcp, length=6)
    arm_kw["payload_cog_m"] = f.get("robot", r, "payload_cog_m", "floats",
                                    ArmSettings.payload_cog_m, length=3)
    arm_kw["max_protective_stops"] = f.get("robot", r, "max_protective_stops", "int",
                                           ArmSettings.max_protective_stops, 1, 100)
    grip_kw = {"host": f.get("gripper", g, "host", "str", arm_kw["ip"] or ""),
               "port": f.get("gripper", g, "port", "int", 63352, 1, 65535),
               "speed": f.get("gripper", g, "speed", "int", 255, 0, 255),
               "force": f.get("gripper", g, "force", "int", 100, 0, 255),
               "timeout_s": f.get("gripper", g, "timeout_s", "float", 5.0, 0.1, 60.0)}
    settings_file = f.get("depth_camera", d, "settings_file", "str")
    hand_eye = _hand_eye(d.get("hand_eye"), path, errors) if d else None
    cam_kw = {"serial": f.get("depth_camera", d, "serial", "str"),
              "settings_file": None if settings_file is None else
              (path.parent / settings_file).resolve(), "hand_eye": hand_eye}
    side_kw = {"device": f.get("side_camera", s, "device", "device"),
               "width": f.get("side_camera", s, "width", "int", 640, 16, 8192),
               "height": f.get("side_camera", s, "height", "int", 480, 16, 8192),
               "timeout_s": f.get("side_camera", s, "timeout_s", "float", 3.0, 0.1, 60.0)}
    colour_kw = {"channel": f.get("colour", c, "channel", "int", 0, 0, 2),
                 "min_value": f.get("colour", c, "min_value", "int", 110, 0, 255),
                 "dominance": f.get("colour", c, "dominance", "float", 1.6, 1.0, 10.0),
                 "min_fraction": f.get("colour", c, "min_fraction", "float", 0.01, 0.0, 1.0)}
    ws_kw = {"center_x_m": f.get("workspace", w, "center_x_m", "float", lo=-1.5, hi=1.5),
             "center_y_m": f.get("workspace", w, "center_y_m", "float", lo=-1.5, hi=1.5),
             "table_z_m": f.get("workspace", w, "table_z_m", "float", lo=-1.0, hi=1.0)}
    if errors:
        raise CellFileError(f"{path}: " + "; ".join(errors))
    return CellFile(path, ArmSettings(**arm_kw), GripperSettings(**grip_kw),
                    DepthCameraSettings(**cam_kw), SideCameraSettings(**side_kw),
                    ColourSettings(**colour_kw), WorkspaceSettings(**ws_kw))


def _hand_eye(value: Any, path: Path, errors: list[str]) -> np.ndarray | None:
    """A 4 x 4 list of rows, or the name of a .npy / .txt file beside the cell file."""
    where = "[depth_camera] hand_eye"
    if value is None:
        errors.append(f"{where} is missing (run `symrl-robot calibrate hand-eye`)")
        return None
    try:
        if isinstance(value, str):
            file = path.parent / value
            m = np.load(file) if file.suffix == ".npy" else np.loadtxt(file)
        else:
            m = np.asarray(value, dtype=np.float64)
    except (OSError, ValueError) as exc:
        errors.append(f"{where}: cannot read it ({exc})")
        return None
    if m.shape != (4, 4) or not np.all(np.isfinite(m)):
        errors.append(f"{where} must be a finite 4 x 4 matrix (got shape {m.shape})")
        return None
    rot = m[:3, :3]
    if not np.allclose(rot @ rot.T, np.eye(3), atol=1e-3) or np.linalg.det(rot) < 0 \
            or not np.allclose(m[3], (0, 0, 0, 1)):
        errors.append(f"{where} is not a rigid transform (rotation not orthonormal)")
        return None
    return m
