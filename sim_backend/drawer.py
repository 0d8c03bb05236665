"""Drawer-Pick's scene: the cabinet (assets/cabinet.urdf) with one object in its drawer.

The cabinet turns by a multiple of 90 degrees about the bin's centre and shifts a little,
so the scene keeps the C4 symmetry the networks assume. Half of the scenes start with the
drawer closed (the object hidden under the cabinet's top); the others with it open wide
enough to pick through (placement "unreachable" forces closed, "reachable" open).
"""

from __future__ import annotations

import math
from importlib import resources

import numpy as np
import pybullet as pb

from robot.placement import Placement, PlacementRegion
from robot.workspace import Workspace
from sim_backend.bodies import spawn_box, spawn_cylinder

DRAWER_JOINT = 0
DRAWER_TRAVEL_M = 0.11
OPEN_RANGE_M = (0.07, DRAWER_TRAVEL_M)  # an open drawer at reset: its object fully in view
# the cabinet's extent along its axis, back to the bar of a fully open drawer: -0.06..0.23
AXIS_OFFSET_M = -0.085  # the carcass centre from the bin's centre, so that extent is centred
SHIFT_M = 0.025  # +- along and across the axis
# Rails: a drawer pulled open stays open (Coulomb friction of the slide) and slows down
# (viscous damping) instead of sliding on after the jaws stop.
SLIDE_FRICTION_N = 2.0
SLIDE_DAMPING = 2.0
FLOOR_TOP_M = 0.012  # the drawer floor's top above the table (cabinet.urdf)
DRAWER_FACE_INSIDE_M = 0.052  # the front panel's inner face from the carcass centre
OBJECT_X_IN_DRAWER_M = (0.026, 0.034)  # the object's centre behind that face
OBJECT_RGBA = (0.85, 0.08, 0.06, 1.0)
OBJECT_MASS_KG = 0.1


def spawn_cabinet(
    client: int, workspace: Workspace, xy: tuple[float, float], yaw_rad: float, opening_m: float
) -> int:
    urdf = resources.files("sim_backend.assets") / "cabinet.urdf"
    cabinet = pb.loadURDF(
        str(urdf),
        (xy[0], xy[1], workspace.table_z_m),
        pb.getQuaternionFromEuler((0, 0, yaw_rad)),
        useFixedBase=True,
        physicsClientId=client,
    )
    pb.changeDynamics(
        cabinet,
        DRAWER_JOINT,
        jointDamping=SLIDE_DAMPING,
        lateralFriction=0.6,
        physicsClientId=client,
    )
    pb.setJointMotorControl2(
        cabinet,
        DRAWER_JOINT,
        pb.VELOCITY_CONTROL,
        targetVelocity=0.0,
        force=SLIDE_FRICTION_N,
        physicsClientId=client,
    )
    pb.resetJointState(cabinet, DRAWER_JOINT, opening_m, 0.0, physicsClientId=client)
    return cabinet


def drawer_opening_m(client: int, cabinet: int) -> float:
    """For tests and scene descriptions only (never for success)."""
    return float(pb.getJointState(cabinet, DRAWER_JOINT, physicsClientId=client)[0])


def spawn_object(client: int, rng: np.random.Generator, xyz, yaw_rad: float) -> int:
    """A procedural object with a flat top a suction cup seals on: a box or a cylinder."""
    if rng.random() < 0.5:
        half = (float(rng.uniform(0.016, 0.022)), float(rng.uniform(0.016, 0.022)))
        height = float(rng.uniform(0.02, 0.028))
        xyz = (xyz[0], xyz[1], xyz[2] + height / 2 + 1e-4)
        return spawn_box(
            client, (*half, height / 2), xyz, yaw_rad, OBJECT_RGBA, OBJECT_MASS_KG, 0.0
        )
    radius, height = float(rng.uniform(0.016, 0.021)), float(rng.uniform(0.02, 0.028))
    xyz = (xyz[0], xyz[1], xyz[2] + height / 2 + 1e-4)
    return spawn_cylinder(client, radius, height, xyz, yaw_rad, OBJECT_RGBA, OBJECT_MASS_KG)


def drawer_scene(
    client: int,
    workspace: Workspace,
    rng: np.random.Generator,
    region: PlacementRegion,
    placement: Placement,
) -> list[int]:
    """[the object, the cabinet]."""
    closed = rng.random() < 0.5 if placement == "any" else placement == "unreachable"
    opening = 0.0 if closed else float(rng.uniform(*OPEN_RANGE_M))
    yaw = int(rng.integers(4)) * math.pi / 2
    along, across = (float(v) for v in rng.uniform(-SHIFT_M, SHIFT_M, size=2))
    c, s = math.cos(yaw), math.sin(yaw)
    a = AXIS_OFFSET_M + along
    x = workspace.center_x_m + c * a - s * across
    y = workspace.center_y_m + s * a + c * across
    cabinet = spawn_cabinet(client, workspace, (x, y), yaw, opening)
    # the object in the drawer's front part, where an open drawer shows it
    behind = float(rng.uniform(*OBJECT_X_IN_DRAWER_M))
    sideways = float(rng.uniform(-0.03, 0.03))
    d = DRAWER_FACE_INSIDE_M - behind + opening  # from the carcass centre, along the axis
    ox = x + c * d - s * sideways
    oy = y + s * d + c * sideways
    body = spawn_object(
        client, rng, (ox, oy, workspace.table_z_m + FLOOR_TOP_M), float(rng.uniform(0, math.pi))
    )
    return [body, cabinet]
