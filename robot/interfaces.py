"""The hardware abstraction: what every backend (PyBullet mock, real UR5e cell) provides.

An `Arm` executes the primitives of Table I on world poses. The public methods refuse
non-finite and out-of-box poses *before* anything moves; backends implement the `_`-methods.
"""

from __future__ import annotations

from abc import ABC, abstractmethod

import numpy as np

from robot.types import Pose, Primitive, PrimitiveResult
from robot.workspace import Workspace


class Gripper(ABC):
    """A parallel-jaw gripper (Robotiq 2F-140: 0-140 mm stroke)."""

    max_width_m: float = 0.140

    @abstractmethod
    def width_m(self) -> float:
        """Current opening between the fingertips."""

    @abstractmethod
    def object_detected(self) -> bool:
        """The gripper's own signal: its fingers stopped on an object (Robotiq OBJ 1/2)."""


class DepthCamera(ABC):
    @abstractmethod
    def capture_points(self) -> np.ndarray:
        """An (N, 3) point cloud in the robot base frame, metres; may contain NaN rows."""


class SideCamera(ABC):
    @abstractmethod
    def capture(self) -> np.ndarray:
        """An H x W x 3 uint8 RGB image of the gripper at its home pose."""


class Arm(ABC):
    """The primitives of Table I. Pick and Place return home; pre-primitives stay down."""

    def __init__(self, workspace: Workspace) -> None:
        self.workspace = workspace

    def execute(self, primitive: Primitive, pose: Pose) -> PrimitiveResult:
        return {
            Primitive.PICK: self.pick,
            Primitive.PLACE: self.place,
            Primitive.PUSH: self.push,
            Primitive.PRE_PUSH: self.pre_push,
            Primitive.DRAG: self.drag,
            Primitive.PRE_DRAG: self.pre_drag,
        }[primitive](pose)

    def pick(self, pose: Pose) -> PrimitiveResult:
        """To the pose -> open, close -> lift (re-check the grasp) -> home."""
        return self._pick(self.workspace.check_pose(pose))

    def place(self, pose: Pose) -> PrimitiveResult:
        """To the pose -> open -> home."""
        return self._place(self.workspace.check_pose(pose))

    def pre_push(self, pose: Pose) -> PrimitiveResult:
        """Down to the pose with closed jaws, and stay."""
        return self._pre_push(self.workspace.check_pose(pose))

    def push(self, pose: Pose) -> PrimitiveResult:
        """From the pre-push pose straight to (x, y) at constant height and yaw -> home."""
        return self._push(self.workspace.check_pose(pose))

    def pre_drag(self, pose: Pose) -> PrimitiveResult:
        """Down onto the pose until contact, and stay; reports whether contact was made."""
        return self._pre_drag(self.workspace.check_pose(pose))

    def drag(self, pose: Pose) -> PrimitiveResult:
        """From the pre-drag pose to (x, y), pressing down -> home."""
        return self._drag(self.workspace.check_pose(pose))

    @abstractmethod
    def home(self) -> PrimitiveResult:
        """Back to the home pose, clear of the top-down camera."""

    @abstractmethod
    def tcp_pose(self) -> Pose:
        """The measured fingertip pose (for drawing the fingers after a pre-primitive)."""

    @abstractmethod
    def _pick(self, pose: Pose) -> PrimitiveResult: ...

    @abstractmethod
    def _place(self, pose: Pose) -> PrimitiveResult: ...

    @abstractmethod
    def _pre_push(self, pose: Pose) -> PrimitiveResult: ...

    @abstractmethod
    def _push(self, pose: Pose) -> PrimitiveResult: ...

    @abstractmethod
    def _pre_drag(self, pose: Pose) -> PrimitiveResult: ...

    @abstractmethod
    def _drag(self, pose: Pose) -> PrimitiveResult: ...


class Cell(ABC):
    """One robot cell: the devices, the workspace, and the way to ask for a scene.

    `main_arm` executes the main policy's actions; `support_arm` the supporting policy's and
    the autonomous resets. On the real cell both are the same UR5e; in the PyBullet mock the
    main arm has a limited reach, as in the paper's Block-Pick (Fig. 4a).
    """

    workspace: Workspace
    main_arm: Arm
    support_arm: Arm
    gripper: Gripper
    depth_camera: DepthCamera
    side_camera: SideCamera
    colour_thresholds = None  # the target's colour (cell file); None: the default filter
    speed_scale = 1.0  # the arm's moves at this fraction of their configured speeds
    rebuilds_scenes = False  # True: request_scene makes the scene itself (the mock's operator)

    def deliver_held(self) -> None:
        """Put the object the gripper holds (at home, after a pick) into the output tray."""
        raise NotImplementedError(f"{type(self).__name__} cannot deliver picked objects")

    def heightmap(self) -> np.ndarray:
        """The one projection path: camera cloud -> workspace crop -> orthographic heightmap."""
        return self.workspace.heightmap_from_points(self.depth_camera.capture_points())

    @abstractmethod
    def request_scene(self, instruction: str) -> None:
        """Ask for a fresh scene when the autonomous reset cannot make one (an operator on the
        real cell; the mock's automatic operator rebuilds one from its seeded generator)."""

    def close(self) -> None:
        """Release the devices."""
