"""The one registry of cell backends, chosen by name (`--backend sim|...`).

Backends are imported lazily so that a missing optional SDK only matters when its backend
is asked for. No other module branches on which backend runs.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from app.domains.tasks import TaskSpec
from robot.interfaces import Cell
from robot.types import RobotError, Tool
from robot.workspace import Workspace


def _sim(
    workspace: Workspace,
    task: TaskSpec,
    seed: int,
    options: dict[str, Any],
    speed_scale: float = 1.0,
) -> Cell:
    from sim_backend.cell import SimCell, SimConfig

    unknown = set(options) - {"placement", "objects", "object_dir"}
    if unknown:
        raise RobotError(f"the sim backend has no option(s) {', '.join(sorted(unknown))}")
    return SimCell(
        workspace,
        SimConfig(
            seed=seed,
            scene=task.scene,
            region=task.region,
            main_reach_limited=task.main_reach_limited,
            suction=Tool.SUCTION in task.tools,
            **options,
        ),
    )


def _ur5e(
    workspace: Workspace,
    task: TaskSpec,
    seed: int,
    options: dict[str, Any],
    speed_scale: float = 1.0,
) -> Cell:
    from robot.cell_file import load_cell_file
    from robot.ur5e.cell import UR5eCell

    unknown = set(options) - {"cell_file"}
    if unknown or "cell_file" not in options:
        raise RobotError(
            "the ur5e backend takes exactly one option, cell_file "
            f"(got {', '.join(sorted(options)) or 'none'})"
        )
    if Tool.SUCTION in task.tools:  # before anything connects
        raise RobotError(
            f"{task.name} needs a suction gripper (Table III: S); the ur5e backend drives "
            "only the Robotiq 2F-140 jaws so far: train it on --backend sim"
        )
    # the cell file's workspace box (in the robot base frame) replaces the default one
    return UR5eCell(load_cell_file(options["cell_file"]), speed_scale=speed_scale)


@dataclass(frozen=True)
class Backend:
    make: Callable[..., Cell]
    needs_cell_file: bool  # a real cell: `--cell cell.toml`
    operator: str  # who answers reset prompts by default: "auto" (the mock) or "console"


BACKENDS: dict[str, Backend] = {
    "sim": Backend(_sim, needs_cell_file=False, operator="auto"),
    "ur5e": Backend(_ur5e, needs_cell_file=True, operator="console"),
}


def check_speed_scale(name: str, speed_scale: float) -> float:
    if not 0.0 < speed_scale <= 1.0:
        raise RobotError(f"--speed-scale must lie in (0, 1], got {speed_scale}")
    if speed_scale != 1.0 and not get_backend(name).needs_cell_file:
        raise RobotError(f"--speed-scale is for a real cell, not --backend {name}")
    return speed_scale


def get_backend(name: str) -> Backend:
    if name not in BACKENDS:
        raise RobotError(f"unknown backend {name!r}; choose one of: {', '.join(BACKENDS)}")
    return BACKENDS[name]


def backend_options(
    name: str, cell_file: Path | None, production: bool = False, object_dir: Path | None = None
) -> dict[str, Any]:
    """The options a new run stores for its backend; a cell file is validated now, before
    anything connects or moves (`production`: picked objects need somewhere to go), and an
    object directory is read (`object_dir`: the sim's meshes in GraspNet's layout)."""
    backend = get_backend(name)
    if object_dir is not None and backend.needs_cell_file:
        raise RobotError(f"--object-dir is for the sim, not --backend {name}")
    if not backend.needs_cell_file:
        if cell_file is not None:
            raise RobotError(f"--cell is for a real cell, not --backend {name}")
        if object_dir is None:
            return {}
        from sim_backend.object_sets import graspnet_objects

        graspnet_objects(object_dir)  # fail now on a directory without meshes
        return {"object_dir": str(Path(object_dir).resolve())}
    if cell_file is None:
        raise RobotError(f"--backend {name} needs --cell cell.toml (see cell.example.toml)")
    from robot.cell_file import load_cell_file

    loaded = load_cell_file(cell_file)
    loaded.depth_camera.require_hand_eye()  # a session needs heightmaps
    if production and loaded.arm.drop_pose is None:
        raise RobotError(
            f"{cell_file}: [robot] drop_pose is missing: `run` needs a UR pose "
            "above the output tray for the picked objects"
        )
    return {"cell_file": str(Path(cell_file).resolve())}


def make_cell(
    name: str,
    workspace: Workspace,
    task: TaskSpec,
    seed: int,
    options: dict[str, Any] | None = None,
    speed_scale: float = 1.0,
) -> Cell:
    return get_backend(name).make(
        workspace, task, seed, options or {}, check_speed_scale(name, speed_scale)
    )
