"""The Zivid 2+ M130 (top-down depth) and the OpenCV side camera.

Zivid's Python package compiles against Zivid's native SDK, so it is imported only when the
camera is opened, and a missing SDK is one message saying what to install. A capture is an
H x W x 3 cloud in millimetres with NaN where nothing was measured: it becomes metres, loses
its NaNs, goes through the hand-eye transform (camera -> robot base) and down to the table
(the HAL's z), then through robot/'s one projection to the heightmap.
"""

from __future__ import annotations

import importlib
import threading
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from robot.cell_file import DepthCameraSettings, SideCameraSettings
from robot.interfaces import DepthCamera, SideCamera
from robot.types import RobotError

RECONNECTS = 2  # a failed Zivid capture: reconnect and capture again this many times


class CameraError(RobotError):
    """A camera that is missing, not answering or returning nothing usable."""


def import_zivid():
    try:
        return importlib.import_module("zivid")
    except ImportError:
        raise CameraError(
            "the Zivid camera needs Zivid's native SDK and its Python package: "
            "install the SDK from zivid.com/downloads, then `pip install zivid`"
        ) from None


def cloud_to_base(xyz_mm: np.ndarray, hand_eye: np.ndarray, table_z_m: float) -> np.ndarray:
    """H x W x 3 millimetres (camera frame, NaN = no data) -> N x 3 metres, HAL frame."""
    pts = np.asarray(xyz_mm, dtype=np.float64).reshape(-1, 3) / 1000.0
    pts = pts[np.all(np.isfinite(pts), axis=1)]
    base = pts @ hand_eye[:3, :3].T + hand_eye[:3, 3]
    base[:, 2] -= table_z_m
    return base


class ZividCamera(DepthCamera):
    def __init__(self, settings: DepthCameraSettings, table_z_m: float) -> None:
        self.settings = settings
        self.table_z_m = table_z_m
        zivid = import_zivid()
        if not Path(settings.settings_file).is_file():
            raise CameraError(f"Zivid settings file {settings.settings_file} not found")
        self.app = zivid.Application()
        try:
            self.camera = self.app.connect_camera(serial_number=settings.serial)
        except RuntimeError as exc:
            raise CameraError(
                f"no Zivid camera {settings.serial} answered ({exc}); check its "
                "power, network and serial number"
            ) from None
        self.capture_settings = zivid.Settings.load(str(settings.settings_file))
        self.reconnects = 0

    def capture_xyz_mm(self) -> np.ndarray:
        """A 3D capture (the heightmap needs no colour; `capture_2d_3d` would also throw on
        a 3D-only settings file), the camera reconnected up to RECONNECTS times when it
        fails, then one line for the operator."""
        for attempt in range(RECONNECTS + 1):
            try:
                if self.camera is None:
                    self.camera = self.app.connect_camera(serial_number=self.settings.serial)
                frame = self.camera.capture_3d(self.capture_settings)
                return frame.point_cloud().copy_data("xyz")
            except RuntimeError as exc:
                failure = str(exc).splitlines()[0]
                self._disconnect()
                if attempt < RECONNECTS:  # the next attempt connects again
                    self.reconnects += 1
        raise CameraError(
            f"the Zivid capture failed {RECONNECTS + 1} times, the camera reconnected between "
            f"them ({failure}); check its power and network cable, then resume"
        )

    def capture_points(self) -> np.ndarray:
        hand_eye = self.settings.require_hand_eye()
        points = cloud_to_base(self.capture_xyz_mm(), hand_eye, self.table_z_m)
        if len(points) == 0:
            raise CameraError(
                "the Zivid capture holds no valid point; check the lens and "
                "the settings file's exposure"
            )
        return points

    def _disconnect(self) -> None:
        camera, self.camera = self.camera, None
        try:
            if camera is not None:
                camera.disconnect()
        except RuntimeError:
            pass  # already gone

    def close(self) -> None:
        self._disconnect()
        if self.app is not None:
            self.app.release()
            self.app = None


class OpenCVSideCamera(SideCamera):
    """cv2.VideoCapture on a device index or a URL / file; RGB out."""

    def __init__(
        self, settings: SideCameraSettings, open_capture: Callable[[Any], Any] | None = None
    ) -> None:
        import cv2

        self.cv2 = cv2
        self.settings = settings
        self.capture_device = (open_capture or cv2.VideoCapture)(settings.device)
        if not self.capture_device.isOpened():
            raise CameraError(
                f"the side camera {settings.device!r} did not open; check the "
                "device index or URL in the cell file"
            )
        self.capture_device.set(cv2.CAP_PROP_FRAME_WIDTH, settings.width)
        self.capture_device.set(cv2.CAP_PROP_FRAME_HEIGHT, settings.height)

    def capture(self) -> np.ndarray:
        result: dict[str, Any] = {}

        def read() -> None:
            result["frame"] = self.capture_device.read()

        reader = threading.Thread(target=read, daemon=True)  # a hung device must not hang us
        reader.start()
        reader.join(self.settings.timeout_s)
        ok, frame = result.get("frame", (False, None))
        if not ok or frame is None:
            raise CameraError(
                f"the side camera {self.settings.device!r} gave no frame within "
                f"{self.settings.timeout_s:.1f} s"
            )
        return self.cv2.cvtColor(frame, self.cv2.COLOR_BGR2RGB)

    def close(self) -> None:
        self.capture_device.release()
