"""How a sweep run of each kind trains and records its learning curve (see
app/experiments/sweep.py): `main` (a main policy, greedy picks every main_eval_every
steps), `alone` (that main on the task's scenes, once), `support` (the frozen main and a
supporting policy, the declutter rate every support_eval_every steps) and `parallel`
(VPG-Equi, judged at the end). Each returns the curve's rows and what done.json adds.

A manifest with `evidence = true` trains as `train` does: each stage ends on its evidence
(the budgets are caps), stage 2's sigma comes from its main's own picks, a supporting run's
last point judges the checkpoint `eval` loads (the best by stage 2's evidence), and VPG-Equi
gets twice the primitives the task's M-S-Equi run of the seed used, both stages together.
"""

from __future__ import annotations

import json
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
            gate=False,  # a comparison trains every method's stage 2, learnt main or not
            sigma_from_evidence=manifest.evidence,
            stop_on_evidence=manifest.evidence,
            **options,
        ),
    )
    return RunDir.create(path, config)


def _device(manifest: Manifest):
    from learning.device import resolve_device

    return resolve_device(manifest.device)


def _stage_end(trainer, directory) -> dict:
    """The stage's end as run.json keeps it (why, at which step, its robot time)."""
    from app.experiments.reliability import stages

    trainer.end_report()
    return stages(directory.path).get(trainer.stage, {})


def train_main(run: SweepRun, manifest: Manifest, root: Path) -> tuple[list[dict], dict]:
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
        while not trainer.done:  # its cap, or (evidence) its learnt plateau
            record = trainer.step()
            if record.step % manifest.main_eval_every == 0 or trainer.done:
                point(record.step)
        trainer.checkpoint()
        extra = {"stage": _stage_end(trainer, directory)} if manifest.evidence else {}
    finally:
        trainer.close()
        cell.close()
    return rows, extra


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


def main_alone(run: SweepRun, manifest: Manifest, root: Path) -> tuple[list[dict], dict]:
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
    return [_curve_row(run, task, result, extra, 0, t0, task.sigma)], {}


def _robot_s_per_step(directory, task, steps: int) -> float | None:
    """Estimated robot seconds per supporting step, the main's picks between episodes
    included (UR5e's default speeds): the report's robot-time axis where only the record
    is left."""
    from app.domains.robot_time import MotionModel, session_seconds
    from robot.workspace import Workspace

    seconds = session_seconds(directory.metrics_path, MotionModel(), Workspace())
    return round(seconds[-1] / steps, 2) if seconds and steps else None


def train_support(run: SweepRun, manifest: Manifest, root: Path) -> tuple[list[dict], dict]:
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
    rows, t0, extra = [], time.perf_counter(), {}

    def point(step: int, agent=support, weights: dict | None = None) -> None:
        trainer.learner.drain()
        sigma = trainer.s.live_sigma()  # with evidence: the hand-over's, from the main's picks
        result, more = support_point(
            task, main, agent, manifest.eval_episodes, run.seed, sigma, cap, manifest.placement
        )
        rows.append(_curve_row(run, task, result, more | (weights or {}), step, t0, sigma))

    try:
        said = trainer.prepare() if manifest.evidence else []
        point(0)
        next_point = manifest.support_eval_every
        while not trainer.done:  # its cap, or (evidence) its joint success's plateau
            trainer.episode()  # whole episodes: a curve point never interrupts one
            if trainer.step_count >= next_point and not trainer.done:
                point(trainer.step_count)
                next_point += manifest.support_eval_every
        trainer.checkpoint()
        if manifest.evidence:
            extra = {"stage": _stage_end(trainer, directory), "prepare": said}
            # the last point judges what `eval` and `run` would load: the best checkpoint
            from app.training.builder import load_policy

            best, at, _ = load_policy(
                directory, "support", support.config, run.seed, support.device
            )
            point(trainer.step_count, best, {"checkpoint_step": at})
        else:
            point(trainer.step_count)
        extra["robot_s_per_support_step"] = _robot_s_per_step(directory, task, trainer.step_count)
    finally:
        trainer.close()
        cell.close()
    return rows, extra


def _budget_of(run: SweepRun, manifest: Manifest, root: Path) -> tuple[int, int, dict]:
    """VPG-Equi's (steps, support_steps), doubled by its trainer: the caps, or (evidence)
    what the seed's M-S-Equi run used, its main's picks and its supporting steps."""
    task = get_task(run.task)
    if run.needs is None:
        return manifest.steps_of(task), manifest.support_budget, {}
    from app.experiments.manifest import DONE

    support = json.loads((root / run.needs / DONE).read_text())
    main = json.loads((root / support["run"]["needs"] / DONE).read_text())
    steps, support_steps = int(main["final"]["main_step"]), int(support["final"]["support_step"])
    return steps, support_steps, {"budget_of": {run.needs: [steps, support_steps]}}


def train_parallel(run: SweepRun, manifest: Manifest, root: Path) -> tuple[list[dict], dict]:
    from app.domains.backends import make_cell
    from app.experiments.curves import support_point
    from app.training.builder import build_trainers
    from robot.workspace import Workspace

    task = get_task(run.task)
    steps, support_steps, used = _budget_of(run, manifest, root)
    directory = _new_run(run, manifest, root, steps=steps, support_steps=support_steps)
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
    return [_curve_row(run, task, result, extra, trainer.step_count, t0, math.nan)], used


# -- the sweep ------------------------------------------------------------------------------
