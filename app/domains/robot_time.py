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


class MotionClock:
    """A session's robot time, one primitive at a time: a Push or a Drag is measured from
    where its pre-primitive left the fingers; a pose the arm refused moved nothing (a capture
    only). The one count that metrics.csv replays, stage ends and production share."""

    def __init__(self, model: MotionModel) -> None:
        self.model = model
        self.seconds = 0.0
        self._pre_at: tuple[float, float] | None = None

    def add(self, name: str, x_m: float, y_m: float, fault: str | None = None) -> float:
        moved = 0.0
        if name in LATERAL and self._pre_at is not None:
            moved = math.hypot(x_m - self._pre_at[0], y_m - self._pre_at[1])
        self._pre_at = (x_m, y_m) if name in PRE else None
        refused = fault == OUT_OF_REACH
        spent = self.model.capture_s if refused else self.model.primitive_s(name, moved)
        self.seconds += spent
        return spent


def _replay(metrics_csv: Path, model: MotionModel, workspace: Workspace):
    """(row, the clock after it) for each row of a run's metrics.csv."""
    clock = MotionClock(model)
    with Path(metrics_csv).open() as f:
        for row in csv.DictReader(f):
            x, y = workspace.pixel_to_world(float(row["row"] or 0), float(row["col"] or 0))
            clock.add(row["primitive"], x, y, row.get("fault"))
            yield row, clock


def session_seconds(metrics_csv: Path, model: MotionModel, workspace: Workspace) -> list[float]:
    """The cumulative robot time after each row of a run's metrics.csv (one per primitive)."""
    return [clock.seconds for _, clock in _replay(metrics_csv, model, workspace)]


def reset_s(reset: str, picked: bool, model: MotionModel) -> float:
    """An autonomous reset after an episode's main pick: a block task places the held block
    at random, or after a failed pick first grasps it again (app.domains.resets.reset_block); the
    other tasks' resets are the operator's (prompts), not counted as robot time."""
    if reset != "block-centroid":
        return 0.0
    place = model.primitive_s("place")
    return place if picked else model.primitive_s("pick") + place


def stage_seconds(
    metrics_csv: Path, stage: str, model: MotionModel, workspace: Workspace, reset: str
) -> float:
    """A stage's robot time from metrics.csv: its primitives, and the autonomous reset after
    each main pick."""
    total, before = 0.0, 0.0
    for row, clock in _replay(metrics_csv, model, workspace):
        if row["stage"] == stage:
            total += clock.seconds - before
            if row["policy"] == "main":
                total += reset_s(reset, row["success"] in ("1", "True"), model)
        before = clock.seconds
    return total
