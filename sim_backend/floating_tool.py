"""A floating tool in PyBullet driven like an arm's TCP: the body hangs on a fixed
constraint whose target moves along straight lines, under a force limit, so a tool that
meets something stops there (a force-limited descent), as on the UR5e.

The jaw gripper and the suction cup are both such tools; the cell mounts one at a time.
"""

from __future__ import annotations

import math

import pybullet as pb

SIM_HZ = 240  # 120 Hz lets grasped blocks slip (FIELD-NOTES)
PARKED_OFFSET_M = (0.0, 0.8, 0.0)  # an unmounted tool waits here from home, out of every view


class FloatingTool:
    """`body` with its TCP `tcp_below_m` below the base origin, along the tool's axis."""

    def __init__(self, client: int, body: int, tcp_below_m: float, yaw_rad: float = 0.0):
        self.client = client
        self.body = body
        self.tcp_below_m = tcp_below_m
        pos, _ = pb.getBasePositionAndOrientation(body, physicsClientId=client)
        orn = pb.getQuaternionFromEuler((0.0, 0.0, yaw_rad))
        self.anchor = pb.createConstraint(
            body,
            -1,
            -1,
            -1,
            pb.JOINT_FIXED,
            (0, 0, 0),
            (0, 0, 0),
            pos,
            childFrameOrientation=orn,
            physicsClientId=client,
        )
        self.max_force_n = 120.0
        self._target_base = tuple(pos)
        self._target_yaw = yaw_rad

    # -- state ---------------------------------------------------------------------------------
    def tcp(self) -> tuple[float, float, float, float]:
        """Actual (x, y, z, yaw) of the TCP."""
        pos, orn = pb.getBasePositionAndOrientation(self.body, physicsClientId=self.client)
        yaw = pb.getEulerFromQuaternion(orn)[2]
        return pos[0], pos[1], pos[2] - self.tcp_below_m, yaw

    # -- motion --------------------------------------------------------------------------------
    def teleport(self, tcp_xyz: tuple[float, float, float], yaw_rad: float) -> None:
        """Jump through free space (nothing held, path above every object)."""
        base = (tcp_xyz[0], tcp_xyz[1], tcp_xyz[2] + self.tcp_below_m)
        orn = pb.getQuaternionFromEuler((0.0, 0.0, yaw_rad))
        pb.resetBasePositionAndOrientation(self.body, base, orn, physicsClientId=self.client)
        pb.resetBaseVelocity(self.body, (0, 0, 0), (0, 0, 0), physicsClientId=self.client)
        self._hold(base, yaw_rad)

    def park(self, home_xyz: tuple[float, float, float]) -> None:
        """Out of the way while the other tool works (a tool rack beside the cell)."""
        self.teleport(tuple(h + o for h, o in zip(home_xyz, PARKED_OFFSET_M)), 0.0)

    def move_linear(
        self,
        tcp_xyz: tuple[float, float, float],
        speed_mps: float,
        settle_steps: int = 6,
        yaw_rad: float | None = None,
    ) -> None:
        """Move the TCP target along a straight line (turning to `yaw_rad` on the way, else
        at constant yaw), stepping physics."""
        start, yaw0 = self._target_base, self._target_yaw
        goal = (tcp_xyz[0], tcp_xyz[1], tcp_xyz[2] + self.tcp_below_m)
        turn = 0.0 if yaw_rad is None else (yaw_rad - yaw0 + math.pi) % (2 * math.pi) - math.pi
        dist = max(math.dist(start, goal), abs(turn) * 0.05)  # 1 rad counts as 5 cm
        steps = max(1, math.ceil(dist / (speed_mps / SIM_HZ)))
        for i in range(1, steps + 1):
            f = i / steps
            self._hold(tuple(s + f * (g - s) for s, g in zip(start, goal)), yaw0 + f * turn)
            self.step()
        for _ in range(settle_steps):
            self.step()

    def step(self) -> None:
        pb.stepSimulation(physicsClientId=self.client)

    def _hold(self, base: tuple[float, float, float], yaw_rad: float) -> None:
        self._target_base = base
        self._target_yaw = yaw_rad
        orn = pb.getQuaternionFromEuler((0.0, 0.0, yaw_rad))
        pb.changeConstraint(
            self.anchor,
            base,
            jointChildFrameOrientation=orn,
            maxForce=self.max_force_n,
            physicsClientId=self.client,
        )
