"""What a session would cost on the real cell: each primitive's duration estimated from its
path (the straight segments the UR5e backend moves along) and the speeds and accelerations
of the cell file, or ur_rtde's moveL/moveJ defaults without one.

Each straight move follows a trapezoidal speed profile (accelerate, cruise, brake), as the
UR controller's moveL/moveJ blend-free moves do. A primitive starts from and ends at the
home pose, except the pre-primitives, which leave the fingers where the push or drag
starts; each step also costs one depth capture. The figures are estimates (the joint move
home, the gripper's stroke and the capture are constants); the paper reports 200-300
supporting steps as 45 min to 1.3 h on its cell.
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass
from pathlib import Path

from robot.types import OUT_OF_REACH
from robot.workspace import Workspace

PRE = ("pre-push", "pre-drag")
LATERAL = ("push", "drag")


@dataclass(frozen=True)
class MotionModel:
    speed_mps: float = 0.25  # ur_rtde moveL defaults (RTDEControlInterface.moveL)
    accel_mps2: float = 1.2
    joint_speed_rps: float = 1.05  # ur_rtde moveJ defaults
    joint_accel_rps2: float = 1.4
    approach_m: float = 0.10  # the cell file's default: above a target first
    contact_speed_mps: float = 0.02  # a closed descent to contact (pre-push, pre-drag)
    home_travel_rad: float = 1.2  # the largest joint's travel between home and the bin
    gripper_s: float = 1.0  # a 2F-140 stroke at full speed (~150 mm/s over 140 mm)
    capture_s: float = 0.6  # a Zivid 2+ M130 capture and its transfer, per step

    @classmethod
    def from_cell_file(cls, path: Path) -> MotionModel:
        from robot.cell_file import load_cell_file

        arm = load_cell_file(path).arm
        return cls(
            speed_mps=arm.speed_mps,
            accel_mps2=arm.accel_mps2,
            joint_speed_rps=arm.joint_speed_rps,
            joint_accel_rps2=arm.joint_accel_rps2,
            approach_m=arm.approach_m,
            contact_speed_mps=arm.contact_speed_mps,
        )

    @staticmethod
    def trapezoid_s(distance: float, speed: float, accel: float) -> float:
        """A rest-to-rest move: cruising at `speed` if it is reached, else a triangle."""
        if distance <= 0:
            return 0.0
        if distance >= speed * speed / accel:
            return distance / speed + speed / accel
        return 2.0 * math.sqrt(distance / accel)

    def line_s(self, distance: float) -> float:
        return self.trapezoid_s(distance, self.speed_mps, self.accel_mps2)

    @property
    def home_s(self) -> float:
        """A moveJ between home and above the bin."""
        return self.trapezoid_s(self.home_travel_rad, self.joint_speed_rps, self.joint_accel_rps2)

    def primitive_s(self, name: str, moved_m: float = 0.0) -> float:
        """One primitive; `moved_m`: a push's or drag's length along the table."""
        down = self.line_s(self.approach_m)
        if name in ("pick", "place"):  # home, above, down, jaws, up, home
            return self.capture_s + 2 * self.home_s + 2 * down + self.gripper_s
        if name in PRE:  # home, above, down to contact: the fingers stay there
            return self.capture_s + self.home_s + self.approach_m / self.contact_speed_mps
        if name in LATERAL:  # along the table, then up and home
            return self.capture_s + self.line_s(moved_m) + down + self.home_s
        return self.capture_s + self.home_s  # home


def session_seconds(metrics_csv: Path, model: MotionModel, workspace: Workspace) -> list[float]:
    """The cumulative robot time after each row of a run's metrics.csv (one per primitive)."""
    total, out, start = 0.0, [], None
    with Path(metrics_csv).open() as f:
        for row in csv.DictReader(f):
            name = row["primitive"]
            x, y = workspace.pixel_to_world(float(row["row"] or 0), float(row["col"] or 0))
            moved = 0.0
            if name in LATERAL and start is not None:
                moved = math.hypot(x - start[0], y - start[1])
            start = (x, y) if name in PRE else None
            total += model.primitive_s(name, moved)
            out.append(total)
    return out


def reset_s(reset: str, picked: bool, model: MotionModel) -> float:
    """An autonomous reset after an episode's main pick: a block task places the held block
    at random, or after a failed pick first grasps it again (app.resets.reset_block); the
    other tasks' resets are the operator's (prompts), not counted as robot time."""
    if reset != "block-centroid":
        return 0.0
    place = model.primitive_s("place")
    return place if picked else model.primitive_s("pick") + place


def stage_seconds(
    metrics_csv: Path, stage: str, model: MotionModel, workspace: Workspace, reset: str
) -> float:
    """A stage's robot time from its rows of metrics.csv: every primitive, and the
    autonomous reset after each main pick."""
    total, start = 0.0, None
    with Path(metrics_csv).open() as f:
        for row in csv.DictReader(f):
            if row["stage"] != stage:
                continue
            name = row["primitive"]
            x, y = workspace.pixel_to_world(float(row["row"] or 0), float(row["col"] or 0))
            moved = math.hypot(x - start[0], y - start[1]) if name in LATERAL and start else 0.0
            start = (x, y) if name in PRE else None
            refused = row["fault"] == OUT_OF_REACH  # the arm did not move: a capture only
            total += model.capture_s if refused else model.primitive_s(name, moved)
            if row["policy"] == "main":
                total += reset_s(reset, row["success"] in ("1", "True"), model)
    return total
