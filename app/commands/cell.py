"""Commissioning the real cell: `check` (each device, then optionally the box with the arm)
and `calibrate hand-eye` / `calibrate colour`."""

from __future__ import annotations

from pathlib import Path

import typer
from rich.markup import escape
from rich.table import Table

from app.commands.common import out, read_cell_file
from app.storage.runs import RunError


def check(
    cell: Path = typer.Option(..., help="the real cell's file (cell.toml)"),
    motion: bool = typer.Option(
        False,
        "--motion",
        help="then move the empty arm to the box's four corners, slowly, and home",
    ),
    speed_scale: float = typer.Option(0.3, help="--motion: fraction of the cell file's speeds"),
    yes: bool = typer.Option(False, "--yes", help="--motion: do not ask before moving"),
) -> None:
    """Try each device of the real cell and print what answered (the hand-eye transform is a
    row too); with --motion, show the workspace box with the arm."""
    from robot.ur5e import cell as ur_cell
    from robot.ur5e.tools import check_devices

    cell_file = read_cell_file(cell)
    results = check_devices(cell_file, ur_cell.CONNECT_RTDE)
    table = Table("device", "answered", "detail", "s")
    colours = {"yes": "green", "no": "red", "missing": "yellow"}
    for r in results:
        table.add_row(
            r.device, f"[{colours[r.state]}]{r.state}[/]", escape(r.detail), f"{r.seconds:.1f}"
        )
    out.print(table)
    if not all(r.ok for r in results):
        raise typer.Exit(1)
    if motion:
        check_motion(cell_file, speed_scale, yes)


def check_motion(cell_file, speed_scale: float, yes: bool) -> None:
    from robot.ur5e import cell as ur_cell
    from robot.ur5e.cell import disconnect_rtde
    from robot.ur5e.tools import connect_arm, visit_corners

    above = cell_file.arm.approach_m
    if not yes and not typer.confirm(
        f"The arm will move to the box's four corners, "
        f"{above * 100:.0f} cm above the table, at "
        f"{speed_scale:.0%} speed. Is the box empty and the "
        "emergency stop at hand?"
    ):
        raise RunError("check --motion: not confirmed; nothing moved")
    arm, rtde = connect_arm(cell_file, ur_cell.CONNECT_RTDE, speed_scale)
    try:
        visits = visit_corners(arm, above)
    finally:
        disconnect_rtde(rtde)
    table = Table("corner", "commanded (m)", "reached (m)", "error (mm)")
    for v in visits:
        table.add_row(
            v.corner,
            "({:.3f}, {:.3f}, {:.3f})".format(*v.commanded_m),
            "({:.3f}, {:.3f}, {:.3f})".format(*v.reached_m),
            f"{v.error_mm:.1f}",
        )
    out.print(table)
    out.print(
        "the arm is home; if the corners were not where the box is, fix [workspace] in "
        "the cell file",
        highlight=False,
    )


calibrate = typer.Typer(
    help="Calibrate the real cell: hand-eye, target colour.",
    rich_markup_mode=None,
    no_args_is_help=True,
)


@calibrate.command("hand-eye")
def calibrate_hand_eye_cmd(
    cell: Path = typer.Option(..., help="the real cell's file (cell.toml)"),
    poses: Path = typer.Option(
        ...,
        help="TOML with `poses = [[x, y, z, rx, ry, rz], ...]`: "
        "UR poses (m, rotation vector) with the board in view",
    ),
    speed_scale: float = typer.Option(0.5, help="fraction of the cell file's speeds"),
) -> None:
    """Eye-to-hand calibration with Zivid's API over robot poses; prints the residuals and
    writes the camera -> base transform where the cell file names it (hand_eye.npy)."""
    import tomllib

    from robot.ur5e import cell as ur_cell
    from robot.ur5e.cell import disconnect_rtde
    from robot.ur5e.tools import calibrate_hand_eye, connect_arm, write_hand_eye

    cell_file = read_cell_file(cell)
    try:
        ur_poses = [list(map(float, p)) for p in tomllib.loads(poses.read_text())["poses"]]
    except (OSError, KeyError, TypeError, ValueError, tomllib.TOMLDecodeError) as exc:
        raise RunError(f"{poses}: needs `poses = [[x, y, z, rx, ry, rz], ...]` ({exc})") from None
    arm, rtde = connect_arm(cell_file, ur_cell.CONNECT_RTDE, speed_scale)
    try:
        result = calibrate_hand_eye(cell_file, arm.move_ur, rtde.receive.getActualTCPPose, ur_poses)
        arm.home()
    finally:
        disconnect_rtde(rtde)
    table = Table("pose", "rotation residual (deg)", "translation residual (mm)")
    for i, (rot, trans) in enumerate(result.residuals, 1):
        table.add_row(str(i), f"{rot:.3f}", f"{trans:.2f}")
    out.print(table)
    target, edited = write_hand_eye(cell_file, result)
    out.print(
        f"wrote {target}"
        + (f'; added hand_eye = "{target.name}" to {cell}' if edited else "")
        + "; next: symrl-robot check --cell "
        f"{cell} (the hand-eye row now reads yes)",
        highlight=False,
        soft_wrap=True,
        markup=False,
    )


@calibrate.command("colour")
def calibrate_colour_cmd(
    cell: Path = typer.Option(..., help="the real cell's file (cell.toml)"),
) -> None:
    """Sample the target's colour from the side camera (hold it in the gripper at home, in
    the middle of the frame) and print the [colour] thresholds for the cell file."""
    from robot.ur5e.cameras import OpenCVSideCamera
    from robot.ur5e.tools import sample_colour

    cam = OpenCVSideCamera(read_cell_file(cell).side_camera)
    try:
        sample = sample_colour(cam.capture())
    finally:
        cam.close()
    names = ("red", "green", "blue")
    out.print(
        f"median colour {sample.median_rgb} (RGB): {names[sample.channel]}; put this in {cell}:",
        highlight=False,
        markup=False,
    )
    print(
        f"[colour]\nchannel = {sample.channel}\nmin_value = {sample.min_value}\n"
        f"dominance = {sample.dominance}\nmin_fraction = 0.01"
    )
