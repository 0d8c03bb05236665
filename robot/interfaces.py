"""The hardware abstraction: what every backend (PyBullet mock, real UR5e cell) provides.

An `Arm` executes the primitives of Table I on world poses. The public methods refuse
non-finite and out-of-box poses *before* anything moves and sequence the primitives;
backends implement the motions (the `_`-methods).
"""

from __future__ import annotations

import time
from abc import ABC, abstractmethod

import numpy as np

from robot.types import Pose, Primitive, PrimitiveResult, RobotError, Tool
from robot.workspace import Workspace


class Gripper(ABC):
    """A parallel-jaw gripper (Robotiq 2F-140: 0-140 mm stroke), or a suction cup whose
    `object_detected` is its vacuum switch and whose width is 0."""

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


DRAG_PRESS_M = 0.004  # a drag presses this far below its contact height: the friction drags


class Arm(ABC):
    """The primitives of Table I, sequenced here once for every backend: Pick and Place
    return home; a pre-primitive stays down, and only its own action (Push after Pre-Push,
    Drag after Pre-Drag) may follow. Backends implement the motions (the `_`-methods)."""

    tools: frozenset[Tool] = frozenset({Tool.JAWS})  # the grippers this arm can work with

    def __init__(self, workspace: Workspace) -> None:
        self.workspace = workspace
        self.pre_primitive: Primitive | None = None  # the pre-primitive that left the arm down

    def execute(self, primitive: Primitive, pose: Pose, tool: Tool = Tool.JAWS) -> PrimitiveResult:
        """`tool`: the gripper the primitive uses (Table III); mounted first if another is."""
        if tool not in self.tools:
            raise RobotError(
                f"this cell has no {tool.value} gripper for a {primitive.value} "
                f"(it has: {', '.join(sorted(t.value for t in self.tools))})"
            )
        if tool is not self.tool:
            if self.pre_primitive is not None:
                self.home()  # the pre-primitive's arm never stays down through a tool change
            self._mount(tool)
        return {
            Primitive.PICK: self.pick,
            Primitive.PLACE: self.place,
            Primitive.PUSH: self.push,
            Primitive.PRE_PUSH: self.pre_push,
            Primitive.DRAG: self.drag,
            Primitive.PRE_DRAG: self.pre_drag,
        }[primitive](pose)

    def pick(self, pose: Pose) -> PrimitiveResult:
        """To the pose with open jaws -> close -> lift (the grasp re-checked) -> home."""
        pose, t0 = self.workspace.check_pose(pose), time.perf_counter()
        if refused := self._refusal(Primitive.PICK, pose):
            return refused
        contact, held = self._grasp(pose)
        self.home()
        return self._result(Primitive.PICK, t0, contact=contact, object_detected=held)

    def place(self, pose: Pose) -> PrimitiveResult:
        """To the pose -> open -> home."""
        pose, t0 = self.workspace.check_pose(pose), time.perf_counter()
        if refused := self._refusal(Primitive.PLACE, pose):
            return refused
        contact = self._release(pose)
        self.home()
        return self._result(Primitive.PLACE, t0, contact=contact)

    def pre_push(self, pose: Pose) -> PrimitiveResult:
        """Down to the pose with closed jaws, and stay."""
        return self._pre_contact(Primitive.PRE_PUSH, pose)

    def push(self, pose: Pose) -> PrimitiveResult:
        """From the pre-push pose straight to (x, y) at constant height and yaw -> home."""
        return self._lateral(Primitive.PUSH, Primitive.PRE_PUSH, pose, press_m=0.0)

    def pre_drag(self, pose: Pose) -> PrimitiveResult:
        """Down onto the pose until contact, and stay; reports whether contact was made (the
        suction cup: whether it sealed on what it met)."""
        return self._pre_contact(Primitive.PRE_DRAG, pose)

    def drag(self, pose: Pose) -> PrimitiveResult:
        """From the pre-drag pose to (x, y) -> home: the closed jaws pressing down, or the
        suction cup at its contact height, the object held by the vacuum and let go there."""
        press = 0.0 if self.tool is Tool.SUCTION else DRAG_PRESS_M
        return self._lateral(Primitive.DRAG, Primitive.PRE_DRAG, pose, press_m=press)

    @property
    def tool(self) -> Tool:
        """The gripper mounted now."""
        return Tool.JAWS

    def _mount(self, tool: Tool) -> None:  # noqa: B027 (one-tool arms never change)
        """Change to `tool` (at home)."""

    def home(self) -> PrimitiveResult:
        """Back to the home pose, clear of the top-down camera."""
        t0 = time.perf_counter()
        self._go_home()
        self.pre_primitive = None
        return self._result(Primitive.HOME, t0)

    def _pre_contact(self, primitive: Primitive, pose: Pose) -> PrimitiveResult:
        pose, t0 = self.workspace.check_pose(pose), time.perf_counter()
        if refused := self._refusal(primitive, pose):
            return refused
        contact = self._descend_closed(pose)
        self.pre_primitive = primitive
        return self._result(primitive, t0, contact=contact)

    def _lateral(
        self, primitive: Primitive, needs: Primitive, pose: Pose, press_m: float
    ) -> PrimitiveResult:
        pose, t0 = self.workspace.check_pose(pose), time.perf_counter()
        if self.pre_primitive is not needs:
            return PrimitiveResult(
                primitive, completed=False, fault=f"{primitive.value} needs a {needs.value} first"
            )
        if refused := self._refusal(primitive, pose):
            return refused
        self._slide(pose, press_m)
        self.home()
        return self._result(primitive, t0)

    def _result(self, primitive: Primitive, t0: float, **kw) -> PrimitiveResult:
        return PrimitiveResult(
            primitive,
            completed=True,
            gripper_width_m=self.gripper_width_m(),
            motion_s=time.perf_counter() - t0,
            **kw,
        )

    def _refusal(self, primitive: Primitive, pose: Pose) -> PrimitiveResult | None:
        """A primitive this arm declines before moving (the mock's main arm: out of reach)."""
        return None

    @abstractmethod
    def tcp_pose(self) -> Pose:
        """The measured fingertip pose (for drawing the fingers after a pre-primitive)."""

    @abstractmethod
    def gripper_width_m(self) -> float:
        """The jaws' opening now, as the result of a primitive reports it."""

    @abstractmethod
    def _grasp(self, pose: Pose) -> tuple[bool, bool]:
        """Open, down to the pose, close, lift; (contact on the way down, still held)."""

    @abstractmethod
    def _release(self, pose: Pose) -> bool:
        """Down to the pose, open, up; whether the descent stopped on contact."""

    @abstractmethod
    def _descend_closed(self, pose: Pose) -> bool:
        """Closed jaws down to the pose, staying there; whether it stopped on contact."""

    @abstractmethod
    def _slide(self, pose: Pose, press_m: float) -> None:
        """From where the pre-primitive left the fingers to (x, y) at their yaw, `press_m`
        below their height."""

    @abstractmethod
    def _go_home(self) -> None:
        """The motion to the home pose."""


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

    def objects_in_scene(self) -> int | None:
        """How many loose objects the scene set up now holds (a bin-clearing task's
        denominator); None: what the operator's prompt asked for."""
        return None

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

    def close(self) -> None:  # noqa: B027 (a cell without devices to release keeps it)
        """Release the devices."""
