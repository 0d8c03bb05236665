"""How a sweep run of each kind trains and records its learning curve (see
app/experiments/sweep.py): `main` (a main policy, greedy picks every main_eval_every
steps), `alone` (that main on the task's scenes, once), `support` (the frozen main and a
supporting policy, the declutter rate every support_eval_every steps) and `parallel`
(VPG-Equi, judged at the end). Each returns the curve's rows.
"""

from __future__ import annotations

import math
import time
from pathlib import Path

from app.domains.tasks import get_task
from app.experiments.manifest import Manifest, SweepRun


def _new_run(run: SweepRun, manifest: Manifest, root: Path, **options):
    """The run as `train` would start it (app.training.builder) with the manifest's method,
    size and action space, its fixed budgets and the task's sigma; its directory created."""
    from app.storage.runs import RunDir
    from app.training.builder import NewRun, new_run

    path, config = new_run(
        get_task(run.task),
        NewRun(
            method=run.method,
            seed=run.seed,
            run_dir=root / run.path,
            net=manifest.net,
            action_masks=manifest.action_masks,
            gate=False,
            sigma_from_evidence=False,
            **options,
        ),
    )
    return RunDir.create(path, config)


def _device(manifest: Manifest):
    from learning.device import resolve_device

    return resolve_device(manifest.device)


def train_main(run: SweepRun, manifest: Manifest, root: Path) -> list[dict]:
    from app.domains.backends import make_cell
    from app.experiments.curves import main_point
    from app.training.builder import build_trainers
    from robot.workspace import Workspace

    task = get_task(run.task)
    steps = manifest.steps_of(task)
    directory = _new_run(run, manifest, root, stage="main", steps=steps)
    cell = make_cell("sim", Workspace(), task, run.seed)
    (trainer,) = build_trainers(directory.config(), task, cell, directory, device=_device(manifest))
    agent = trainer.agent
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
    """The main policy `run` builds on, as the hand-over chooses it, with the manifest's masks."""
    from app.domains.tasks import agent_config, with_masks
    from app.storage.runs import RunDir
    from app.training.builder import load_policy

    main_run = RunDir.open(root / run.needs)
    masks = agent_config(get_task(run.task).main, masks=manifest.action_masks)
    config = with_masks(main_run.config().agent, masks)
    agent, _, _ = load_policy(main_run, "main", config, run.seed, _device(manifest))
    return agent, main_run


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
    main, _ = _main_policy(run, manifest, root)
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
    from app.training.builder import build_trainers
    from robot.workspace import Workspace

    task = get_task(run.task)
    main, main_run = _main_policy(run, manifest, root)
    directory = _new_run(
        run,
        manifest,
        root,
        stage="support",
        support_steps=manifest.support_budget,
        main_from=main_run.path,
    )
    config = directory.config()
    cell = make_cell("sim", Workspace(), task, run.seed)
    (trainer,) = build_trainers(config, task, cell, directory, device=_device(manifest), main=main)
    support = trainer.support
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
    from app.training.builder import build_trainers
    from robot.workspace import Workspace

    task = get_task(run.task)
    directory = _new_run(
        run, manifest, root, steps=manifest.steps_of(task), support_steps=manifest.support_budget
    )
    config = directory.config()
    cell = make_cell("sim", Workspace(), task, run.seed)
    (trainer,) = build_trainers(config, task, cell, directory, device=_device(manifest))
    main, support = trainer.main, trainer.support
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
