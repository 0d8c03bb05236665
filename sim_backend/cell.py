"""The PyBullet mock of the cell behind the `robot` interfaces (DIRECT mode, no display).

One floating jaw gripper serves as both arms: the main arm refuses targets outside its reach
region (as a real arm's IK would), the support arm reaches the whole box. A task that needs
suction gets a floating suction cup too, mounted in the jaws' place for its primitives.
Success signals are the gripper's own (its jaws stopped on something, the cup's vacuum);
nothing here reads ground truth.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
import pybullet as pb

from robot.fingers import PREGRASP_WIDTH_M
from robot.interfaces import Arm, Cell, Gripper
from robot.placement import PLACEMENTS, PlacementRegion
from robot.types import OUT_OF_REACH, Pose, Primitive, PrimitiveResult, RobotError, Tool
from robot.workspace import Workspace
from sim_backend import scenes
from sim_backend.cameras import OrthoDepthCamera, SimSideCamera
from sim_backend.floating_tool import SIM_HZ, FloatingTool
from sim_backend.jaw_gripper import FINGER_TRAVEL_M, JawGripper
from sim_backend.object_sets import forget_shapes, object_sets
from sim_backend.suction_cup import SuctionCup

APPROACH_Z_M = 0.22  # TCP height for free-space moves: clears anything in the 0.2 m box
OBJECT_MIN_WIDTH_M = 0.004  # jaws stopped wider than this: an object is between them
CONTACT_MARGIN_M = 0.006  # descent stopped this far above its target: contact
DESCEND_MPS, TRANSPORT_MPS, PUSH_MPS = 0.5, 1.0, 0.25


@dataclass(frozen=True)
class SimConfig:
    seed: int = 0
    scene: str = "single-block"
    placement: str = "any"
    region: PlacementRegion = PlacementRegion()
    main_reach_limited: bool = True  # Block-Pick/-Push: the main arm reaches the easy square
    objects: str = "train"  # Targeted-Pick's distractor set: train | test
    pregrasp_width_m: float = PREGRASP_WIDTH_M
    suction: bool = False  # a suction cup beside the jaws (Drawer-Pick, Drag-Pick)
    object_dir: str | None = None  # meshes in GraspNet's layout; None: pybullet's random_urdfs


class SimGripper(Gripper):
    def __init__(self, cell: SimCell) -> None:
        self._cell = cell

    def width_m(self) -> float:
        return self._cell.jaws.opening_m()

    def object_detected(self) -> bool:
        # Like the Robotiq's OBJ status: it reports on the last grasp (close) command only;
        # fingers pried apart during a push are not a detected object.
        return self._cell.jaws.opening_m() > OBJECT_MIN_WIDTH_M and self._cell.grasping


class SimSuction(Gripper):
    max_width_m = 0.0

    def __init__(self, cell: SimCell) -> None:
        self._cell = cell

    def width_m(self) -> float:
        return 0.0

    def object_detected(self) -> bool:
        """The vacuum switch: the seal holds."""
        return self._cell.cup.check_seal()


class SimArm(Arm):
    def __init__(self, cell: SimCell, limited_reach: bool) -> None:
        super().__init__(cell.workspace)
        self.cell = cell
        self.limited_reach = limited_reach
        self.tools = frozenset(cell.grippers)

    @property
    def tool(self) -> Tool:
        return self.cell.tool

    def _mount(self, tool: Tool) -> None:
        self.cell.mount(tool)

    def _refusal(self, primitive: Primitive, pose: Pose) -> PrimitiveResult | None:
        region = self.cell.config.region
        if self.limited_reach and not region.in_inner(self.workspace, pose.x_m, pose.y_m):
            return PrimitiveResult(primitive, completed=False, fault=OUT_OF_REACH)
        return None

    def _descend(self, pose: Pose) -> bool:
        """From above the pose down the tool's axis (straight down for an upright tool);
        True when it stopped on something."""
        tool = self.cell.active
        start = pose.backed_off_to(APPROACH_Z_M)
        tilts = (pose.phi_rad, pose.theta_rad)
        if self.cell.holding:
            tool.move_linear(
                (start.x_m, start.y_m, start.z_m), TRANSPORT_MPS, yaw_rad=pose.yaw_rad, tilts=tilts
            )
        else:
            tool.teleport((start.x_m, start.y_m, start.z_m), pose.yaw_rad, tilts)
        tool.move_linear((pose.x_m, pose.y_m, pose.z_m), DESCEND_MPS)
        x, y, z, _ = tool.tcp()
        if z > pose.z_m + CONTACT_MARGIN_M * pose.rotation()[2, 2]:
            if self.cell.tool is Tool.SUCTION:
                return True  # a cup stays pressed on what it met: it seals there
            # A force-limited descent stops on contact: stop pressing where it stopped.
            back = replace(pose, x_m=x, y_m=y, z_m=z).backed_off(0.002)
            tool.move_linear((back.x_m, back.y_m, back.z_m), DESCEND_MPS, settle_steps=2)
            return True
        return False

    def _retreat(self, pose: Pose) -> None:
        """Back up the tool's axis to the approach height, the way the descent came."""
        up = pose.backed_off_to(APPROACH_Z_M)
        self.cell.active.move_linear((up.x_m, up.y_m, up.z_m), DESCEND_MPS)

    # -- the motions ---------------------------------------------------------------------------
    def _grasp(self, pose: Pose) -> tuple[bool, bool]:
        cell = self.cell
        if cell.holding:
            raise RobotError("pick while the gripper holds an object; place it first")
        if cell.tool is Tool.SUCTION:
            contact = self._descend(pose)
            sealed = cell.cup.vacuum_on()
            self._retreat(pose)
            return contact, sealed and cell.gripper.object_detected()  # after the lift
        cell.jaws.set_opening(cell.config.pregrasp_width_m, instant=True)
        cell.grasping = False
        contact = self._descend(pose)
        cell.jaws.set_opening(0.0)
        cell.grasping = True
        detected_closed = cell.gripper.object_detected()
        self._retreat(pose)
        return contact, detected_closed and cell.gripper.object_detected()  # after the lift

    def _release(self, pose: Pose) -> bool:
        cell = self.cell
        contact = self._descend(pose)
        if cell.tool is Tool.SUCTION:
            cell.cup.vacuum_off()
        else:
            cell.jaws.set_opening(cell.config.pregrasp_width_m)
            cell.grasping = False
        return contact

    def _descend_closed(self, pose: Pose) -> bool:
        cell = self.cell
        if cell.tool is Tool.SUCTION:  # Pre-Drag: down onto the object, and suck
            return self._descend(pose) and cell.cup.vacuum_on()
        if not cell.holding:
            cell.jaws.set_opening(0.0, instant=True)
            cell.grasping = False  # closed to push with, not a grasp
        return self._descend(pose)

    def _slide(self, pose: Pose, press_m: float) -> None:
        tool = self.cell.active
        z = tool.tcp()[2] - press_m
        tool.move_linear((pose.x_m, pose.y_m, z), PUSH_MPS)
        if self.cell.tool is Tool.SUCTION:
            self.cell.cup.vacuum_off()  # a suction drag lets go where it ends

    def _go_home(self) -> None:
        cell = self.cell
        tool = cell.active
        x, y, z, _ = tool.tcp()
        if cell.holding:
            tool.move_linear((x, y, APPROACH_Z_M), DESCEND_MPS, settle_steps=0)
            tool.move_linear(cell.home_xyz, TRANSPORT_MPS, tilts=(0.0, 0.0))
        else:
            if z < APPROACH_Z_M - 0.01:
                tool.move_linear((x, y, z + 0.03), DESCEND_MPS, settle_steps=0)
            tool.teleport(cell.home_xyz, 0.0)

    def tcp_pose(self) -> Pose:
        return Pose(*self.cell.active.tcp_full())

    def gripper_width_m(self) -> float:
        return self.cell.gripper.width_m()


class SimCell(Cell):
    """The mock cell. `request_scene` is its automatic operator: it rebuilds the scene."""

    rebuilds_scenes = True  # a scene request draws a fresh scene from the seeded generator

    def __init__(self, workspace: Workspace, config: SimConfig = SimConfig()) -> None:
        if config.scene not in scenes.SCENES:
            raise RobotError(
                f"unknown sim scene {config.scene!r}; choose one of: {', '.join(scenes.SCENES)}"
            )
        if config.objects not in ("train", "test"):
            raise RobotError(f"unknown object set {config.objects!r}; choose one of: train, test")
        if config.placement not in PLACEMENTS:
            raise RobotError(
                f"unknown placement {config.placement!r}; choose one of: {', '.join(PLACEMENTS)}"
            )
        if config.object_dir is not None and config.scene not in scenes.MESH_SCENES:
            raise RobotError(f"--object-dir: the {config.scene!r} scene uses no mesh objects")
        # the mesh scenes' object set (train or held out), from --object-dir or pybullet's
        self.meshes = (
            object_sets(config.object_dir)[config.objects]
            if config.scene in scenes.MESH_SCENES
            else None
        )
        self.workspace = workspace
        self.config = config
        self.rng = np.random.default_rng(config.seed)
        self.client = pb.connect(pb.DIRECT)
        self.home_xyz = (
            workspace.center_x_m - 0.32,
            workspace.center_y_m,
            workspace.table_z_m + 0.30,
        )
        self.grippers: dict[Tool, Gripper] = {Tool.JAWS: SimGripper(self)}
        if config.suction:
            self.grippers[Tool.SUCTION] = SimSuction(self)
        self.main_arm = SimArm(self, limited_reach=config.main_reach_limited)
        self.support_arm = SimArm(self, limited_reach=False)
        self.objects: list[int] = []
        self.request_scene("the first scene")

    def _build(self, placement: str) -> None:
        c = self.client
        pb.resetSimulation(physicsClientId=c)
        forget_shapes(c)
        scene = self.config.scene
        if self.config.objects == "test" and scene + "-test" in scenes.SCENES:
            scene += "-test"
        pb.setGravity(0, 0, -9.81, physicsClientId=c)
        pb.setTimeStep(1.0 / SIM_HZ, physicsClientId=c)
        pb.setPhysicsEngineParameter(
            numSolverIterations=scenes.SOLVER_ITERATIONS.get(scene, 50), physicsClientId=c
        )
        scenes.build_static(c, self.workspace)
        self.jaws = JawGripper(c, self.home_xyz)
        self.grasping = False  # a grasp (close) command is what the jaws last did
        self.tool = Tool.JAWS  # a new scene starts with the jaws mounted, the cup parked
        if self.config.suction:
            self.cup = SuctionCup(c, self.home_xyz)
            self.cup.park(self.home_xyz)
        for arm in (self.main_arm, self.support_arm):  # a new scene: both arms start at home
            arm.pre_primitive = None
        self.depth_camera = OrthoDepthCamera(c, self.workspace)
        self.side_camera = SimSideCamera(c, self.home_xyz)
        meshes = {} if self.meshes is None else {"objects": self.meshes}
        self.objects = scenes.SCENES[scene](
            c, self.workspace, self.rng, self.config.region, placement, **meshes
        )
        self._settle()

    def _settle(self, max_steps: int = 480) -> None:
        """Step until every object rests (or two simulated seconds have passed)."""
        for i in range(max_steps):
            pb.stepSimulation(physicsClientId=self.client)
            if (
                i >= 10
                and i % 10 == 0
                and all(
                    np.linalg.norm(pb.getBaseVelocity(b, physicsClientId=self.client)[0]) < 2e-3
                    for b in self.objects
                )
            ):
                break

    @property
    def gripper(self) -> Gripper:
        """The mounted gripper."""
        return self.grippers[self.tool]

    @property
    def active(self) -> FloatingTool:
        """The mounted tool's body."""
        return self.cup if self.tool is Tool.SUCTION else self.jaws

    def mount(self, tool: Tool) -> None:
        """At home: the mounted tool goes to its rack, `tool` comes to the home pose."""
        if tool is self.tool:
            return
        self.active.park(self.home_xyz)
        self.tool = tool
        self.active.teleport(self.home_xyz, 0.0)

    @property
    def holding(self) -> bool:
        """From the gripper's own signal, so an object that slipped out is not 'held'."""
        return self.gripper.object_detected()

    def deliver_held(self) -> None:
        """The arm is home, outside the bin: open, and the object drops onto the table there
        (the output tray), out of the camera's box."""
        if self.tool is Tool.SUCTION:
            self.cup.vacuum_off()
        else:
            self.jaws.set_opening(2 * FINGER_TRAVEL_M)
            self.grasping = False
        self._settle(240)

    def request_scene(self, instruction: str) -> None:
        self._build(placement=self.config.placement)
        self._loose = sum(
            pb.getDynamicsInfo(b, -1, physicsClientId=self.client)[0] > 0 for b in self.objects
        )

    def objects_in_scene(self) -> int:
        """The loose bodies the generator put in (fixtures such as the cabinet excluded),
        counted when the scene was built: the scene's size, not what is left of it."""
        return self._loose

    def close(self) -> None:
        if pb.isConnected(self.client):
            pb.disconnect(self.client)

    # -- for tests and scene descriptions only (never for success) ------------------------------
    def object_poses(self) -> list[tuple[tuple[float, float, float], float]]:
        out = []
        for body in self.objects:
            pos, orn = pb.getBasePositionAndOrientation(body, physicsClientId=self.client)
            out.append((pos, pb.getEulerFromQuaternion(orn)[2]))
        return out

    def set_object_pose(self, index: int, pose: scenes.PlanarPose) -> None:
        body = self.objects[index]
        aabb = pb.getAABB(body, physicsClientId=self.client)
        z = self.workspace.table_z_m + (aabb[1][2] - aabb[0][2]) / 2 + 1e-4
        pb.resetBasePositionAndOrientation(
            body,
            (pose.x_m, pose.y_m, z),
            pb.getQuaternionFromEuler((0, 0, pose.yaw_rad)),
            physicsClientId=self.client,
        )
        for _ in range(10):
            pb.stepSimulation(physicsClientId=self.client)
