"""Tasks as data: Tables II-IV of the paper (sigma, beta, primitives, discretisation)."""

from __future__ import annotations

from dataclasses import dataclass

from robot.placement import PlacementRegion
from robot.types import Primitive


class TaskError(ValueError):
    """An unknown task name or an inconsistent task definition."""


@dataclass(frozen=True)
class PolicySpec:
    """One policy's primitives (in sequence) and its action discretisation (Table IV)."""

    primitives: tuple[Primitive, ...]
    pixels: int = 128
    rotations: int = 16  # bins over [0, pi); non-grasping primitives use only (x, y)

    @property
    def planar_only(self) -> bool:
        return not any(p.is_grasping for p in self.primitives)

    def describe(self) -> str:
        acts = " -> ".join(p.value for p in self.primitives)
        space = f"xy {self.pixels}^2" + ("" if self.planar_only else f" x psi {self.rotations}")
        return f"{acts} ({space})"


@dataclass(frozen=True)
class TaskSpec:
    name: str
    summary: str
    sigma: float  # Table III: the main policy acts while V^M(s) >= sigma
    beta: float | None  # Table II: bonus reward; None = value-based reward only
    bonus_condition: str | None
    main: PolicySpec
    support: PolicySpec
    scene: str  # scene generator of the sim backend
    reset: str  # autonomous reset routine (app.resets)
    region: PlacementRegion = PlacementRegion()  # where scenes and resets put objects


PICK_MAIN = PolicySpec((Primitive.PICK,))

TASKS: dict[str, TaskSpec] = {
    t.name: t
    for t in (
        TaskSpec(
            name="block-pick",
            summary="pick one block; half the time it lies outside the main arm's reach and "
                    "the supporting policy picks and re-places it",
            sigma=0.5, beta=0.05, bonus_condition="pick success",
            main=PICK_MAIN,
            support=PolicySpec((Primitive.PICK, Primitive.PLACE)),
            scene="single-block", reset="block-centroid",
        ),
        TaskSpec(
            name="block-push",
            summary="pick one block; out of reach, the supporting policy pushes it back",
            sigma=0.5, beta=0.05, bonus_condition="pick success",
            main=PICK_MAIN,
            support=PolicySpec((Primitive.PRE_PUSH, Primitive.PUSH), rotations=1),
            scene="single-block", reset="block-centroid",
        ),
    )
}


def get_task(name: str) -> TaskSpec:
    try:
        return TASKS[name]
    except KeyError:
        raise TaskError(f"unknown task {name!r}; choose one of: {', '.join(TASKS)}") from None
