"""The one run builder: a new run's validated directory and config from its options
(`NewRun`; `train` and the sweep), the stages' trainers (`build_trainers`), and a trained
run's policies loaded from its checkpoints (`load_policy`; `eval`, `run`, `calibrate-sigma`
and the sweep's stage 2). Nothing here prints: what the operator should know is returned or
handed to `tell`."""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path

import torch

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
from app.storage.runs import STAGE_CHOICES, RunConfig, RunDir, RunError, sigma_error, valid_sigma
from app.training.handover import choose_main
from app.training.supervisor import MainPolicyTrainer, SupportTrainer
from learning.agent import AgentConfig, ASRAgent
from learning.networks import NET_SIZES, sized


def check_sigma(sigma: float | None) -> None:
    if sigma is not None and not valid_sigma(sigma):
        raise RunError(
            f"--{sigma_error(sigma)} (`symrl-robot calibrate-sigma RUN_DIR` proposes one)"
        )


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
    sigma_from_evidence: bool = True  # off: the task's sigma (the sweep's fixed budgets)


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
        sigma_from_evidence=o.sigma_from_evidence,
        stop_on_evidence=o.stop_on_evidence,
        support_agent=method.agent(
            sized_agent(support_agent_config(spec.support, o.action_masks), o.net)
        ),
    )
    path = o.run_dir or Path("runs") / spec.name / f"{time.strftime('%Y%m%d-%H%M%S')}-s{o.seed}"
    RunDir.check_new(path)
    return path, config


def sized_agent(config: AgentConfig, net: str) -> AgentConfig:
    return replace(config, net=sized(config.net, net))


def load_policy(
    run: RunDir, stage: str, config: AgentConfig, seed: int, device="cpu", newest: bool = False
):
    """A stage's policy from its checkpoints, on `device`: the supporting policy's best by
    stage 2's evidence (its newest in runs that kept none), the main policy's as
    app.training.handover chooses it (the newest whose V^M holds up), or the newest with
    `newest` (VPG-Equi is judged by its last weights). Returns the agent, the checkpoint's
    step and what the operator should be warned of."""
    agent = ASRAgent(config, seed=seed, device=device)
    try:
        if stage == "main" and not newest:
            handover = choose_main(run, config, seed, device)
            state, warnings = handover.state, list(handover.warnings)
        else:
            state, warnings = (None, []) if newest else run.load_best(stage)
            if state is None:
                state, more = run.load_latest_checkpoint(stage)
                warnings += more
        agent.load_state_dict(state["agent"])
    except (KeyError, RuntimeError, ValueError) as exc:
        raise RunError(
            f"the {stage} checkpoint in {run.path} does not fit this task's "
            f"network ({type(exc).__name__})"
        ) from None
    return agent, state["step"], warnings


def _silent(text: str, warning: bool) -> None:
    pass


def build_trainers(
    config: RunConfig,
    spec: TaskSpec,
    cell,
    run: RunDir,
    resume: bool = False,
    device=None,
    main=None,
    tell: Callable[[str, bool], None] = _silent,
) -> list:
    """The stages' trainers on `device` (default: the CPU; a `--main-from` run's main policy
    loaded and frozen, or `main` where the caller loaded it already); a resumed run's restored
    from its directory. `tell(text, warning)`: what the operator should know."""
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
        elif main is not None:
            main_agent = main
        else:
            main_agent, _, warnings = load_policy(
                run.main_policy_run(config), "main", config.agent, config.seed, device
            )
            for w in warnings:
                tell(w, True)
        if "support" in config.stages:
            support = ASRAgent(config.support_agent, seed=config.seed + 1, device=device)
            trainers.append(SupportTrainer(config, spec, cell, main_agent, support, run))
    if resume:
        for trainer in trainers:
            for w in trainer.restore():
                tell(w, True)
            tell(
                f"{trainer.stage} stage: continuing at step {trainer.step_count} "
                f"with {len(trainer.replay)} stored transitions",
                False,
            )
    return trainers
