"""A floating suction cup in PyBullet (sim_backend.floating_tool) with a vacuum model.

Vacuum on: the cup seals on what its lip touches, and a fixed constraint, limited to the
cup's holding force, ties that body (or link) to the cup. What pulls harder than that (a
heavy object, a drawer on its rails, a fixed cabinet) tears the seal: the body falls
behind the cup, and once it is `SEAL_SLIP_M` off, the seal is gone, as air rushes in.
The vacuum signal is the seal, as a real cup's vacuum switch reports it; nothing here
asks which body the simulator moved.
"""

from __future__ import annotations

from dataclasses import dataclass

import pybullet as pb

from robot.suction import CUP_RADIUS_M
from sim_backend.floating_tool import FloatingTool

CUP_HEIGHT_M = 0.02
SHAFT_RADIUS_M = 0.012
SHAFT_LENGTH_M = 0.16
# 32 mm cup at -60 kPa: ~48 N in theory; half of it with the usual safety factor of two.
HOLD_FORCE_N = 24.0
SEAL_SLIP_M = 0.006  # the object this far from where it sealed: the seal is broken
SEAL_CHECK_STEPS = 8  # the vacuum switch is read at 30 Hz
LIP_TOLERANCE_M = 0.003  # contacts this close to the cup's face count as on its lip


@dataclass(frozen=True)
class Seal:
    constraint: int
    body: int
    link: int
    at_object: tuple[float, float, float]  # the sealed point in the object's (link's) frame


class SuctionCup(FloatingTool):
    """TCP: the centre of the cup's face."""

    def __init__(self, client: int, tcp_xyz: tuple[float, float, float]):
        # one body: the cup at the bottom of its shaft; the base origin at the cup's centre
        shapes = pb.createCollisionShapeArray(
            [pb.GEOM_CYLINDER, pb.GEOM_CYLINDER],
            radii=[CUP_RADIUS_M, SHAFT_RADIUS_M],
            lengths=[CUP_HEIGHT_M, SHAFT_LENGTH_M],
            collisionFramePositions=[(0, 0, 0), (0, 0, (CUP_HEIGHT_M + SHAFT_LENGTH_M) / 2)],
            physicsClientId=client,
        )
        visual = pb.createVisualShapeArray(
            [pb.GEOM_CYLINDER, pb.GEOM_CYLINDER],
            radii=[CUP_RADIUS_M, SHAFT_RADIUS_M],
            lengths=[CUP_HEIGHT_M, SHAFT_LENGTH_M],
            visualFramePositions=[(0, 0, 0), (0, 0, (CUP_HEIGHT_M + SHAFT_LENGTH_M) / 2)],
            rgbaColors=[(0.15, 0.35, 0.8, 1), (0.3, 0.3, 0.32, 1)],
            physicsClientId=client,
        )
        base = (tcp_xyz[0], tcp_xyz[1], tcp_xyz[2] + CUP_HEIGHT_M / 2)
        body = pb.createMultiBody(0.4, shapes, visual, base, physicsClientId=client)
        pb.changeDynamics(body, -1, lateralFriction=1.0, physicsClientId=client)
        super().__init__(client, body, CUP_HEIGHT_M / 2)
        self.seal: Seal | None = None
        self._steps = 0

    # -- the vacuum ----------------------------------------------------------------------------
    def lip_contact(self) -> tuple[int, int] | None:
        """(body, link) the cup's face touches, the one with the most contact points there."""
        x, y, z, _ = self.tcp()
        counts: dict[tuple[int, int], int] = {}
        for c in pb.getContactPoints(bodyA=self.body, physicsClientId=self.client):
            px, py, pz = c[5]  # on the cup
            on_face = (
                abs(pz - z) <= LIP_TOLERANCE_M
                and (px - x) ** 2 + (py - y) ** 2 <= (CUP_RADIUS_M + LIP_TOLERANCE_M) ** 2
            )
            if on_face and c[8] <= LIP_TOLERANCE_M:  # contact distance: touching
                key = (c[2], c[4])
                counts[key] = counts.get(key, 0) + 1
        return max(counts, key=counts.get) if counts else None

    def vacuum_on(self) -> bool:
        """Suck; True when the cup sealed on something."""
        if self.seal is not None:
            return True
        touched = self.lip_contact()
        if touched is None:
            return False
        body, link = touched
        c = self.client
        cup_pos, cup_orn = pb.getBasePositionAndOrientation(self.body, physicsClientId=c)
        if link == -1:
            obj_pos, obj_orn = pb.getBasePositionAndOrientation(body, physicsClientId=c)
        else:
            state = pb.getLinkState(body, link, computeForwardKinematics=True, physicsClientId=c)
            obj_pos, obj_orn = state[4], state[5]  # the link frame (URDF), as constraints use
        inv_pos, inv_orn = pb.invertTransform(obj_pos, obj_orn)
        rel_pos, rel_orn = pb.multiplyTransforms(inv_pos, inv_orn, cup_pos, cup_orn)
        face_pos, _ = pb.multiplyTransforms(inv_pos, inv_orn, self.tcp()[:3], (0, 0, 0, 1))
        constraint = pb.createConstraint(
            self.body,
            -1,
            body,
            link,
            pb.JOINT_FIXED,
            (0, 0, 0),
            (0, 0, 0),
            rel_pos,
            childFrameOrientation=rel_orn,
            physicsClientId=c,
        )
        pb.changeConstraint(constraint, maxForce=HOLD_FORCE_N, physicsClientId=c)
        self.seal = Seal(constraint, body, link, tuple(face_pos))
        return True

    def vacuum_off(self) -> None:
        if self.seal is not None:
            pb.removeConstraint(self.seal.constraint, physicsClientId=self.client)
            self.seal = None

    def check_seal(self) -> bool:
        """The vacuum switch: is the seal intact? A torn one is gone for good."""
        seal = self.seal
        if seal is None:
            return False
        c = self.client
        if seal.link == -1:
            pos, orn = pb.getBasePositionAndOrientation(seal.body, physicsClientId=c)
        else:
            state = pb.getLinkState(
                seal.body, seal.link, computeForwardKinematics=True, physicsClientId=c
            )
            pos, orn = state[4], state[5]
        sealed_at, _ = pb.multiplyTransforms(pos, orn, seal.at_object, (0, 0, 0, 1))
        x, y, z, _ = self.tcp()
        if sum((a - b) ** 2 for a, b in zip(sealed_at, (x, y, z))) > SEAL_SLIP_M**2:
            self.vacuum_off()
            return False
        return True

    def release(self) -> None:
        self.vacuum_off()

    def step(self) -> None:
        super().step()
        self._steps += 1
        if self.seal is not None and self._steps % SEAL_CHECK_STEPS == 0:
            self.check_seal()
