"""`calibrate-sigma`: the selector's threshold proposed from a trained main policy's values
on its successes and failures (fresh rollouts, or stage 1's own picks with
--from-training), drawn to RUN_DIR/plots/sigma.png."""

from pathlib import Path

import numpy as np
import typer
from rich.progress import BarColumn, Progress, TextColumn, TimeRemainingColumn
from rich.table import Table

from app.commands.common import (
    device_option,
    load_agent,
    one_torch_thread,
    out,
    say,
)
from app.domains.backends import make_cell
from app.domains.tasks import get_task
from app.storage.runs import RunDir, RunError
from learning.device import resolve_device
from robot.workspace import Workspace


def calibrate_sigma(
    run_dir: Path = typer.Argument(..., help="a run directory with a trained main policy"),
    episodes: int = typer.Option(100, min=2),
    seed: int | None = typer.Option(None, help="scene seed (default: the run's seed + 20000)"),
    device: str = device_option(),
    from_training: bool = typer.Option(
        False,
        "--from-training",
        help="propose from stage 1's last judged greedy picks (no robot time), as the "
        "hand-over does, instead of rolling out on fresh scenes",
    ),
) -> None:
    """Roll out the main policy and propose sigma from V^M on successful vs failed picks."""
    from app.training.calibration import choose_sigma, plot_values, propose_sigma
    from app.training.evidence import judged_picks

    where = resolve_device(device)  # a bad --device is said before anything is read
    run = RunDir.open(run_dir)
    config = run.config()
    spec = get_task(config.task)
    main_run = run.main_policy_run(config)
    if from_training:
        values, successes = judged_picks(main_run.metrics_path)
        episodes, step = len(values), _main_stage_step(main_run)
        if episodes < 2:
            raise RunError(f"{main_run.path} holds no stage-1 greedy picks to propose sigma from")
        say(choose_sigma(spec.sigma, values, successes).reason)
    else:
        values, successes, step = _rolled_out(main_run, config, spec, episodes, seed, where)
    try:
        proposal = propose_sigma(values, successes)
    except ValueError as exc:
        raise RunError(f"cannot calibrate sigma from {episodes} picks: {exc}") from None
    plot = run.path / "plots" / "sigma.png"
    plot_values(proposal, plot, f"{spec.name}: main policy @ step {step}")
    table = Table("picks", "count", "V^M median", "V^M 10-90 %")
    for label, sel in (("successful", successes), ("failed", ~successes)):
        v = values[sel]
        table.add_row(
            label,
            str(sel.sum()),
            f"{np.median(v):.3f}",
            f"{np.percentile(v, 10):.3f} - {np.percentile(v, 90):.3f}",
        )
    out.print(table)
    out.print(
        f"proposed sigma {proposal.sigma:.3f} (Table III grid: {proposal.grid_sigma:.1f}; "
        f"task default {spec.sigma:.1f}): {proposal.true_positive_rate:.0%} of successful "
        f"and {proposal.false_positive_rate:.0%} of failed picks at or above it; "
        f"plot: {plot}",
        highlight=False,
        markup=False,
    )
    out.print(
        f"use it: symrl-robot train {spec.name} --stage support --main-from {run.path} "
        f"--sigma {proposal.sigma:.2f}",
        highlight=False,
        markup=False,
    )


def _main_stage_step(main_run: RunDir) -> int:
    """The main stage's last step (where its judged picks end)."""
    saved = main_run.load_session_state("main")
    return int(saved["step"]) if saved else 0


def _rolled_out(main_run: RunDir, config, spec, episodes: int, seed: int | None, where):
    """One greedy pick on each of `episodes` fresh scenes: V^M before it and the outcome."""
    from app.training.calibration import rollout_values

    main_agent, step = load_agent(main_run, "main", config.agent, config.seed, where)
    one_torch_thread()
    scene_seed = config.seed + 20_000 if seed is None else seed
    cell = make_cell(config.backend, Workspace(), spec, scene_seed, dict(config.backend_options))
    try:
        with Progress(
            TextColumn("rolling out the main policy"),
            BarColumn(),
            TextColumn("{task.completed}/{task.total} picks"),
            TimeRemainingColumn(),
            console=out,
            transient=True,
        ) as bar:
            picks = bar.add_task("picks", total=episodes)
            values, successes = rollout_values(
                spec,
                cell,
                main_agent,
                episodes,
                scene_seed,
                on_episode=lambda n: bar.update(picks, completed=n),
            )
    finally:
        cell.close()
    return values, successes, step
