"""What `train` builds a run from: its options (`NewRun`, one object instead of seventeen
arguments), the new run's validated directory and config (`new_run`), a resumed run's
raised caps, and the stages' trainers (`build_trainers`)."""

from __future__ import annotations

import time
from dataclasses import dataclass, replace
from pathlib import Path

import torch

from app.commands.common import check_sigma, load_agent, say, warn
from app.domains.backends import backend_options
from app.domains.methods import DEFAULT_METHOD, get_method
from app.domains.tasks import (
    TaskSpec,
    agent_config,
    check_masks,
    get_task,
    support_agent_config,
    with_masks,
)
from app.storage.runs import STAGE_CHOICES, RunConfig, RunDir, RunError
from app.training.supervisor import MainPolicyTrainer, SupportTrainer
from learning.agent import AgentConfig
from learning.networks import NET_SIZES, sized


@dataclass(frozen=True)
class NewRun:
    """A new run as `train`'s options give it (None: the task's default)."""

    backend: str = "sim"
    stage: str = "all"  # all | main | support
    steps: int | None = None  # stage 1's cap
    support_steps: int | None = None  # stage 2's cap
    main_from: Path | None = None  # stage 2 alone: the frozen main policy's run
    method: str = DEFAULT_METHOD
    seed: int = 0
    run_dir: Path | None = None  # default: runs/TASK/DATE-sSEED
    cell: Path | None = None  # the real cell's file
    sigma: float | None = None
    net: str = "small"
    updates: tuple[int, int] = (1, 2)  # gradient steps per transition: main, support
    action_masks: str = "engineered"
    object_dir: Path | None = None
    gate: bool = True
    stop_on_evidence: bool = True


def new_run(spec: TaskSpec, o: NewRun) -> tuple[Path, RunConfig]:
    """A new run's directory and config, validated; nothing is written yet (that waits until
    the cell answered, so a refused start leaves nothing behind)."""
    check_sigma(o.sigma)
    options = backend_options(o.backend, o.cell, object_dir=o.object_dir)
    stages = STAGE_CHOICES.get(o.stage)
    if stages is None:
        raise RunError(f"unknown stage {o.stage!r}; choose one of: all, main, support")
    method = get_method(o.method)
    if method.parallel and (o.stage != "all" or o.main_from is not None):
        raise RunError(f"{method.name} trains both policies together: no --stage, no --main-from")
    if not method.support:
        if "support" in stages and o.stage != "all":
            raise RunError(f"{method.name} has no supporting policy; --stage support is not one")
        stages = ("main",)
    if stages == ("support",) and o.main_from is None:
        raise RunError("--stage support needs --main-from RUN_DIR (a run with a main policy)")
    if o.main_from is not None:
        if "main" in stages:
            raise RunError("--main-from is for --stage support; a full run trains its own main")
        main_run = RunDir.open(o.main_from)
        source = get_task(main_run.config().task)
        trained = main_run.config().the_method().main_label
        if trained != method.main_label:
            raise RunError(
                f"{o.main_from} trained an {trained} main policy; {method.name} freezes an "
                f"{method.main_label} one (train it with --method {method.main_label.lower()})"
            )
        if (source.main, source.scene) != (spec.main, spec.scene):  # block-pick/-push share
            raise RunError(
                f"{o.main_from} trained the main policy of {source.name}, which "
                f"{spec.name} cannot use"
            )
        main_run.load_latest_checkpoint("main")  # fail now, before anything moves
        if o.gate:
            from app.training.evidence import check_main_learnt

            check_main_learnt(main_run)
    if o.net not in NET_SIZES:
        raise RunError(f"unknown --net {o.net!r}; choose one of: {', '.join(NET_SIZES)}")
    check_masks(o.action_masks)
    main_config = method.agent(sized_agent(agent_config(spec.main, masks=o.action_masks), o.net))
    if o.main_from is not None:  # the frozen main policy as it was trained (its size too)
        main_config = with_masks(main_run.config().agent, main_config)
    config = RunConfig(
        task=spec.name,
        backend=o.backend,
        seed=o.seed,
        stages=stages,
        steps=spec.main_steps if o.steps is None else o.steps,
        support_steps=spec.support_steps if o.support_steps is None else o.support_steps,
        support_reward=method.support_reward,
        method=method.name,
        sigma=o.sigma,
        backend_options=options,
        main_from=None if o.main_from is None else str(o.main_from.resolve()),
        net=o.net,
        updates_per_step=o.updates[0],
        support_updates_per_step=o.updates[1],
        agent=main_config,
        action_masks=o.action_masks,
        gate=o.gate,
        sigma_from_evidence=True,
        stop_on_evidence=o.stop_on_evidence,
        support_agent=method.agent(
            sized_agent(support_agent_config(spec.support, o.action_masks), o.net)
        ),
    )
    path = o.run_dir or Path("runs") / spec.name / f"{time.strftime('%Y%m%d-%H%M%S')}-s{o.seed}"
    RunDir.check_new(path)
    return path, config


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


def sized_agent(config: AgentConfig, net: str) -> AgentConfig:
    return replace(config, net=sized(config.net, net))


def default_net(device: torch.device) -> str:
    """The networks a new run gets without --net: the paper's where a GPU makes them cheap."""
    return "paper" if device.type == "cuda" else "small"


def build_trainers(
    config: RunConfig, spec: TaskSpec, cell, run: RunDir, resume: bool, device=None
) -> list:
    """The stages' trainers on `device` (default: the CPU; a `--main-from` run's main policy
    loaded and frozen); a resumed run's restored from its directory, with what the operator
    should know."""
    from learning.agent import ASRAgent

    device = device or torch.device("cpu")
    trainers: list = []
    if config.the_method().parallel:  # VPG-Equi: both policies from scratch, together
        from app.training.parallel import ParallelTrainer

        main_agent = ASRAgent(config.agent, seed=config.seed, device=device)
        support = ASRAgent(config.support_agent, seed=config.seed + 1, device=device)
        trainers.append(ParallelTrainer(config, spec, cell, main_agent, support, run))
    else:
        if "main" in config.stages:
            main_agent = ASRAgent(config.agent, seed=config.seed, device=device)
            trainers.append(MainPolicyTrainer(config, spec, cell, main_agent, run))
        else:
            main_agent, _ = load_agent(
                run.main_policy_run(config), "main", config.agent, config.seed, device
            )
        if "support" in config.stages:
            support = ASRAgent(config.support_agent, seed=config.seed + 1, device=device)
            trainers.append(SupportTrainer(config, spec, cell, main_agent, support, run))
    if resume:
        for trainer in trainers:
            for w in trainer.restore():
                warn(w)
            say(
                f"{trainer.stage} stage: continuing at step {trainer.step_count} "
                f"with {len(trainer.replay)} stored transitions"
            )
    return trainers
