"""A floating parallel-jaw gripper in PyBullet, driven like an arm's TCP.

The palm hangs on a fixed constraint whose target moves along straight lines; the fingers
are gear-coupled (ratio -1, else a grasped object slides with one finger) and close under a
force limit, so an object between the jaws stops them, as on the Robotiq 2F-140.
"""

from __future__ import annotations

import math
from importlib import resources

import pybullet as pb

TCP_BELOW_PALM_M = 0.075  # fingertips below the palm centre (see gripper.urdf)
FINGER_TRAVEL_M = 0.070  # per finger; opening = 2 * joint position
SIM_HZ = 240  # 120 Hz lets grasped blocks slip (FIELD-NOTES)


class JawGripper:
    def __init__(self, client: int, tcp_xyz: tuple[float, float, float], yaw_rad: float = 0.0):
        self.client = client
        urdf = resources.files("sim_backend.assets") / "gripper.urdf"
        palm = (tcp_xyz[0], tcp_xyz[1], tcp_xyz[2] + TCP_BELOW_PALM_M)
        orn = pb.getQuaternionFromEuler((0.0, 0.0, yaw_rad))
        self.body = pb.loadURDF(str(urdf), palm, orn, physicsClientId=client)
        for link in (-1, 0, 1):
            pb.changeDynamics(
                self.body, link, lateralFriction=1.2, spinningFriction=0.002, physicsClientId=client
            )
        # Couple the fingers: the joint axes point away from each other, so equal positions
        # are a symmetric opening; the gear constraint keeps them equal.
        gear = pb.createConstraint(
            self.body,
            0,
            self.body,
            1,
            pb.JOINT_GEAR,
            (0, 1, 0),
            (0, 0, 0),
            (0, 0, 0),
            physicsClientId=client,
        )
        pb.changeConstraint(gear, gearRatio=-1, erp=0.2, maxForce=200, physicsClientId=client)
        self.anchor = pb.createConstraint(
            self.body,
            -1,
            -1,
            -1,
            pb.JOINT_FIXED,
            (0, 0, 0),
            (0, 0, 0),
            palm,
            childFrameOrientation=orn,
            physicsClientId=client,
        )
        self.max_force_n = 120.0
        self._target_palm = palm
        self._target_yaw = yaw_rad
        self._finger_target = FINGER_TRAVEL_M
        self.set_opening(2 * FINGER_TRAVEL_M, instant=True)

    # -- state ---------------------------------------------------------------------------------
    def tcp(self) -> tuple[float, float, float, float]:
        """Actual (x, y, z, yaw) of the fingertip centre."""
        pos, orn = pb.getBasePositionAndOrientation(self.body, physicsClientId=self.client)
        yaw = pb.getEulerFromQuaternion(orn)[2]
        return pos[0], pos[1], pos[2] - TCP_BELOW_PALM_M, yaw

    def opening_m(self) -> float:
        q0 = pb.getJointState(self.body, 0, physicsClientId=self.client)[0]
        q1 = pb.getJointState(self.body, 1, physicsClientId=self.client)[0]
        return max(0.0, q0 + q1)

    # -- motion --------------------------------------------------------------------------------
    def teleport(self, tcp_xyz: tuple[float, float, float], yaw_rad: float) -> None:
        """Jump through free space (nothing held, path above every object)."""
        palm = (tcp_xyz[0], tcp_xyz[1], tcp_xyz[2] + TCP_BELOW_PALM_M)
        orn = pb.getQuaternionFromEuler((0.0, 0.0, yaw_rad))
        pb.resetBasePositionAndOrientation(self.body, palm, orn, physicsClientId=self.client)
        pb.resetBaseVelocity(self.body, (0, 0, 0), (0, 0, 0), physicsClientId=self.client)
        self._hold(palm, yaw_rad)

    def move_linear(
        self,
        tcp_xyz: tuple[float, float, float],
        speed_mps: float,
        settle_steps: int = 6,
        yaw_rad: float | None = None,
    ) -> None:
        """Move the TCP target along a straight line (turning to `yaw_rad` on the way, else
        at constant yaw), stepping physics."""
        start, yaw0 = self._target_palm, self._target_yaw
        goal = (tcp_xyz[0], tcp_xyz[1], tcp_xyz[2] + TCP_BELOW_PALM_M)
        turn = 0.0 if yaw_rad is None else (yaw_rad - yaw0 + math.pi) % (2 * math.pi) - math.pi
        dist = max(math.dist(start, goal), abs(turn) * 0.05)  # 1 rad counts as 5 cm
        steps = max(1, math.ceil(dist / (speed_mps / SIM_HZ)))
        for i in range(1, steps + 1):
            f = i / steps
            self._hold(tuple(s + f * (g - s) for s, g in zip(start, goal)), yaw0 + f * turn)
            self.step()
        for _ in range(settle_steps):
            self.step()

    def set_opening(self, width_m: float, instant: bool = False, max_steps: int = 120) -> None:
        """Drive the jaws to an opening under the force limit; stop early once they stall."""
        q = min(max(width_m / 2, 0.0), FINGER_TRAVEL_M)
        self._finger_target = q
        if instant:
            for j in (0, 1):
                pb.resetJointState(self.body, j, q, 0.0, physicsClientId=self.client)
        self._drive_fingers()
        if instant:
            return
        still = 0
        for _ in range(max_steps):
            self.step()
            v = abs(pb.getJointState(self.body, 0, physicsClientId=self.client)[1])
            still = still + 1 if v < 1e-3 else 0
            if still >= 4:
                break

    def step(self) -> None:
        pb.stepSimulation(physicsClientId=self.client)

    # -- internals -----------------------------------------------------------------------------
    def _hold(self, palm: tuple[float, float, float], yaw_rad: float) -> None:
        self._target_palm = palm
        self._target_yaw = yaw_rad
        orn = pb.getQuaternionFromEuler((0.0, 0.0, yaw_rad))
        pb.changeConstraint(
            self.anchor,
            palm,
            jointChildFrameOrientation=orn,
            maxForce=self.max_force_n,
            physicsClientId=self.client,
        )

    def _drive_fingers(self) -> None:
        # Only one finger is driven: the gear constraint carries the other, so the grasp
        # centres itself on the object instead of fighting two position servos.
        pb.setJointMotorControl2(
            self.body,
            0,
            pb.POSITION_CONTROL,
            self._finger_target,
            force=40.0,
            maxVelocity=0.25,
            physicsClientId=self.client,
        )
        pb.setJointMotorControl2(
            self.body,
            1,
            pb.VELOCITY_CONTROL,
            targetVelocity=0.0,
            force=0.0,
            physicsClientId=self.client,
        )
