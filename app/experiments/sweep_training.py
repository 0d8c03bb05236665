"""How a sweep run of each kind trains and records its learning curve (see
app/experiments/sweep.py): `main` (a main policy, greedy picks every main_eval_every
steps), `alone` (that main on the task's scenes, once), `support` (the frozen main and a
supporting policy, the declutter rate every support_eval_every steps) and `parallel`
(VPG-Equi, judged at the end). Each returns the curve's rows.
"""

from __future__ import annotations

import math
import time
from dataclasses import replace
from pathlib import Path

from app.domains.methods import Method, get_method
from app.domains.tasks import get_task
from app.experiments.manifest import Manifest, SweepRun


def _config(run: SweepRun, manifest: Manifest, method: Method, main_agent=None, **fields):
    """The run's config.toml: `train`'s for this method, task and size; `main_agent`: the
    frozen main policy's own agent config (its run's)."""
    from app.domains.tasks import agent_config, support_agent_config
    from app.storage.runs import RunConfig
    from learning.networks import sized

    task = get_task(run.task)

    def agent(config):
        return method.agent(replace(config, net=sized(config.net, manifest.net)))

    return RunConfig(
        task=task.name,
        seed=run.seed,
        method=method.name,
        support_reward=method.support_reward,
        net=manifest.net,
        action_masks=manifest.action_masks,
        agent=main_agent or agent(agent_config(task.main, masks=manifest.action_masks)),
        support_agent=agent(support_agent_config(task.support, manifest.action_masks)),
        **fields,
    )


def _device(manifest: Manifest):
    from learning.device import resolve_device

    return resolve_device(manifest.device)


def train_main(run: SweepRun, manifest: Manifest, root: Path) -> list[dict]:
    from app.domains.backends import make_cell
    from app.experiments.curves import main_point
    from app.storage.runs import RunDir
    from app.training.supervisor import MainPolicyTrainer
    from learning.agent import ASRAgent
    from robot.workspace import Workspace

    task = get_task(run.task)
    steps = manifest.steps_of(task)
    config = _config(run, manifest, get_method(run.method), stages=("main",), steps=steps)
    directory = RunDir.create(root / run.path, config)
    cell = make_cell("sim", Workspace(), task, run.seed)
    agent = ASRAgent(config.agent, seed=run.seed, device=_device(manifest))
    trainer = MainPolicyTrainer(config, task, cell, agent, directory)
    rows, t0 = [], time.perf_counter()

    def point(step: int) -> None:
        trainer.learner.drain()  # the policy of this step, its owed updates done
        result = main_point(agent, task, run.seed, manifest.eval_episodes)
        lo, hi = result.wilson()
        rows.append(
            {
                "kind": "main",
                "task": task.name,
                "method": run.method,
                "seed": run.seed,
                "main_step": step,
                "success_rate": result.rate,
                "ci_lo": lo,
                "ci_hi": hi,
                "wall_s": round(time.perf_counter() - t0, 1),
            }
        )

    try:
        point(0)
        while trainer.step_count < steps:
            record = trainer.step()
            if record.step % manifest.main_eval_every == 0 or record.step == steps:
                point(record.step)
        trainer.checkpoint()
    finally:
        trainer.close()
        cell.close()
    return rows


def _main_policy(run: SweepRun, manifest: Manifest, root: Path):
    from app.domains.tasks import agent_config, with_masks
    from app.storage.runs import RunDir
    from app.training.handover import choose_main
    from learning.agent import ASRAgent

    main_run = RunDir.open(root / run.needs)
    masks = agent_config(get_task(run.task).main, masks=manifest.action_masks)
    config, device = with_masks(main_run.config().agent, masks), _device(manifest)
    handover = choose_main(main_run, config, run.seed, device)
    agent = ASRAgent(config, seed=run.seed, device=device)
    agent.load_state_dict(handover.state["agent"])
    return agent, main_run, int(handover.state["step"])


def _curve_row(run, task, result, extra, step, t0, sigma) -> dict:
    lo, hi = result.wilson()
    return {
        "kind": run.kind,
        "task": task.name,
        "method": run.method,
        "seed": run.seed,
        "support_step": step,
        "declutter_rate": result.rate,
        "ci_lo": lo,
        "ci_hi": hi,
        "successes": result.successes,
        "episodes": result.episodes,
        "support_actions": result.support_actions,
        "sigma": sigma,
        **extra,
        "wall_s": round(time.perf_counter() - t0, 1),
    }


def main_alone(run: SweepRun, manifest: Manifest, root: Path) -> list[dict]:
    from app.experiments.curves import support_point

    task = get_task(run.task)
    main, _, _ = _main_policy(run, manifest, root)
    (root / run.path).mkdir(parents=True)
    t0 = time.perf_counter()
    result, extra = support_point(
        task,
        main,
        None,
        manifest.eval_episodes,
        run.seed,
        None,
        task.max_support_episodes,
        manifest.placement,
    )
    return [_curve_row(run, task, result, extra, 0, t0, task.sigma)]


def train_support(run: SweepRun, manifest: Manifest, root: Path) -> list[dict]:
    from app.domains.backends import make_cell
    from app.experiments.curves import support_point
    from app.storage.runs import RunDir
    from app.training.supervisor import SupportTrainer
    from learning.agent import ASRAgent
    from robot.workspace import Workspace

    task = get_task(run.task)
    main, main_run, _ = _main_policy(run, manifest, root)
    config = _config(
        run,
        manifest,
        get_method(run.method),
        stages=("support",),
        support_steps=manifest.support_budget,
        main_agent=main.config,
        main_from=str(main_run.path.resolve()),
    )
    directory = RunDir.create(root / run.path, config)
    cell = make_cell("sim", Workspace(), task, run.seed)
    support = ASRAgent(config.support_agent, seed=run.seed + 1, device=_device(manifest))
    trainer = SupportTrainer(config, task, cell, main, support, directory)
    cap = config.support_episode_cap(task.max_support_episodes)
    sigma = config.selector_sigma(task.sigma)
    rows, t0 = [], time.perf_counter()

    def point(step: int) -> None:
        trainer.learner.drain()
        result, extra = support_point(
            task, main, support, manifest.eval_episodes, run.seed, None, cap, manifest.placement
        )
        rows.append(_curve_row(run, task, result, extra, step, t0, sigma))

    try:
        point(0)
        next_point = manifest.support_eval_every
        while trainer.step_count < manifest.support_budget:
            trainer.episode()  # whole episodes: a curve point never interrupts one
            if trainer.step_count >= min(next_point, manifest.support_budget):
                point(trainer.step_count)
                next_point += manifest.support_eval_every
        trainer.checkpoint()
    finally:
        trainer.close()
        cell.close()
    return rows


def train_parallel(run: SweepRun, manifest: Manifest, root: Path) -> list[dict]:
    from app.domains.backends import make_cell
    from app.experiments.curves import support_point
    from app.storage.runs import RunDir
    from app.training.parallel import ParallelTrainer
    from learning.agent import ASRAgent
    from robot.workspace import Workspace

    task = get_task(run.task)
    config = _config(
        run,
        manifest,
        get_method(run.method),
        steps=manifest.steps_of(task),
        support_steps=manifest.support_budget,
    )
    directory = RunDir.create(root / run.path, config)
    cell = make_cell("sim", Workspace(), task, run.seed)
    device = _device(manifest)
    main = ASRAgent(config.agent, seed=run.seed, device=device)
    support = ASRAgent(config.support_agent, seed=run.seed + 1, device=device)
    trainer = ParallelTrainer(config, task, cell, main, support, directory)
    t0 = time.perf_counter()
    try:
        trainer.train()
        trainer.checkpoint()
    finally:
        trainer.close()
        cell.close()
    cap = config.support_episode_cap(task.max_support_episodes)
    result, extra = support_point(
        task, main, support, manifest.eval_episodes, run.seed, None, cap, manifest.placement, True
    )
    extra = {"main_steps": trainer.picker.step_count, **extra}  # its final weights, both
    return [_curve_row(run, task, result, extra, trainer.step_count, t0, math.nan)]


# -- the sweep ------------------------------------------------------------------------------
