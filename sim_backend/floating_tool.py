"""A floating tool in PyBullet driven like an arm's TCP: the body hangs on a fixed
constraint whose target moves along straight lines, under a force limit, so a tool that
meets something stops there (a force-limited descent), as on the UR5e.

The jaw gripper and the suction cup are both such tools; the cell mounts one at a time.
"""

from __future__ import annotations

import math

import numpy as np
import pybullet as pb

from robot.types import angles_of, tool_rotation

SIM_HZ = 240  # 120 Hz lets grasped blocks slip (FIELD-NOTES)
Orientation = tuple[float, float, float]  # (yaw, phi, theta): robot.types.tool_rotation
PARKED_OFFSET_M = (0.0, 0.8, 0.0)  # an unmounted tool waits here from home, out of every view


def quaternion(rotation: Orientation) -> tuple[float, float, float, float]:
    """PyBullet's (x, y, z, w) of a tool orientation: Rz(yaw) Rx(phi) Ry(theta) composed."""
    yaw, phi, theta = rotation
    origin = (0.0, 0.0, 0.0)
    qz = (0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2))
    qx = (math.sin(phi / 2), 0.0, 0.0, math.cos(phi / 2))
    qy = (0.0, math.sin(theta / 2), 0.0, math.cos(theta / 2))
    _, q = pb.multiplyTransforms(origin, qz, origin, qx)
    _, q = pb.multiplyTransforms(origin, q, origin, qy)
    return q


class FloatingTool:
    """`body` with its TCP `tcp_below_m` below the base origin, along the tool's axis."""

    def __init__(self, client: int, body: int, tcp_below_m: float, yaw_rad: float = 0.0):
        self.client = client
        self.body = body
        self.tcp_below_m = tcp_below_m
        pos, _ = pb.getBasePositionAndOrientation(body, physicsClientId=client)
        orn = quaternion((yaw_rad, 0.0, 0.0))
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
        self._target_rot: Orientation = (yaw_rad, 0.0, 0.0)
        self._oriented_as: tuple[Orientation, tuple, tuple] | None = None

    # -- state ---------------------------------------------------------------------------------
    def _axes(self) -> tuple[tuple[float, ...], np.ndarray]:
        pos, orn = pb.getBasePositionAndOrientation(self.body, physicsClientId=self.client)
        m = np.array(pb.getMatrixFromQuaternion(orn)).reshape(3, 3)
        return pos, m

    def tcp(self) -> tuple[float, float, float, float]:
        """Actual (x, y, z, yaw) of the TCP: `tcp_below_m` down the tool's axis."""
        x, y, z, yaw, _, _ = self.tcp_full()
        return x, y, z, yaw

    def tcp_full(self) -> tuple[float, float, float, float, float, float]:
        """Actual (x, y, z, yaw, phi, theta) of the TCP."""
        pos, m = self._axes()
        tip = np.asarray(pos) - self.tcp_below_m * m[:, 2]
        return (float(tip[0]), float(tip[1]), float(tip[2]), *angles_of(m))

    def _oriented(self, rotation: Orientation) -> tuple[tuple, tuple]:
        """The tool's axis and quaternion at `rotation`, kept while it stays the same: a
        linear move holds one orientation over hundreds of physics steps, and recomputing
        both at each step cost a sixth of a pick's time (issue 36)."""
        if self._oriented_as is None or self._oriented_as[0] != rotation:
            axis = tuple(float(a) for a in tool_rotation(*rotation)[:, 2])
            self._oriented_as = (rotation, axis, quaternion(rotation))
        return self._oriented_as[1], self._oriented_as[2]

    def _base_for(self, tcp_xyz: tuple[float, float, float], rotation: Orientation) -> tuple:
        (ax, ay, az), _ = self._oriented(rotation)
        x, y, z = tcp_xyz
        below = self.tcp_below_m
        return (float(x + below * ax), float(y + below * ay), float(z + below * az))

    # -- motion --------------------------------------------------------------------------------
    def teleport(
        self,
        tcp_xyz: tuple[float, float, float],
        yaw_rad: float,
        tilts: tuple[float, float] = (0.0, 0.0),
    ) -> None:
        """Jump through free space (nothing held, path above every object); `tilts`: the
        tool's (phi, theta)."""
        rotation = (yaw_rad, *tilts)
        base = self._base_for(tcp_xyz, rotation)
        pb.resetBasePositionAndOrientation(
            self.body, base, self._oriented(rotation)[1], physicsClientId=self.client
        )
        pb.resetBaseVelocity(self.body, (0, 0, 0), (0, 0, 0), physicsClientId=self.client)
        self._hold(base, rotation)

    def park(self, home_xyz: tuple[float, float, float]) -> None:
        """Out of the way while the other tool works (a tool rack beside the cell)."""
        self.teleport(tuple(h + o for h, o in zip(home_xyz, PARKED_OFFSET_M)), 0.0)

    def move_linear(
        self,
        tcp_xyz: tuple[float, float, float],
        speed_mps: float,
        settle_steps: int = 6,
        yaw_rad: float | None = None,
        tilts: tuple[float, float] | None = None,
    ) -> None:
        """Move the TCP target along a straight line (turning to `yaw_rad` and `tilts` on
        the way, else at a constant orientation), stepping physics."""
        start, (yaw0, phi0, theta0) = self._target_base, self._target_rot
        (ax, ay, az), _ = self._oriented(self._target_rot)
        below = self.tcp_below_m  # in Python floats: numpy scalars cost at every step
        start_xyz = (start[0] - below * ax, start[1] - below * ay, start[2] - below * az)
        turn = 0.0 if yaw_rad is None else (yaw_rad - yaw0 + math.pi) % (2 * math.pi) - math.pi
        phi1, theta1 = (phi0, theta0) if tilts is None else tilts
        tilt = max(abs(phi1 - phi0), abs(theta1 - theta0))
        dist = max(math.dist(start_xyz, tcp_xyz), (abs(turn) + tilt) * 0.05)  # 1 rad: 5 cm
        steps = max(1, math.ceil(dist / (speed_mps / SIM_HZ)))
        turning = turn != 0.0 or tilt != 0.0
        rot = self._target_rot
        (sx, sy, sz), (gx, gy, gz) = start_xyz, tcp_xyz
        for i in range(1, steps + 1):
            f = i / steps
            if turning:
                rot = (yaw0 + f * turn, phi0 + f * (phi1 - phi0), theta0 + f * (theta1 - theta0))
                (ax, ay, az), _ = self._oriented(rot)
            # _hold(_base_for(tip, rot)) inlined: the same floats, without two calls a step
            x, y, z = sx + f * (gx - sx), sy + f * (gy - sy), sz + f * (gz - sz)
            self._hold((x + below * ax, y + below * ay, z + below * az), rot)
            self.step()
        for _ in range(settle_steps):
            self.step()

    def step(self) -> None:
        pb.stepSimulation(physicsClientId=self.client)

    def _hold(self, base: tuple[float, float, float], rotation: Orientation) -> None:
        self._target_base = base
        self._target_rot = rotation
        pb.changeConstraint(
            self.anchor,
            base,
            jointChildFrameOrientation=self._oriented(rotation)[1],
            maxForce=self.max_force_n,
            physicsClientId=self.client,
        )
