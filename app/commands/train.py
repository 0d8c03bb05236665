"""`symrl-robot train`: a new run or a resumed one, stage 1 then stage 2, in one session."""

from __future__ import annotations

import sys
from dataclasses import dataclass, field, replace
from pathlib import Path

import torch
import typer

from app.commands.common import (
    Wiring,
    device_option,
    one_torch_thread,
    resolve_operator,
    say,
    stay_up,
    warn,
)
from app.commands.policy_session import ConsoleOptions
from app.domains.backends import BACKENDS, make_cell
from app.domains.methods import DEFAULT_METHOD, METHODS
from app.domains.tasks import (
    TASKS,
    get_task,
)
from app.session.runner import Session, SessionOptions
from app.storage.provenance import RunLock, start_session, stop_session
from app.storage.runs import (
    STAGE_CHOICES,
    RunConfig,
    RunDir,
    RunError,
    atomic_write,
    config_to_toml,
)
from app.training.builder import NewRun, build_trainers, new_run
from app.training.supervisor import SupportTrainer
from learning.device import describe, resolve_device
from learning.networks import NET_SIZES
from robot.workspace import Workspace


def open_for_resume(spec, run_dir: Path | None) -> RunDir:
    if run_dir is None:
        raise RunError("--resume needs --run-dir DIR (the run to continue)")
    if not run_dir.exists():
        raise RunError(f"{run_dir} does not exist; nothing to resume (drop --resume to start)")
    run = RunDir.open(run_dir)
    if run.config().task != spec.name:
        raise RunError(f"{run_dir} is a {run.config().task} run, not {spec.name}")
    return run


def raised_caps(config: RunConfig, steps: int | None, support_steps: int | None) -> dict:
    """A resumed run's caps may be raised (a stage that reached its cap continues), never
    lowered below what the run had: the caps to change in config.toml."""
    changed = {}
    for name, value in {"steps": steps, "support_steps": support_steps}.items():
        if value is None or value == getattr(config, name):
            continue
        if value < getattr(config, name):
            raise RunError(
                f"--{name.replace('_', '-')} {value} is below the run's cap of "
                f"{getattr(config, name)}: a resumed run's cap can only be raised"
            )
        changed[name] = value
    return changed


def default_net(device: torch.device) -> str:
    """The networks a new run gets without --net: the paper's where a GPU makes them cheap."""
    return "paper" if device.type == "cuda" else "small"


def given_again(ctx: typer.Context) -> dict:
    """The options that must match a resumed run, as given on the command line and spelt as
    its config.toml spells them."""
    given = {}
    for name in RunConfig.RESUME_KEPT:
        if getattr(ctx.get_parameter_source(name), "name", "") != "COMMANDLINE":
            continue
        value = ctx.params[name]
        if name == "stage":
            value = STAGE_CHOICES.get(value, value)
        elif name in ("main_from", "cell", "object_dir") and value is not None:
            value = str(Path(value).resolve())
        given[name] = value
    return given


@dataclass(frozen=True)
class TrainOptions:
    """`train`'s options: the new run's (`NewRun`), or a resume of `new.run_dir`."""

    task: str
    new: NewRun
    resume: bool = False
    given_again: dict = field(default_factory=dict)  # on a resume: what must match the run
    view: ConsoleOptions = ConsoleOptions()
    record: bool = True
    prompt_timeout_s: float = 300.0
    wait_for_start: bool = False
    speed_scale: float = 1.0
    exit_when_done: bool = False
    device: str = "auto"
    net: str | None = None  # None: default_net(the device)


def train(
    ctx: typer.Context,
    task: str = typer.Argument(..., help=f"one of: {', '.join(TASKS)}"),
    backend: str = typer.Option("sim", help=f"one of: {', '.join(BACKENDS)}"),
    cell: Path | None = typer.Option(None, help="the real cell's file (--backend ur5e)"),
    object_dir: Path | None = typer.Option(
        None,
        help="sim: the scenes' mesh objects from a directory in GraspNet-1Billion's layout "
        "(<id>/convex.obj; by sorted id, every other one held out for eval); default: pybullet's "
        "random_urdfs",
    ),
    stage: str = typer.Option("all", help="all (main, then support) | main | support"),
    steps: int | None = typer.Option(
        None,
        min=1,
        help="stage 1's cap on main-policy picks (default: the task's, see `tasks`); the stage "
        "ends earlier once the policy has learnt; on --resume, a larger cap continues it",
    ),
    support_steps: int | None = typer.Option(
        None,
        min=1,
        help="stage 2's cap on supporting primitives (default: the task's, see `tasks`); it "
        "ends earlier once the joint success stopped rising",
    ),
    fixed_steps: bool = typer.Option(
        False, "--fixed-steps", help="run each stage to its cap (no stopping on evidence)"
    ),
    gate: bool = typer.Option(
        True,
        "--gate/--no-gate",
        help="refuse stage 2 on a main policy that has not learnt (--no-gate: tiny demo runs)",
    ),
    main_from: Path | None = typer.Option(None, help="stage 2: the frozen main policy's run"),
    method: str = typer.Option(
        DEFAULT_METHOD, help=f"Table V's method: {' | '.join(METHODS)} (see `tasks`)"
    ),
    sigma: float | None = typer.Option(
        None,
        help="the selector's threshold: the main "
        "policy acts while V^M >= sigma (default: the "
        "task's; see calibrate-sigma)",
    ),
    seed: int = typer.Option(0, help="seeds the scenes, the networks and exploration"),
    run_dir: Path | None = typer.Option(None, help="default: runs/TASK/DATE-sSEED"),
    resume: bool = typer.Option(
        False,
        "--resume",
        help="continue the session in --run-dir (same step counter, every stored transition)",
    ),
    console: bool = typer.Option(True, "--console/--no-console", help="the viser console"),
    host: str = typer.Option("127.0.0.1", help="console address (127.0.0.1: this machine)"),
    port: int = typer.Option(
        8080, min=1, max=65535, help="console port (the next free one if taken)"
    ),
    token: str | None = typer.Option(
        None, help="the console's access token (default: a random one when --host is not loopback)"
    ),
    record: bool = typer.Option(True, "--record/--no-record", help="RUN_DIR/session.rrd"),
    operator: str | None = typer.Option(
        None,
        help="who answers reset prompts: auto (the sim's automatic operator) | console "
        "(a person; default off the sim)",
    ),
    prompt_timeout: float = typer.Option(
        300.0, min=1.0, help="seconds before an unanswered reset prompt pauses the session"
    ),
    wait_for_start: bool = typer.Option(
        False, "--wait-for-start", help="stay idle until Start in the console"
    ),
    speed_scale: float = typer.Option(
        1.0,
        help="real cell: every move at this fraction of "
        "the cell file's speeds (0.3 for a first session)",
    ),
    exit_when_done: bool = typer.Option(
        False,
        "--exit-when-done",
        help="end with the "
        "session (default, from a terminal: the console "
        "stays up with its summary until Ctrl-C)",
    ),
    device: str = device_option(),
    net: str | None = typer.Option(
        None,
        help=f"the networks' size: {' | '.join(NET_SIZES)} (default: paper on a GPU, small "
        "on the CPU; kept in config.toml)",
    ),
    updates_per_step: int = typer.Option(
        1, min=1, help="gradient steps per stored transition, main policy (cheap on a GPU)"
    ),
    support_updates_per_step: int = typer.Option(
        2, min=1, help="the same for the supporting policy"
    ),
    action_masks: str = typer.Option(
        "engineered",
        help="engineered (the push lines, near-object and jaw-room rules) | paper (the flags' "
        "sequencing and grasps above the table only)",
    ),
) -> None:
    """Train the main picking policy, then the supporting policy (console, recording; Ctrl-C
    stops cleanly)."""
    train_run(
        TrainOptions(
            task=task,
            new=NewRun(
                backend=backend,
                stage=stage,
                steps=steps,
                support_steps=support_steps,
                main_from=main_from,
                method=method,
                seed=seed,
                run_dir=run_dir,
                cell=cell,
                sigma=sigma,
                updates=(updates_per_step, support_updates_per_step),
                action_masks=action_masks,
                object_dir=object_dir,
                gate=gate,
                stop_on_evidence=not fixed_steps,
            ),
            resume=resume,
            given_again=given_again(ctx) if resume else {},
            view=ConsoleOptions(console, operator, host, port, token),
            record=record,
            prompt_timeout_s=prompt_timeout,
            wait_for_start=wait_for_start,
            speed_scale=speed_scale,
            exit_when_done=exit_when_done,
            device=device,
            net=net,
        )
    )


def train_run(o: TrainOptions) -> None:
    """`train` once its options are parsed."""
    spec, view, resume = get_task(o.task), o.view, o.resume
    where = resolve_device(o.device)
    if resume:
        if o.new.sigma is not None:
            raise RunError(
                "--sigma is fixed when a run starts; a resumed run keeps its own "
                "(the console's slider changes it live, and a resume keeps that)"
            )
        run = open_for_resume(spec, o.new.run_dir)
        run.config().check_resumed_with(o.given_again)
        caps = raised_caps(run.config(), o.new.steps, o.new.support_steps)
        lock: RunLock | None = RunLock(run.path)  # before anything reads the journal
        config = run.config()
        if caps:
            config = replace(config, **caps)
            atomic_write(run.config_path, config_to_toml(config).encode())
    else:
        new_path, config = new_run(spec, replace(o.new, net=o.net or default_net(where)))
        lock = None  # taken once the run directory exists
    # the run's backend, when resumed
    operator = resolve_operator(view.operator, config.backend, view.console)
    if config.net != "small" and where.type == "cpu":
        warn(
            f"the {config.net}-sized networks on the CPU: each update takes seconds "
            "(scripts/bench_learning.py); --net small is the CPU's size"
        )
    one_torch_thread()
    cell = make_cell(
        config.backend, Workspace(), spec, config.seed, config.backend_options, o.speed_scale
    )
    wiring, final = Wiring(), None
    try:
        if view.console:  # before the run directory: a console that cannot start leaves none
            wiring.open_console(
                spec.name,
                config.selector_sigma(spec.sigma),
                view.host,
                view.port,
                view.token,
                cell.speed_scale,
            )
        if not resume:
            run = RunDir.create(new_path, config)
            lock = RunLock(run.path)
        start_session(run.path, "train", describe(where))
        say(f"run directory: {run.path}" + (" (resumed)" if resume else ""))
        trainers = build_trainers(
            config, spec, cell, run, resume, where, tell=lambda t, w: (warn if w else say)(t)
        )
        session = Session(
            cell,
            trainers,
            wiring.bus,
            SessionOptions(
                operator=operator,
                prompt_timeout_s=o.prompt_timeout_s,
                wait_for_start=o.wait_for_start,
                interactive=view.console,
            ),
        )
        if o.record:
            wiring.record(run.path, run.path.name, spec.name)
        if wiring.view is not None:  # a resumed supporting stage shows its own live sigma
            wiring.view.ui.sigma.value = next(
                (t.s.live_sigma() for t in trainers if isinstance(t, SupportTrainer)),
                wiring.view.ui.sigma.value,
            )
        totals = {"main": config.steps, "support": config.support_steps}
        epsilon = {"main": config.epsilon, "support": config.support_epsilon}
        wiring.show_in_terminal(
            {s: totals[s] for s in config.stages},
            spec.name,
            {t.stage: (t.step_count, epsilon[t.stage](t.step_count)) for t in trainers},
        )
        final = wiring.run(session, " - press Start there" if o.wait_for_start else "")
        if session.refused is None:
            say(
                f"session {final.value} at step(s) "
                + ", ".join(f"{t.stage} {t.step_count}" for t in trainers)
                + (
                    f"; evaluate with: symrl-robot eval {run.path}"
                    if all(t.done for t in trainers)
                    else f"; continue with: symrl-robot train {spec.name} --run-dir "
                    f"{run.path} --resume"
                )
            )
        if view.console and not o.exit_when_done and sys.stdin.isatty():  # a person is there
            from app.storage.plots import session_summary

            wiring.view.show_summary(
                f"**Session {final.value}.**  \n" + session_summary(run.path, config.stages)
            )
            stay_up(wiring.view.url)
        if session.refused is not None:
            raise RunError(session.refused)
    finally:
        wiring.close()
        cell.close()
        if lock is not None:
            from app.storage.plots import plot_writer

            plots = plot_writer()
            for stage_name in config.stages:
                plots.request(run.path, stage_name)
            plots.flush()
            for error in plots.errors:
                warn(error)
            stop_session(run.path, "unknown" if final is None else final.value)
            lock.release()
