"""The `symrl-robot` command line (typer). User errors end in one line and a non-zero exit."""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path
from typing import Optional

import typer
from typer.exceptions import TyperException
from rich.console import Console
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn
from rich.table import Table

from app.backends import BACKENDS, make_cell
from app.runs import RunConfig, RunDir, RunError
from app.tasks import TASKS, TaskError, get_task
from robot.types import RobotError
from robot.workspace import Workspace

cli = typer.Typer(add_completion=False, no_args_is_help=True, pretty_exceptions_enable=False,
                  help="On-robot learning of pick + support policies (C4-equivariant DQN).")
out = Console()
USER_ERRORS = (TaskError, RobotError, RunError)


def _torch_one_thread() -> None:
    # The simulator and torch share two cores: 2 torch threads beside a busy simulator ran
    # 9-11x slower (FIELD-NOTES); one thread is unaffected.
    import torch

    torch.set_num_threads(1)


@cli.command()
def tasks() -> None:
    """List the tasks and their policies (paper Tables II-IV)."""
    table = Table("task", "sigma", "beta", "main policy", "supporting policy")
    for t in TASKS.values():
        table.add_row(t.name, f"{t.sigma:.2f}", "-" if t.beta is None else f"{t.beta:.2f}",
                      t.main.describe(), t.support.describe())
    out.print(table)
    for t in TASKS.values():
        out.print(f"[bold]{t.name}[/]: {t.summary}")


@cli.command()
def train(
    task: str = typer.Argument(..., help=f"one of: {', '.join(TASKS)}"),
    backend: str = typer.Option("sim", help=f"one of: {', '.join(BACKENDS)}"),
    steps: int = typer.Option(1500, min=1, help="main-policy training steps (picks)"),
    seed: int = typer.Option(0, help="seeds the scenes, the network and exploration"),
    run_dir: Optional[Path] = typer.Option(None, help="default: runs/TASK/DATE-sSEED"),
) -> None:
    """Train the main picking policy, with progress on the terminal."""
    from app.supervisor import MainPolicyTrainer
    from learning.agent import ASRAgent

    spec = get_task(task)
    if backend not in BACKENDS:
        raise RobotError(f"unknown backend {backend!r}; choose one of: {', '.join(BACKENDS)}")
    config = RunConfig(task=spec.name, backend=backend, seed=seed, steps=steps)
    path = run_dir or Path("runs") / spec.name / f"{time.strftime('%Y%m%d-%H%M%S')}-s{seed}"
    run = RunDir.create(path, config)
    _torch_one_thread()
    cell = make_cell(backend, Workspace(), spec, seed, config.backend_options)
    try:
        trainer = MainPolicyTrainer(config, spec, cell, ASRAgent(config.agent, seed=seed), run)
        out.print(f"run directory: {run.path}")
        columns = (TextColumn("[bold]{task.description}"), BarColumn(),
                   TextColumn("{task.completed}/{task.total} steps"),
                   TextColumn("success {task.fields[success]:.2f}"),
                   TextColumn("eps {task.fields[eps]:.2f}"),
                   TextColumn("loss {task.fields[loss]:.4f}"),
                   TimeElapsedColumn(), TimeRemainingColumn())
        with Progress(*columns, console=out, transient=False) as progress:
            bar = progress.add_task(f"{spec.name} main", total=steps, success=0.0,
                                    eps=config.epsilon(0), loss=float("nan"))

            def show(record) -> None:
                progress.update(bar, completed=record.step, success=record.rolling_success,
                                eps=record.epsilon,
                                loss=record.losses.get("loss_q1", float("nan")))

            trainer.train(show)
        out.print(f"done: {trainer.step_count} steps, rolling success "
                  f"{sum(trainer.recent) / max(len(trainer.recent), 1):.2f} over the last "
                  f"{len(trainer.recent)}; evaluate with: symrl-robot eval {run.path}")
    finally:
        cell.close()


@cli.command("eval")
def evaluate(
    run_dir: Path = typer.Argument(..., help="a run directory made by `train`"),
    episodes: int = typer.Option(50, min=1),
    seed: Optional[int] = typer.Option(None, help="scene seed (default: the run's seed + 10000)"),
    placement: Optional[str] = typer.Option(
        None, help="sim only: any | reachable | unreachable placements"),
    as_json: bool = typer.Option(False, "--json", help="print one JSON object"),
) -> None:
    """Greedy success rate of the trained main policy, with a Wilson 95 % interval."""
    from app.evaluate import evaluate_main
    from learning.agent import ASRAgent

    run = RunDir.open(run_dir)
    config = run.config()
    spec = get_task(config.task)
    state, warnings = run.load_latest_checkpoint()
    for w in warnings:
        out.print(f"[yellow]warning:[/] {w}", highlight=False)
    agent = ASRAgent(config.agent, seed=config.seed)
    agent.load_state_dict(state["agent"])
    _torch_one_thread()
    options = dict(config.backend_options)
    if placement is not None:
        options["placement"] = placement
    scene_seed = config.seed + 10_000 if seed is None else seed
    cell = make_cell(config.backend, Workspace(), spec, scene_seed, options)
    try:
        result = evaluate_main(agent, cell, spec, episodes)
    finally:
        cell.close()
    lo, hi = result.wilson()
    summary = {"run_dir": str(run.path), "checkpoint_step": state["step"],
               "episodes": result.episodes, "successes": result.successes,
               "success_rate": result.rate, "ci95": [lo, hi], "placement": placement or "any"}
    if as_json:
        print(json.dumps(summary))
    else:
        out.print(f"{spec.name} main policy @ step {state['step']}: success "
                  f"{result.successes}/{result.episodes} = {result.rate:.2f} "
                  f"(95 % CI {lo:.2f}-{hi:.2f}, placement {summary['placement']})")


def main(argv: list[str] | None = None) -> int:
    """Entry point: user errors become one line on stderr and exit code 1 (usage: 2)."""
    try:
        rv = cli(args=argv, standalone_mode=False, prog_name="symrl-robot")
    except TyperException as exc:  # bad command line: typer's usage errors
        if exc.format_message():  # (empty when typer has just printed the help)
            print(f"error: {exc.format_message()}", file=sys.stderr)
        return exc.exit_code
    except USER_ERRORS as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    except typer.Exit as exc:
        return exc.exit_code
    except (typer.Abort, KeyboardInterrupt):
        print("interrupted", file=sys.stderr)
        return 130
    return rv if isinstance(rv, int) else 0


if __name__ == "__main__":
    sys.exit(main())
