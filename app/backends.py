"""The one registry of cell backends, chosen by name (`--backend sim|...`).

Backends are imported lazily so that a missing optional SDK only matters when its backend
is asked for. No other module branches on which backend runs.
"""

from __future__ import annotations

from typing import Any, Callable

from app.tasks import TaskSpec
from robot.interfaces import Cell
from robot.types import RobotError
from robot.workspace import Workspace


def _sim(workspace: Workspace, task: TaskSpec, seed: int, options: dict[str, Any]) -> Cell:
    from sim_backend.cell import SimCell, SimConfig

    unknown = set(options) - {"placement", "objects"}
    if unknown:
        raise RobotError(f"the sim backend has no option(s) {', '.join(sorted(unknown))}")
    return SimCell(workspace, SimConfig(seed=seed, scene=task.scene, region=task.region,
                                        main_reach_limited=task.main_reach_limited, **options))


def _ur5e(workspace: Workspace, task: TaskSpec, seed: int, options: dict[str, Any]) -> Cell:
    from robot.cell_file import load_cell_file
    from robot.ur5e.cell import UR5eCell

    unknown = set(options) - {"cell_file"}
    if unknown:
        raise RobotError(f"the ur5e backend has no option(s) {', '.join(sorted(unknown))}")
    if "cell_file" not in options:
        raise RobotError("the ur5e backend needs --cell cell.toml (see cell.example.toml)")
    # the cell file's workspace box (in the robot base frame) replaces the default one
    return UR5eCell(load_cell_file(options["cell_file"]))


BACKENDS: dict[str, Callable[[Workspace, TaskSpec, int, dict[str, Any]], Cell]] = {
    "sim": _sim, "ur5e": _ur5e}


def make_cell(name: str, workspace: Workspace, task: TaskSpec, seed: int,
              options: dict[str, Any] | None = None) -> Cell:
    if name not in BACKENDS:
        raise RobotError(f"unknown backend {name!r}; choose one of: {', '.join(BACKENDS)}")
    return BACKENDS[name](workspace, task, seed, options or {})
