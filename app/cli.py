"""The `symrl-robot` command line (typer). User errors end in one line and a non-zero exit."""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path
from typing import Optional

import numpy as np
import typer
from typer.exceptions import TyperException
from rich.console import Console
from rich.markup import escape
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn
from rich.table import Table

from app.backends import BACKENDS, backend_options, get_backend, make_cell
from app.journal import JournalError
from app.provenance import RunLock, start_session, stop_session
from console.access import ConsoleError
from app.runs import STAGES, SUPPORT_REWARDS, RunConfig, RunDir, RunError, sigma_error, valid_sigma
from app.tasks import TASKS, TaskError, agent_config, get_task, support_agent_config
from learning.agent import AgentConfig
from robot.placement import PLACEMENTS
from robot.types import RobotError
from robot.workspace import Workspace

cli = typer.Typer(add_completion=False, no_args_is_help=True, pretty_exceptions_enable=False,
                  rich_markup_mode=None,  # help text is plain: "[colour]" stays as written
                  help="On-robot learning of pick + support policies (C4-equivariant DQN).")
out = Console()


def _version(value: bool) -> None:
    if value:
        from importlib.metadata import version

        print(f"symrl-robot {version('symrl-robot')}")
        raise typer.Exit()


@cli.callback()
def _root(version: bool = typer.Option(False, "--version", callback=_version, is_eager=True,
                                       help="print the version and exit")) -> None:
    """On-robot learning of pick + support policies (C4-equivariant DQN)."""


USER_ERRORS = (TaskError, RobotError, RunError, JournalError, ConsoleError)


def _torch_one_thread() -> None:
    # The simulator and torch share two cores: 2 torch threads beside a busy simulator ran
    # 9-11x slower (FIELD-NOTES); one thread is unaffected.
    import torch

    torch.set_num_threads(1)


@cli.command()
def tasks() -> None:
    """List the tasks and their policies (paper Tables II-IV)."""
    table = Table("task", "sigma", "beta", "main policy", "picks", "supporting policy")
    for t in TASKS.values():
        table.add_row(t.name, f"{t.sigma:.2f}", "-" if t.beta is None else f"{t.beta:.2f}",
                      t.main.describe(), str(t.main_steps), t.support.describe())
    out.print(table)
    for t in TASKS.values():
        out.print(f"[bold]{t.name}[/]: {escape(t.summary)} (at most {t.max_support_episodes} "
                  "supporting episodes, then the main policy picks)")


class _TerminalView:
    """Progress bars and session messages in the terminal: one more bus subscriber."""

    def __init__(self, totals: dict[str, int | None], task: str,
                 start: dict[str, tuple[int, float]] | None = None) -> None:
        """`start`: a resumed stage's (step, epsilon), where its bar begins."""
        narrow = out.width < 110  # an 80-column terminal: shorter names, no elapsed time
        columns = [TextColumn("[bold]{task.description}"), BarColumn(bar_width=10 if narrow
                                                                     else 30),
                   TextColumn("{task.completed}/{task.fields[shown_total]} {task.fields[unit]}"),
                   TextColumn("success {task.fields[success]:.2f}"),
                   TextColumn("eps {task.fields[eps]:.2f}"),
                   TextColumn("V {task.fields[value]:.2f}"), TimeRemainingColumn()]
        if not narrow:
            columns.insert(-1, TimeElapsedColumn())
        self.progress = Progress(*columns, console=out, transient=False)
        start = start or {}
        self.bars = {stage: self.progress.add_task(
            stage if narrow else f"{task} {stage}", total=total,
            completed=start.get(stage, (0, 1.0))[0], success=0.0,
            eps=start.get(stage, (0, 1.0))[1], value=0.0,
            shown_total="-" if total is None else total,
            unit="steps" if stage in ("main", "support") else "episodes")
            for stage, total in totals.items()}
        self.progress.start()

    def __call__(self, event) -> None:
        from app.events import StepEvent

        if isinstance(event, StepEvent):
            by_episode = event.stage not in ("main", "support")  # eval, run: episodes
            self.progress.update(self.bars[event.stage],
                                 completed=event.episode if by_episode else event.step,
                                 success=event.rolling_success, eps=event.epsilon,
                                 value=event.main_value)
        elif event.kind in ("prompt", "fault", "operator", "info") or event.state is not None:
            style = {"fault": "red", "prompt": "yellow", "info": "yellow"}.get(event.kind, "dim")
            state = f"[{event.state.value}] " if event.state is not None else ""
            self.progress.console.print(f"[{style}]{escape(state + event.text)}[/]",
                                        highlight=False)

    def close(self) -> None:
        self.progress.stop()


def _load_agent(run: RunDir, stage: str, config: AgentConfig, seed: int):
    """A stage's policy from its checkpoints: the supporting policy's newest, the main
    policy's as app.handover chooses it (the newest whose V^M holds up)."""
    from app.handover import choose_main
    from learning.agent import ASRAgent

    agent = ASRAgent(config, seed=seed)
    try:
        if stage == "main":
            handover = choose_main(run, config, seed)
            state, warnings = handover.state, list(handover.warnings)
        else:
            state, warnings = run.load_latest_checkpoint(stage)
        for w in warnings:
            out.print(f"[yellow]warning:[/] {escape(w)}", highlight=False)
        agent.load_state_dict(state["agent"])
    except (KeyError, RuntimeError, ValueError) as exc:
        raise RunError(f"the {stage} checkpoint in {run.path} does not fit this task's "
                       f"network ({type(exc).__name__})") from None
    return agent, state["step"]


def _console(send, task: str, sigma: float, host: str, port: int, token: Optional[str],
             speed_scale: float):
    from console.server import Console

    return Console(send, task, sigma, host=host, port=port, speed_scale=speed_scale,
                   token=token, log=lambda m: out.print(f"[yellow]{escape(m)}[/]"))


def _announce(view, asked_port: int, extra: str = "") -> None:
    out.print(f"console: {view.url}" + ("" if view.port == asked_port else
                                        f" (port {asked_port} was busy)") + extra,
              highlight=False, soft_wrap=True, markup=False)
    if view.public:
        out.print("[yellow]the console is reachable from the network: anyone with this URL "
                  "(its token included) can drive the cell[/]")


def _stay_up(url: str) -> None:
    """The console stays up with the session's summary until Ctrl-C."""
    import threading

    out.print(f"the console stays up at {url} with the summary; Ctrl-C to exit",
              highlight=False, soft_wrap=True, markup=False)
    try:
        threading.Event().wait()
    except KeyboardInterrupt:
        pass


def _check_sigma(sigma: Optional[float]) -> None:
    if sigma is not None and not valid_sigma(sigma):
        raise RunError(f"--{sigma_error(sigma)} "
                       "(`symrl-robot calibrate-sigma RUN_DIR` proposes one)")


def _new_run(spec, backend, stage, steps, support_steps, main_from, support_reward, seed,
             run_dir, cell=None, sigma=None) -> tuple[Path, RunConfig]:
    """A new run's directory and config, validated; nothing is written yet (that waits until
    the cell answered, so a refused start leaves nothing behind)."""
    _check_sigma(sigma)
    options = backend_options(backend, cell)
    stages = {"all": STAGES, "main": ("main",), "support": ("support",)}.get(stage)
    if stages is None:
        raise RunError(f"unknown stage {stage!r}; choose one of: all, main, support")
    if support_reward not in SUPPORT_REWARDS:
        raise RunError(f"unknown support reward {support_reward!r}; "
                       f"choose one of: {', '.join(SUPPORT_REWARDS)}")
    if stages == ("support",) and main_from is None:
        raise RunError("--stage support needs --main-from RUN_DIR (a run with a main policy)")
    if main_from is not None:
        if "main" in stages:
            raise RunError("--main-from is for --stage support; a full run trains its own main")
        main_run = RunDir.open(main_from)
        source = get_task(main_run.config().task)
        if (source.main, source.scene) != (spec.main, spec.scene):  # block-pick/-push share
            raise RunError(f"{main_from} trained the main policy of {source.name}, which "
                           f"{spec.name} cannot use")
        main_run.load_latest_checkpoint("main")  # fail now, before anything moves
    steps = spec.main_steps if steps is None else steps
    config = RunConfig(task=spec.name, backend=backend, seed=seed, stages=stages, steps=steps,
                       support_steps=support_steps, support_reward=support_reward,
                       sigma=sigma, backend_options=options,
                       main_from=None if main_from is None else str(main_from.resolve()),
                       agent=agent_config(spec.main),
                       support_agent=support_agent_config(spec.support))
    path = run_dir or Path("runs") / spec.name / f"{time.strftime('%Y%m%d-%H%M%S')}-s{seed}"
    RunDir.check_new(path)
    return path, config


def _open_for_resume(spec, run_dir: Optional[Path]) -> RunDir:
    if run_dir is None:
        raise RunError("--resume needs --run-dir DIR (the run to continue)")
    if not run_dir.exists():
        raise RunError(f"{run_dir} does not exist; nothing to resume (drop --resume to start)")
    run = RunDir.open(run_dir)
    if run.config().task != spec.name:
        raise RunError(f"{run_dir} is a {run.config().task} run, not {spec.name}")
    return run


def _check_resume_matches(ctx: typer.Context, config: RunConfig) -> None:
    """A resumed run keeps what it started with (config.toml): an option given again must
    say the same, or the command would silently not do what it says."""
    stages = {"all": STAGES, "main": ("main",), "support": ("support",)}
    run_has = {"backend": config.backend, "seed": config.seed, "steps": config.steps,
               "support_steps": config.support_steps, "support_reward": config.support_reward,
               "stage": config.stages, "main_from": config.main_from,
               "cell": config.backend_options.get("cell_file")}
    for name, kept in run_has.items():
        if getattr(ctx.get_parameter_source(name), "name", "") != "COMMANDLINE":
            continue
        given = ctx.params[name]
        if name == "stage":
            given = stages.get(given, given)
        elif name in ("main_from", "cell") and given is not None:
            given = str(Path(given).resolve())
        if given != kept:
            shown = "+".join(kept) if name == "stage" else kept
            raise RunError(f"--{name.replace('_', '-')} {ctx.params[name]} differs from the "
                           f"run's {shown}: a resumed run keeps what it started with "
                           "(config.toml)")


@cli.command()
def train(
    ctx: typer.Context,
    task: str = typer.Argument(..., help=f"one of: {', '.join(TASKS)}"),
    backend: str = typer.Option("sim", help=f"one of: {', '.join(BACKENDS)}"),
    cell: Optional[Path] = typer.Option(None, help="the real cell's file (--backend ur5e)"),
    stage: str = typer.Option("all", help="all (main, then support) | main | support"),
    steps: Optional[int] = typer.Option(None, min=1, help="stage 1: main-policy picks "
                                        "(default: the task's, see `tasks`)"),
    support_steps: int = typer.Option(300, min=1, help="stage 2: supporting primitives"),
    main_from: Optional[Path] = typer.Option(None, help="stage 2: the frozen main policy's run"),
    support_reward: str = typer.Option("value", help="value (paper eq. 1-3) | scene"),
    sigma: Optional[float] = typer.Option(None, help="the selector's threshold: the main "
                                          "policy acts while V^M >= sigma (default: the "
                                          "task's; see calibrate-sigma)"),
    seed: int = typer.Option(0, help="seeds the scenes, the networks and exploration"),
    run_dir: Optional[Path] = typer.Option(None, help="default: runs/TASK/DATE-sSEED"),
    resume: bool = typer.Option(False, "--resume", help="continue the session in --run-dir "
                                "(same step counter, every stored transition)"),
    console: bool = typer.Option(True, "--console/--no-console", help="the viser console"),
    host: str = typer.Option("127.0.0.1", help="console address (127.0.0.1: this machine)"),
    port: int = typer.Option(8080, min=1, max=65535,
                            help="console port (the next free one if taken)"),
    token: Optional[str] = typer.Option(None, help="the console's access token (default: a "
                                        "random one when --host is not loopback)"),
    record: bool = typer.Option(True, "--record/--no-record", help="RUN_DIR/session.rrd"),
    operator: Optional[str] = typer.Option(
        None, help="who answers reset prompts: auto (the sim's automatic operator) | console "
        "(a person; default off the sim)"),
    prompt_timeout: float = typer.Option(300.0, min=1.0, help="seconds before an unanswered "
                                         "reset prompt pauses the session"),
    wait_for_start: bool = typer.Option(False, "--wait-for-start",
                                        help="stay idle until Start in the console"),
    speed_scale: float = typer.Option(1.0, help="real cell: every move at this fraction of "
                                      "the cell file's speeds (0.3 for a first session)"),
    exit_when_done: bool = typer.Option(False, "--exit-when-done", help="end with the "
                                        "session (default, from a terminal: the console "
                                        "stays up with its summary until Ctrl-C)"),
) -> None:
    """Train the main picking policy, then the supporting policy (console, recording; Ctrl-C
    stops cleanly)."""
    from app.events import EventBus
    from app.session import Session, SessionOptions, send_stop_on_interrupt
    from app.supervisor import MainPolicyTrainer, SupportTrainer
    from learning.agent import ASRAgent

    spec = get_task(task)
    if operator not in (None, "auto", "console"):
        raise RunError(f"unknown operator {operator!r}; choose auto or console")
    if operator == "console" and not console:
        raise RunError("--operator console needs the console (drop --no-console)")
    if resume:
        if sigma is not None:
            raise RunError("--sigma is fixed when a run starts; a resumed run keeps its own "
                           "(the console's slider changes it live, and a resume keeps that)")
        run = _open_for_resume(spec, run_dir)
        _check_resume_matches(ctx, run.config())
        lock: RunLock | None = RunLock(run.path)  # before anything reads the journal
    else:
        new_path, config = _new_run(spec, backend, stage, steps, support_steps, main_from,
                                    support_reward, seed, run_dir, cell, sigma)
        lock = None  # taken once the run directory exists
    if resume:
        config = run.config()
    operator = operator or get_backend(config.backend).operator  # the run's, when resumed
    if operator == "console" and not console:
        raise RunError(f"--backend {config.backend} needs the console to answer reset prompts "
                       "(drop --no-console, or pass --operator auto)")
    _torch_one_thread()
    cell = make_cell(config.backend, Workspace(), spec, config.seed, config.backend_options,
                     speed_scale)
    bus, closers = EventBus(), []
    final = None
    sends: list = []  # the session's, once there is one (the console starts before it)
    view = None
    try:
        if console:  # before the run directory: a console that cannot start leaves none
            view = _console(lambda command: sends[0](command) if sends else None, spec.name,
                            config.selector_sigma(spec.sigma), host, port, token,
                            cell.speed_scale)
            closers.append(view.close)
        if not resume:
            run = RunDir.create(new_path, config)
            lock = RunLock(run.path)
        start_session(run.path, "train")
        out.print(f"run directory: {run.path}" + (" (resumed)" if resume else ""),
                  highlight=False, soft_wrap=True, markup=False)
        trainers = []
        if "main" in config.stages:
            main_agent = ASRAgent(config.agent, seed=config.seed)
            trainers.append(MainPolicyTrainer(config, spec, cell, main_agent, run))
        else:
            main_agent, _ = _load_agent(run.main_policy_run(config), "main", config.agent,
                                        config.seed)
        if "support" in config.stages:
            support = ASRAgent(config.support_agent, seed=config.seed + 1)
            trainers.append(SupportTrainer(config, spec, cell, main_agent, support, run))
        if resume:
            for trainer in trainers:
                for w in trainer.restore():
                    out.print(f"[yellow]warning:[/] {escape(w)}", highlight=False)
                out.print(f"{trainer.stage} stage: continuing at step {trainer.step_count} "
                          f"with {len(trainer.replay)} stored transitions", highlight=False, markup=False)
        options = SessionOptions(operator=operator, prompt_timeout_s=prompt_timeout,
                                 wait_for_start=wait_for_start, interactive=console)
        session = Session(cell, trainers, bus, options)
        if record:
            from app.recording import Recorder, next_recording_path

            recorder = Recorder(next_recording_path(run.path), run.path.name, spec.name)
            bus.subscribe(recorder, "recorder")
            closers.append(recorder.close)
            out.print(f"recording: {recorder.path}", highlight=False, markup=False)
        sends.append(session.send)
        if view is not None:
            view.sigma.value = next((t.selector.sigma for t in trainers  # a resume's own
                                     if isinstance(t, SupportTrainer)), view.sigma.value)
            bus.subscribe(view, "console", maxsize=256)
            _announce(view, port, " - press Start there" if wait_for_start else "")
        totals = {"main": config.steps, "support": config.support_steps}
        epsilon = {"main": config.epsilon, "support": config.support_epsilon}
        terminal = _TerminalView({s: totals[s] for s in config.stages}, spec.name,
                                 {t.stage: (t.step_count, epsilon[t.stage](t.step_count))
                                  for t in trainers})
        bus.subscribe(terminal, "terminal", maxsize=256)
        closers.insert(0, terminal.close)
        previous = send_stop_on_interrupt(session, lambda m: out.print(f"[yellow]{escape(m)}[/]"))
        try:
            final = session.run()
        finally:
            import signal

            signal.signal(signal.SIGINT, previous)
            bus.close()
        out.print(f"session {final.value} at step(s) "
                  + ", ".join(f"{t.stage} {t.step_count}" for t in trainers)
                  + (f"; evaluate with: symrl-robot eval {run.path}"
                     if all(t.done for t in trainers) else
                     f"; continue with: symrl-robot train {spec.name} --run-dir {run.path} "
                     "--resume"), highlight=False, soft_wrap=True, markup=False)
        if console and not exit_when_done and sys.stdin.isatty():  # a person is there
            from app.plots import session_summary

            view.show_summary(f"**Session {final.value}.**  \n"
                              + session_summary(run.path, config.stages))
            _stay_up(view.url)
    finally:
        bus.close()
        for close in closers:
            close()
        cell.close()
        if lock is not None:
            from app.plots import write_stage_plot

            for stage_name in config.stages:
                write_stage_plot(run.path, stage_name)
            stop_session(run.path, "unknown" if final is None else final.value)
            lock.release()


def _cell_options(config: RunConfig, backend: Optional[str], cell: Optional[Path],
                  production: bool = False) -> tuple[str, dict]:
    """The backend a trained policy runs on now (default: the one it was trained on) and
    its options: a real cell's file may be given anew (a policy trained in the sim)."""
    name = backend or config.backend
    if name == config.backend and cell is None:
        cell = config.backend_options.get("cell_file")
        if cell is None:
            return name, dict(config.backend_options)
    return name, backend_options(name, None if cell is None else Path(cell), production)


def _session_wiring(cell, stages, spec, sigma: float, console: bool, operator: Optional[str],
                    backend: str, host: str, port: int, record_to: Optional[Path],
                    run_name: str, totals: dict[str, Optional[int]],
                    token: Optional[str] = None):
    """A Session over `stages` with the console, the recording and the terminal subscribed;
    returns (session, bus, closers)."""
    from app.events import EventBus
    from app.session import Session, SessionOptions

    operator = operator or get_backend(backend).operator
    if operator not in ("auto", "console"):
        raise RunError(f"unknown operator {operator!r}; choose auto or console")
    if operator == "console" and not console:
        raise RunError(f"--backend {backend} needs the console to answer reset prompts (drop "
                       "--no-console, or pass --operator auto)")
    bus, closers = EventBus(), []
    session = Session(cell, stages, bus, SessionOptions(operator=operator, interactive=console))
    try:
        if record_to is not None:
            from app.recording import Recorder, next_recording_path

            recorder = Recorder(next_recording_path(record_to), run_name, spec.name)
            bus.subscribe(recorder, "recorder")
            closers.append(recorder.close)
            out.print(f"recording: {recorder.path}", highlight=False, markup=False)
        if console:
            from console.server import Console

            view = _console(session.send, spec.name, sigma, host, port, token, cell.speed_scale)
            bus.subscribe(view, "console", maxsize=256)
            closers.append(view.close)
            _announce(view, port)
        terminal = _TerminalView(totals, spec.name)
        bus.subscribe(terminal, "terminal", maxsize=256)
        closers.insert(0, terminal.close)
    except BaseException:
        bus.close()
        for close in closers:
            close()
        raise
    return session, bus, closers


def _run_session(session, bus, closers) -> None:
    import signal

    from app.session import send_stop_on_interrupt

    previous = send_stop_on_interrupt(session, lambda m: out.print(f"[yellow]{escape(m)}[/]"))
    try:
        session.run()
    finally:
        signal.signal(signal.SIGINT, previous)
        bus.close()
        for close in closers:
            close()


def _write_json(run_path: Path, stem: str, summary: dict) -> Path:
    path, n = run_path / f"{stem}.json", 1
    while path.exists():  # an earlier evaluation is never overwritten
        n += 1
        path = run_path / f"{stem}-{n}.json"
    path.write_text(json.dumps(summary, indent=1) + "\n")
    return path


@cli.command("eval")
def evaluate_cmd(
    run_dir: Path = typer.Argument(..., help="a run directory made by `train`"),
    episodes: int = typer.Option(50, min=1),
    max_actions: Optional[int] = typer.Option(
        None, min=1, help="cap on an episode's primitives: the supporting ones and the main "
        "policy's one pick (default: room for the run's supporting episodes, each of up to 3 "
        "pre-primitive tries and an action, then the pick: 13 for 3)"),
    seed: Optional[int] = typer.Option(None, help="scene seed (default: the run's seed + 10000)"),
    placement: Optional[str] = typer.Option(
        None, help="sim only: any | reachable | unreachable placements, or split: half the "
        "episodes unreachable (Targeted-Pick: buried), half reachable, reported each and as "
        "their even mix"),
    sigma: Optional[float] = typer.Option(None, help="the selector's threshold (default: "
                                          "the run's, else the task's)"),
    backend: Optional[str] = typer.Option(None, help="where to evaluate (default: where the "
                                          f"run trained): {', '.join(BACKENDS)}"),
    cell: Optional[Path] = typer.Option(None, help="the real cell's file (--backend ur5e)"),
    console: Optional[bool] = typer.Option(None, "--console/--no-console", help="the viser "
                                           "console (default: on a real cell)"),
    operator: Optional[str] = typer.Option(None, help="who sets up scenes: auto | console"),
    host: str = typer.Option("127.0.0.1", help="console address"),
    port: int = typer.Option(8080, min=1, max=65535, help="console port"),
    token: Optional[str] = typer.Option(None, help="the console's access token (default: a "
                                        "random one when --host is not loopback)"),
    speed_scale: float = typer.Option(1.0, help="real cell: fraction of the move speeds"),
    as_json: bool = typer.Option(False, "--json", help="print one JSON object"),
) -> None:
    """Declutter rate of M-Equi (main only) and, once trained, M-S-Equi (main + support),
    in the sim or on the real cell; the results go to RUN_DIR/eval-*.json."""
    from app.evaluate import EvalResult, action_cap, evaluate, evaluate_split
    from app.policy_stages import EvalStage

    _check_sigma(sigma)
    if placement is not None and placement not in (*PLACEMENTS, "split"):
        raise RunError(f"unknown placement {placement!r}; choose one of: "
                       f"{', '.join((*PLACEMENTS, 'split'))}")
    run = RunDir.open(run_dir)
    config = run.config()
    spec = get_task(config.task)
    name, options = _cell_options(config, backend, cell)
    real = get_backend(name).needs_cell_file
    if real and placement is not None:
        raise RunError("--placement is for the sim: on a real cell the operator sets the "
                       "scenes up")
    sigma = config.selector_sigma(spec.sigma) if sigma is None else sigma
    main_agent, main_step = _load_agent(run.main_policy_run(config), "main", config.agent,
                                        config.seed)
    support = None
    if run.checkpoint_files("support"):
        support, support_step = _load_agent(run, "support", config.support_agent, config.seed)
    _torch_one_thread()
    if placement is not None and placement != "split":
        options["placement"] = placement
    if spec.eval_objects != "train" and not real:
        options["objects"] = spec.eval_objects
    scene_seed = config.seed + 10_000 if seed is None else seed
    cap = config.support_episode_cap(spec.max_support_episodes)
    max_actions = action_cap(cap, config.max_pre_attempts) if max_actions is None else max_actions
    summary = {"run_dir": str(run.path), "task": spec.name, "backend": name,
               "episodes": episodes, "placement": placement or "any",
               "max_actions": max_actions, "sigma": sigma, "max_support_episodes": cap,
               "seed": scene_seed, "main_checkpoint_step": main_step}
    agents = {"M-Equi": None} | ({"M-S-Equi": support} if support is not None else {})

    def cell_for(kind: str | None):
        chosen = options if kind is None else options | {"placement": kind}
        return make_cell(name, Workspace(), spec, scene_seed, chosen, speed_scale)

    def described(result) -> dict:
        lo, hi = result.wilson()
        return {"declutter_rate": result.rate, "ci95": [lo, hi], "successes": result.successes,
                "episodes": result.episodes,
                "support_actions_per_episode": result.support_actions / result.episodes}

    settings = dict(max_actions=max_actions, seed=scene_seed, max_support_episodes=cap,
                    sigma=sigma, max_pre_attempts=config.max_pre_attempts)
    if real or console:  # a session: the operator's prompts, the console, stop and faults
        the_cell = cell_for(None)
        try:
            stages = [EvalStage(method, episodes, max_actions, task=spec, cell=the_cell,
                                main=main_agent, support=sup, sigma=sigma,
                                max_support_episodes=cap,
                                max_pre_attempts=config.max_pre_attempts, seed=scene_seed)
                      for method, sup in agents.items()]
            wiring = _session_wiring(the_cell, stages, spec, sigma, console is not False,
                                     operator, name, host, port, None, run.path.name,
                                     {stage.stage: episodes for stage in stages}, token)
            _run_session(*wiring)
        finally:
            the_cell.close()
        for stage in stages:
            if stage.result is None:
                raise RunError(f"evaluation stopped before {stage.name} finished; nothing "
                               "written")
            summary[stage.name] = described(stage.result)
    else:
        for method, sup in agents.items():
            # the same scenes for both: the cell is rebuilt from the same seed
            with out.status(f"evaluating {method} on {episodes} scenes", spinner="dots"):
                if placement == "split":
                    split = evaluate_split(spec, cell_for, main_agent, sup, episodes, **settings)
                    summary[method] = described(split) | {
                        "by_placement": {p: described(r) for p, r in split.parts.items()}}
                    continue
                the_cell = cell_for(None)
                try:
                    result: EvalResult = evaluate(spec, the_cell, main_agent, sup, episodes,
                                                  **settings)
                finally:
                    the_cell.close()
            summary[method] = described(result)
    if support is not None:
        summary["support_checkpoint_step"] = support_step
        base = summary["M-Equi"]["declutter_rate"]
        summary["ratio"] = summary["M-S-Equi"]["declutter_rate"] / base if base else None
    stem = ("eval" if name == "sim" else f"eval-{name}") + f"-{placement or 'any'}-{scene_seed}"
    written = _write_json(run.path, stem, summary)
    if as_json:
        print(json.dumps(summary))
        return
    for method in agents:
        r = summary[method]
        parts = r.get("by_placement", {})
        count = "an even mix" if parts else f"{r['successes']}/{episodes}"
        out.print(f"{spec.name} {method:8s}: declutter {count} = {r['declutter_rate']:.2f} "
                  f"(95 % CI {r['ci95'][0]:.2f}-{r['ci95'][1]:.2f}), "
                  f"{r['support_actions_per_episode']:.1f} supporting actions per episode"
                  + "".join(f"; {p} {q['successes']}/{q['episodes']} = "
                            f"{q['declutter_rate']:.2f}" for p, q in parts.items()),
                  highlight=False, markup=False)
    out.print(f"results: {written}", highlight=False, soft_wrap=True, markup=False)


@cli.command("run")
def run_cmd(
    task: str = typer.Argument(..., help=f"one of: {', '.join(TASKS)}"),
    policies: Path = typer.Option(..., help="the run directory whose trained policies pick"),
    backend: Optional[str] = typer.Option(None, help="default: where the policies trained"),
    cell: Optional[Path] = typer.Option(None, help="the real cell's file (--backend ur5e)"),
    episodes: Optional[int] = typer.Option(None, min=1, help="stop after this many picks "
                                           "attempted (default: until stopped)"),
    sigma: Optional[float] = typer.Option(None, help="the selector's threshold (default: "
                                          "the run's, else the task's)"),
    seed: int = typer.Option(0, help="seeds the sim's scenes and the put-backs"),
    console: bool = typer.Option(True, "--console/--no-console", help="the viser console"),
    operator: Optional[str] = typer.Option(None, help="who refills the bin: auto (the sim's "
                                           "automatic operator) | console (a person)"),
    host: str = typer.Option("127.0.0.1", help="console address"),
    port: int = typer.Option(8080, min=1, max=65535, help="console port"),
    token: Optional[str] = typer.Option(None, help="the console's access token (default: a "
                                        "random one when --host is not loopback)"),
    record: bool = typer.Option(True, "--record/--no-record", help="OUT/session.rrd"),
    out_dir: Optional[Path] = typer.Option(None, "--out", help="default: "
                                           "POLICIES/production-DATE"),
    speed_scale: float = typer.Option(1.0, help="real cell: fraction of the move speeds"),
) -> None:
    """Production picking: the trained main and supporting policies act greedily with the
    selector, nothing learns, until stopped; picks, picks per hour and supporting actions per
    pick in the terminal and the console; a summary in OUT/production.json."""
    from app.events import SessionEvent
    from app.policy_stages import ProductionStage

    spec = get_task(task)
    _check_sigma(sigma)
    run = RunDir.open(policies)
    config = run.config()
    source = get_task(config.task)
    if (source.main, source.support) != (spec.main, spec.support):
        raise RunError(f"{policies} holds {source.name} policies, not {spec.name}'s")
    if not run.checkpoint_files("support"):
        raise RunError(f"{policies} has no supporting policy yet; train it first (or `eval` "
                       "the main policy alone)")
    name, options = _cell_options(config, backend, cell, production=True)
    target = out_dir or run.path / f"production-{time.strftime('%Y%m%d-%H%M%S')}"
    RunDir.check_new(target)
    sigma = config.selector_sigma(spec.sigma) if sigma is None else sigma
    main_agent, _ = _load_agent(run.main_policy_run(config), "main", config.agent, config.seed)
    support, _ = _load_agent(run, "support", config.support_agent, config.seed)
    _torch_one_thread()
    the_cell = make_cell(name, Workspace(), spec, seed, options, speed_scale)
    try:
        target.mkdir(parents=True, exist_ok=True)
        reports: list = []
        stage = ProductionStage(max_episodes=episodes, report=lambda t: reports.append(t),
                                task=spec, cell=the_cell, main=main_agent, support=support,
                                sigma=sigma,
                                max_support_episodes=config.support_episode_cap(
                                    spec.max_support_episodes),
                                max_pre_attempts=config.max_pre_attempts, seed=seed)
        session, bus, closers = _session_wiring(
            the_cell, [stage], spec, sigma, console, operator, name, host, port,
            target if record else None, target.name, {"run": episodes}, token)
        stage.report = lambda text: bus.publish(SessionEvent("info", text, stage.step_count))
        out.print(f"picking with {policies}" + (f" at {speed_scale:.0%} speed"
                                               if speed_scale != 1.0 else ""), highlight=False, markup=False)
        _run_session(session, bus, closers)
    finally:
        the_cell.close()
    summary = {"task": spec.name, "policies": str(run.path), "backend": name,
               "sigma": sigma} | stage.summary()
    (target / "production.json").write_text(json.dumps(summary, indent=1) + "\n")
    out.print(f"{stage.describe()}; summary: {target / 'production.json'}", highlight=False,
              soft_wrap=True, markup=False)


@cli.command("calibrate-sigma")
def calibrate_sigma(
    run_dir: Path = typer.Argument(..., help="a run directory with a trained main policy"),
    episodes: int = typer.Option(100, min=2),
    seed: Optional[int] = typer.Option(None, help="scene seed (default: the run's seed + 20000)"),
) -> None:
    """Roll out the main policy and propose sigma from V^M on successful vs failed picks."""
    from app.calibration import plot_values, propose_sigma, rollout_values

    run = RunDir.open(run_dir)
    config = run.config()
    spec = get_task(config.task)
    main_agent, step = _load_agent(run.main_policy_run(config), "main", config.agent, config.seed)
    _torch_one_thread()
    scene_seed = config.seed + 20_000 if seed is None else seed
    cell = make_cell(config.backend, Workspace(), spec, scene_seed, dict(config.backend_options))
    try:
        with Progress(TextColumn("rolling out the main policy"), BarColumn(),
                      TextColumn("{task.completed}/{task.total} picks"), TimeRemainingColumn(),
                      console=out, transient=True) as bar:
            picks = bar.add_task("picks", total=episodes)
            values, successes = rollout_values(
                spec, cell, main_agent, episodes, scene_seed,
                on_episode=lambda n: bar.update(picks, completed=n))
    finally:
        cell.close()
    try:
        proposal = propose_sigma(values, successes)
    except ValueError as exc:
        raise RunError(f"cannot calibrate sigma from {episodes} picks: {exc}") from None
    plot = run.path / "plots" / "sigma.png"
    plot_values(proposal, plot, f"{spec.name}: main policy @ step {step}")
    table = Table("picks", "count", "V^M median", "V^M 10-90 %")
    for label, sel in (("successful", successes), ("failed", ~successes)):
        v = values[sel]
        table.add_row(label, str(sel.sum()), f"{np.median(v):.3f}",
                      f"{np.percentile(v, 10):.3f} - {np.percentile(v, 90):.3f}")
    out.print(table)
    out.print(f"proposed sigma {proposal.sigma:.3f} (Table III grid: {proposal.grid_sigma:.1f}; "
              f"task default {spec.sigma:.1f}): {proposal.true_positive_rate:.0%} of successful "
              f"and {proposal.false_positive_rate:.0%} of failed picks at or above it; "
              f"plot: {plot}", highlight=False, markup=False)
    out.print(f"use it: symrl-robot train {spec.name} --stage support --main-from {run.path} "
              f"--sigma {proposal.sigma:.2f}", highlight=False, markup=False)


@cli.command()
def review(
    run_dir: Path = typer.Argument(..., help="a run directory made by `train`"),
    web: bool = typer.Option(False, "--web", help="serve the Rerun web viewer (headless box)"),
    no_open: bool = typer.Option(False, "--no-open", help="print the summary only"),
    bind: str = typer.Option("127.0.0.1", help="--web: address to serve on"),
    port: int = typer.Option(9090, help="--web: the web viewer's HTTP port"),
    grpc_port: int = typer.Option(9876, help="--web: the port the viewer streams data from"),
) -> None:
    """Summarise a session from its recording, then open it in the Rerun viewer."""
    import os
    import subprocess

    from app.review import summarise

    run = RunDir.open(run_dir)
    summary = summarise(run.path)
    if not summary.recordings:
        raise RunError(f"{run_dir} has no session.rrd (was it trained with --no-record?)")
    table = Table("recorded", "value")
    table.add_row("recordings", ", ".join(p.name for p in summary.recordings))
    table.add_row("steps", str(summary.steps))
    for policy, n in sorted(summary.by_policy.items()):
        table.add_row(f"{policy}-policy primitives", str(n))
    table.add_row("main picks: success", f"{summary.main_successes}/{summary.main_picks} = "
                  f"{summary.pick_success_rate:.2f}")
    for stage, step in summary.last_step.items():
        table.add_row(f"last {stage}-stage step", str(step))
    for kind, n in sorted(summary.events.items()):
        table.add_row(f"events: {kind}", str(n))
    out.print(table)
    for fault in summary.faults:
        out.print(f"[red]{escape(fault)}[/]", highlight=False)
    if no_open:
        return
    files = [str(p) for p in summary.recordings]
    rerun = [sys.executable, "-m", "rerun"]
    if web:
        from urllib.parse import quote

        proxy = quote(f"rerun+http://{bind}:{grpc_port}/proxy", safe="")
        out.print(f"serving the Rerun web viewer: open http://{bind}:{port}?url={proxy} "
                  "(Ctrl-C to end)", highlight=False, markup=False)
        cmd = rerun + ["--serve-web", "--bind", bind, "--web-viewer-port", str(port),
                       "--port", str(grpc_port), *files]
    else:
        if not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
            raise RunError("no display here to open the Rerun viewer; use --web (and open "
                           "the printed address) or --no-open")
        cmd = rerun + files
    import signal

    # the viewer (python -m rerun, which starts the rerun binary) runs in its own process
    # group: whatever ends this command (Ctrl-C, SIGTERM) ends the whole group
    viewer = subprocess.Popen(cmd, start_new_session=True)
    previous = signal.signal(signal.SIGTERM, lambda *_: (_ for _ in ()).throw(KeyboardInterrupt))
    try:
        viewer.wait()
    except KeyboardInterrupt:
        pass
    finally:
        signal.signal(signal.SIGTERM, previous)
        for sig in (signal.SIGTERM, signal.SIGKILL):
            try:
                os.killpg(viewer.pid, sig)
                viewer.wait(10)
                break
            except (ProcessLookupError, subprocess.TimeoutExpired):
                continue


def _cell_file(cell: Path):
    from robot.cell_file import load_cell_file

    return load_cell_file(cell)


@cli.command()
def check(
    cell: Path = typer.Option(..., help="the real cell's file (cell.toml)"),
    motion: bool = typer.Option(False, "--motion", help="then move the empty arm to the box's "
                                "four corners, slowly, and home"),
    speed_scale: float = typer.Option(0.3, help="--motion: fraction of the cell file's speeds"),
    yes: bool = typer.Option(False, "--yes", help="--motion: do not ask before moving"),
) -> None:
    """Try each device of the real cell and print what answered (the hand-eye transform is a
    row too); with --motion, show the workspace box with the arm."""
    from robot.ur5e import cell as ur_cell
    from robot.ur5e.tools import check_devices

    cell_file = _cell_file(cell)
    results = check_devices(cell_file, ur_cell.CONNECT_RTDE)
    table = Table("device", "answered", "detail", "s")
    colours = {"yes": "green", "no": "red", "missing": "yellow"}
    for r in results:
        table.add_row(r.device, f"[{colours[r.state]}]{r.state}[/]", escape(r.detail),
                      f"{r.seconds:.1f}")
    out.print(table)
    if not all(r.ok for r in results):
        raise typer.Exit(1)
    if motion:
        _check_motion(cell_file, speed_scale, yes)


def _check_motion(cell_file, speed_scale: float, yes: bool) -> None:
    from robot.ur5e import cell as ur_cell
    from robot.ur5e.cell import disconnect_rtde
    from robot.ur5e.tools import connect_arm, visit_corners

    above = cell_file.arm.approach_m
    if not yes and not typer.confirm(f"The arm will move to the box's four corners, "
                                     f"{above * 100:.0f} cm above the table, at "
                                     f"{speed_scale:.0%} speed. Is the box empty and the "
                                     "emergency stop at hand?"):
        raise RunError("check --motion: not confirmed; nothing moved")
    arm, rtde = connect_arm(cell_file, ur_cell.CONNECT_RTDE, speed_scale)
    try:
        visits = visit_corners(arm, above)
    finally:
        disconnect_rtde(rtde)
    table = Table("corner", "commanded (m)", "reached (m)", "error (mm)")
    for v in visits:
        table.add_row(v.corner, "(%.3f, %.3f, %.3f)" % v.commanded_m,
                      "(%.3f, %.3f, %.3f)" % v.reached_m, f"{v.error_mm:.1f}")
    out.print(table)
    out.print("the arm is home; if the corners were not where the box is, fix [workspace] in "
              "the cell file", highlight=False)


calibrate = typer.Typer(help="Calibrate the real cell: hand-eye, target colour.",
                        rich_markup_mode=None,
                        no_args_is_help=True)
cli.add_typer(calibrate, name="calibrate")


@calibrate.command("hand-eye")
def calibrate_hand_eye_cmd(
    cell: Path = typer.Option(..., help="the real cell's file (cell.toml)"),
    poses: Path = typer.Option(..., help="TOML with `poses = [[x, y, z, rx, ry, rz], ...]`: "
                               "UR poses (m, rotation vector) with the board in view"),
    speed_scale: float = typer.Option(0.5, help="fraction of the cell file's speeds"),
) -> None:
    """Eye-to-hand calibration with Zivid's API over robot poses; prints the residuals and
    writes the camera -> base transform where the cell file names it (hand_eye.npy)."""
    import tomllib

    from robot.ur5e import cell as ur_cell
    from robot.ur5e.cell import disconnect_rtde
    from robot.ur5e.tools import calibrate_hand_eye, connect_arm, write_hand_eye

    cell_file = _cell_file(cell)
    try:
        ur_poses = [list(map(float, p)) for p in tomllib.loads(poses.read_text())["poses"]]
    except (OSError, KeyError, TypeError, ValueError, tomllib.TOMLDecodeError) as exc:
        raise RunError(f"{poses}: needs `poses = [[x, y, z, rx, ry, rz], ...]` ({exc})") from None
    arm, rtde = connect_arm(cell_file, ur_cell.CONNECT_RTDE, speed_scale)
    try:
        result = calibrate_hand_eye(cell_file, arm.move_ur, rtde.receive.getActualTCPPose,
                                    ur_poses)
        arm.home()
    finally:
        disconnect_rtde(rtde)
    table = Table("pose", "rotation residual (deg)", "translation residual (mm)")
    for i, (rot, trans) in enumerate(result.residuals, 1):
        table.add_row(str(i), f"{rot:.3f}", f"{trans:.2f}")
    out.print(table)
    target, edited = write_hand_eye(cell_file, result)
    out.print(f"wrote {target}" + (f"; added hand_eye = \"{target.name}\" to {cell}"
                                   if edited else "") + "; next: symrl-robot check --cell "
              f"{cell} (the hand-eye row now reads yes)", highlight=False, soft_wrap=True, markup=False)


@calibrate.command("colour")
def calibrate_colour_cmd(
    cell: Path = typer.Option(..., help="the real cell's file (cell.toml)"),
) -> None:
    """Sample the target's colour from the side camera (hold it in the gripper at home, in
    the middle of the frame) and print the [colour] thresholds for the cell file."""
    from robot.ur5e.cameras import OpenCVSideCamera
    from robot.ur5e.tools import sample_colour

    cam = OpenCVSideCamera(_cell_file(cell).side_camera)
    try:
        sample = sample_colour(cam.capture())
    finally:
        cam.close()
    names = ("red", "green", "blue")
    out.print(f"median colour {sample.median_rgb} (RGB): {names[sample.channel]}; put this in "
              f"{cell}:", highlight=False, markup=False)
    print(f"[colour]\nchannel = {sample.channel}\nmin_value = {sample.min_value}\n"
          f"dominance = {sample.dominance}\nmin_fraction = 0.01")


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
