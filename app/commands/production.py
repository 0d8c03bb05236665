"""`symrl-robot run`: production picking with a run's trained policies (nothing learns)."""

from __future__ import annotations

import json
import time
from dataclasses import dataclass
from pathlib import Path

import typer

from app.commands.common import (
    cell_options,
    device_option,
    out,
    say,
)
from app.commands.policy_session import ConsoleOptions, load_trained, run_session
from app.domains.backends import make_cell
from app.domains.robot_time import MotionModel
from app.domains.tasks import TASKS, get_task
from app.storage.runs import RunDir, RunError
from app.training.builder import check_sigma
from learning.device import resolve_device
from robot.workspace import Workspace


@dataclass(frozen=True)
class ProductionOptions:
    """`run`'s options (None: the policies' run's or the task's default)."""

    task: str
    policies: Path
    backend: str | None = None
    cell: Path | None = None
    episodes: int | None = None  # None: until stopped
    sigma: float | None = None
    seed: int = 0
    view: ConsoleOptions = ConsoleOptions()
    record: bool = True
    out_dir: Path | None = None  # None: POLICIES/production-DATE
    speed_scale: float = 1.0
    device: str = "auto"


def run_cmd(
    task: str = typer.Argument(..., help=f"one of: {', '.join(TASKS)}"),
    policies: Path = typer.Option(..., help="the run directory whose trained policies pick"),
    backend: str | None = typer.Option(None, help="default: where the policies trained"),
    cell: Path | None = typer.Option(None, help="the real cell's file (--backend ur5e)"),
    episodes: int | None = typer.Option(
        None, min=1, help="stop after this many picks attempted (default: until stopped)"
    ),
    sigma: float | None = typer.Option(
        None, help="the selector's threshold (default: the run's, else the task's)"
    ),
    seed: int = typer.Option(0, help="seeds the sim's scenes and the put-backs"),
    console: bool = typer.Option(True, "--console/--no-console", help="the viser console"),
    operator: str | None = typer.Option(
        None, help="who refills the bin: auto (the sim's automatic operator) | console (a person)"
    ),
    host: str = typer.Option("127.0.0.1", help="console address"),
    port: int = typer.Option(8080, min=1, max=65535, help="console port"),
    token: str | None = typer.Option(
        None, help="the console's access token (default: a random one when --host is not loopback)"
    ),
    record: bool = typer.Option(True, "--record/--no-record", help="OUT/session.rrd"),
    out_dir: Path | None = typer.Option(None, "--out", help="default: POLICIES/production-DATE"),
    speed_scale: float = typer.Option(1.0, help="real cell: fraction of the move speeds"),
    device: str = device_option(),
) -> None:
    """Production picking: the trained main and supporting policies act greedily with the
    selector, nothing learns, until stopped; picks, picks per hour and supporting actions per
    pick in the terminal and the console; a summary in OUT/production.json."""
    produce(
        ProductionOptions(
            task=task,
            policies=policies,
            backend=backend,
            cell=cell,
            episodes=episodes,
            sigma=sigma,
            seed=seed,
            view=ConsoleOptions(console, operator, host, port, token),
            record=record,
            out_dir=out_dir,
            speed_scale=speed_scale,
            device=device,
        )
    )


def produce(o: ProductionOptions) -> None:
    """`run` once its options are parsed."""
    from app.session.policy_stages import ProductionStage

    policies, sigma, seed, episodes = o.policies, o.sigma, o.seed, o.episodes
    spec = get_task(o.task)
    check_sigma(sigma)
    where = resolve_device(o.device)
    run = RunDir.open(policies)
    config = run.config()
    source = get_task(config.task)
    if (source.main, source.support) != (spec.main, spec.support):
        raise RunError(f"{policies} holds {source.name} policies, not {spec.name}'s")
    if not run.checkpoint_files("support"):
        raise RunError(
            f"{policies} has no supporting policy yet; train it first (or `eval` "
            "the main policy alone)"
        )
    name, options = cell_options(config, o.backend, o.cell, production=True)
    target = o.out_dir or run.path / f"production-{time.strftime('%Y%m%d-%H%M%S')}"
    RunDir.check_new(target)
    sigma = run.trained_sigma(spec.sigma) if sigma is None else sigma
    trained = load_trained(run, where)
    main_agent, support, support_step = trained.main, trained.support, trained.support_step
    the_cell = make_cell(name, Workspace(), spec, seed, options, o.speed_scale)
    try:
        target.mkdir(parents=True, exist_ok=True)
        reports: list = []
        cell_file = options.get("cell_file")
        stage = ProductionStage(
            max_episodes=episodes,
            motion=None if cell_file is None else MotionModel.from_cell_file(Path(cell_file)),
            report=lambda t: reports.append(t),
            task=spec,
            cell=the_cell,
            main=main_agent,
            support=support,
            sigma=sigma,
            max_support_episodes=config.support_episode_cap(spec.max_support_episodes),
            max_pre_attempts=config.max_pre_attempts,
            seed=seed,
            compare_values=config.the_method().compares_values,
        )
        say(
            f"picking with {policies}"
            + (f" at {o.speed_scale:.0%} speed" if o.speed_scale != 1.0 else "")
        )
        run_session(
            the_cell,
            [stage],
            spec.name,
            sigma,
            o.view,
            name,
            {"run": episodes},
            record=(target, target.name) if o.record else None,
            report=stage,
        )
    finally:
        the_cell.close()
    summary = {
        "task": spec.name,
        "policies": str(run.path),
        "backend": name,
        "sigma": sigma,
        "support_checkpoint_step": support_step,
    } | stage.summary()
    (target / "production.json").write_text(json.dumps(summary, indent=1) + "\n")
    out.print(
        f"{stage.describe()}; summary: {target / 'production.json'}",
        highlight=False,
        soft_wrap=True,
        markup=False,
    )
