"""A floating parallel-jaw gripper in PyBullet, driven like an arm's TCP
(sim_backend.floating_tool).

The fingers are gear-coupled (ratio -1, else a grasped object slides with one finger) and
close under a force limit, so an object between the jaws stops them, as on the Robotiq
2F-140.
"""

from __future__ import annotations

from importlib import resources

import pybullet as pb

from sim_backend.floating_tool import FloatingTool

TCP_BELOW_PALM_M = 0.075  # fingertips below the palm centre (see gripper.urdf)
FINGER_TRAVEL_M = 0.070  # per finger; opening = 2 * joint position


class JawGripper(FloatingTool):
    def __init__(self, client: int, tcp_xyz: tuple[float, float, float], yaw_rad: float = 0.0):
        urdf = resources.files("sim_backend.assets") / "gripper.urdf"
        palm = (tcp_xyz[0], tcp_xyz[1], tcp_xyz[2] + TCP_BELOW_PALM_M)
        orn = pb.getQuaternionFromEuler((0.0, 0.0, yaw_rad))
        body = pb.loadURDF(str(urdf), palm, orn, physicsClientId=client)
        for link in (-1, 0, 1):
            pb.changeDynamics(
                body, link, lateralFriction=1.2, spinningFriction=0.002, physicsClientId=client
            )
        # Couple the fingers: the joint axes point away from each other, so equal positions
        # are a symmetric opening; the gear constraint keeps them equal.
        gear = pb.createConstraint(
            body,
            0,
            body,
            1,
            pb.JOINT_GEAR,
            (0, 1, 0),
            (0, 0, 0),
            (0, 0, 0),
            physicsClientId=client,
        )
        pb.changeConstraint(gear, gearRatio=-1, erp=0.2, maxForce=200, physicsClientId=client)
        super().__init__(client, body, TCP_BELOW_PALM_M, yaw_rad)
        self._finger_target = FINGER_TRAVEL_M
        self.set_opening(2 * FINGER_TRAVEL_M, instant=True)

    # -- state ---------------------------------------------------------------------------------
    def opening_m(self) -> float:
        q0 = pb.getJointState(self.body, 0, physicsClientId=self.client)[0]
        q1 = pb.getJointState(self.body, 1, physicsClientId=self.client)[0]
        return max(0.0, q0 + q1)

    # -- the jaws ------------------------------------------------------------------------------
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

    # -- internals -----------------------------------------------------------------------------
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
