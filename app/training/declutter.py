"""Greedy evaluation: declutter rate of M-Equi (main only) and M-S-Equi (main + support).

An evaluation episode is what a training episode is (app/training/supervisor.py): while the main
policy is not confident (V^M(s) < sigma) the supporting policy runs its episodes, at most
`max_support_episodes`, then the main policy picks once and that pick decides the episode.
M-Equi is the main policy's one pick on the same scene. Each episode asks the cell for a
fresh, independent scene (the mock's automatic operator draws it from its seeded generator;
on the real cell the operator sets it up). Block tasks, Drawer-Pick and Targeted-Pick have
one object of interest, so the declutter rate (grasped / total objects of interest) is the
episode success rate (Drag-Pick clears a bin of several per episode: run_bin); in
Targeted-Pick picking a distractor first is a failure, as a mis-pick of an order
is (with several main picks allowed the main policy alone clears a buried target by picking
the distractors out of the way; docs/experiments.md has the figures).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from app.domains.resets import bin_empty, place_held
from app.domains.success import pick_succeeded
from app.domains.tasks import TaskSpec
from app.training.acting import Observation, Step, act, observe
from app.training.episode import EpisodeHooks, SupportStep, task_episode
from app.training.evidence import wilson
from learning.agent import ASRAgent
from learning.selector import RepeatGuard, ThresholdSelector, ValueSelector, make_selector
from robot.interfaces import Cell


@dataclass(frozen=True)
class EvalResult:
    """`episodes` and `successes`: objects of interest and those picked (one per episode,
    or a bin's worth per bin in a bin-clearing task: `bins` of them)."""

    episodes: int
    successes: int
    support_actions: int = 0
    actions: int = 0
    bins: int = 0

    @property
    def rate(self) -> float:
        return self.successes / self.episodes if self.episodes else float("nan")

    def wilson(self, z: float = 1.96) -> tuple[float, float]:
        return wilson(self.successes, self.episodes, z)


# The hard and the easy scenes of a task that makes a scene hard half of the time (Targeted-
# Pick: the target buried / apart; the block tasks: the block out of / in the main arm's reach).
SPLIT_PLACEMENTS = ("unreachable", "reachable")


@dataclass(frozen=True)
class SplitResult:
    """An even mix of the hard and the easy scenes, each half on scenes of its own kind: the
    tasks' "half of the time" exactly, without a random draw's luck in how many are hard
    (Targeted-Pick: 134 buried of the learning curve's 300 scenes, 151 of 300 others)."""

    parts: dict[str, EvalResult]

    @property
    def episodes(self) -> int:
        return sum(r.episodes for r in self.parts.values())

    @property
    def successes(self) -> int:
        return sum(r.successes for r in self.parts.values())

    @property
    def support_actions(self) -> int:
        return sum(r.support_actions for r in self.parts.values())

    @property
    def bins(self) -> int:
        return sum(r.bins for r in self.parts.values())

    @property
    def rate(self) -> float:
        return sum(r.rate for r in self.parts.values()) / len(self.parts)

    def wilson(self, z: float = 1.96) -> tuple[float, float]:
        """The halves' Wilson bounds, averaged (conservative for the mean of the two)."""
        bounds = [r.wilson(z) for r in self.parts.values()]
        return (sum(b[0] for b in bounds) / len(bounds), sum(b[1] for b in bounds) / len(bounds))


OnAct = Callable[[str, Step, float], None]  # (policy, the primitive it ran, V^M before)


@dataclass(frozen=True)
class EpisodeOutcome:
    success: bool
    actions: int  # primitives, the main pick included
    support_actions: int
    held_z_m: float | None = None  # keep_held: the grasp height of what the gripper holds


class _Greedy(EpisodeHooks[EpisodeOutcome]):
    """Evaluation's and production's episode: greedy, nothing stored, `max_actions`
    primitives at most (the main pick's kept free)."""

    def __init__(self, task, cell, main, selector, max_actions, rng, on_act, keep_held, main_guard):
        self.task, self.cell, self.main, self.rng = task, cell, main, rng
        self._selector, self.budget = selector, max_actions - 1
        self.on_act, self.keep_held, self.main_guard = on_act, keep_held, main_guard
        self.guard = RepeatGuard(cell.workspace.resolution_m)
        self.support_actions = 0

    def selector(self) -> ThresholdSelector | ValueSelector:
        return self._selector

    def budget_left(self) -> bool:
        return self.support_actions < self.budget

    def on_support(self, ss: SupportStep) -> None:
        self.support_actions += 1
        if self.on_act is not None:
            self.on_act("support", ss.step, ss.v_before)

    def cut_short(self, obs: Observation) -> Observation:
        if obs.held_z_m is None and not obs.flag:
            return obs
        if obs.held_z_m is not None:  # the cap came mid-sequence: clear it, look again
            place_held(self.task, self.cell, self.rng, obs.held_z_m)
        else:
            self.cell.support_arm.home()
        return observe(self.cell)

    def main_pick(self, obs: Observation, v: float, support_episodes: int) -> EpisodeOutcome:
        if self.on_act is not None and math.isnan(v):
            v = self.main.value(obs.scene, 0)
        step = act(
            self.main,
            self.task.main,
            obs,
            self.cell,
            self.cell.main_arm,
            0.0,
            guard=self.main_guard,
        )
        success = pick_succeeded(self.task.success, step.result, self.cell)
        if self.on_act is not None:
            self.on_act("main", step, v)
        held_z_m = step.after.held_z_m
        if held_z_m is not None and not self.keep_held:  # put down before the next scene
            place_held(self.task, self.cell, self.rng, held_z_m)
            held_z_m = None
        return EpisodeOutcome(success, self.support_actions + 1, self.support_actions, held_z_m)


def run_episode(
    task: TaskSpec,
    cell: Cell,
    main: ASRAgent,
    support: ASRAgent | None,
    selector: ThresholdSelector | ValueSelector,
    max_actions: int,
    rng: np.random.Generator,
    max_pre_attempts: int = 3,
    on_act: OnAct | None = None,
    keep_held: bool = False,
    main_guard: RepeatGuard | None = None,
) -> EpisodeOutcome:
    """One greedy task episode (app.training.episode): supporting episodes while V^M < sigma, then
    the main pick. `max_actions` caps the supporting primitives plus the main pick (a
    pre-primitive may be retried). `on_act` sees every primitive; with `keep_held` a picked
    object stays in the gripper (production delivers it), else it is put back before the
    next scene; `main_guard` keeps the main pick off spots already tried on the same scene
    (a bin)."""
    hooks = _Greedy(task, cell, main, selector, max_actions, rng, on_act, keep_held, main_guard)
    end = task_episode(hooks, cell, main, support, task.support, max_pre_attempts)
    assert end.picked is not None  # greedy episodes always end in the main pick
    return end.picked


@dataclass(frozen=True)
class BinOutcome:
    picked: int
    actions: int
    support_actions: int


def run_bin(
    task: TaskSpec,
    cell: Cell,
    main: ASRAgent,
    support: ASRAgent | None,
    selector: ThresholdSelector | ValueSelector,
    max_actions: int,
    rng: np.random.Generator,
    max_pre_attempts: int = 3,
    on_act: OnAct | None = None,
) -> BinOutcome:
    """A bin-clearing episode: task episodes (run_episode) on the same scene until it is
    empty or `task.bin_primitive_cap` primitives are spent; each picked object goes to the
    output tray, counted when the gripper still holds it at home. The main pick avoids the
    spots it already tried on an unchanged scene, as a greedy policy would otherwise repeat
    a failed pick to the cap."""
    picked = actions = support_actions = 0
    guard = RepeatGuard(cell.workspace.resolution_m)
    while actions < task.bin_primitive_cap:
        if bin_empty(cell):
            break
        budget = min(max_actions, task.bin_primitive_cap - actions)
        outcome = run_episode(
            task,
            cell,
            main,
            support,
            selector,
            budget,
            rng,
            max_pre_attempts,
            on_act,
            keep_held=True,
            main_guard=guard,
        )
        actions += outcome.actions
        support_actions += outcome.support_actions
        if outcome.success and cell.gripper.object_detected():
            # counted once it reaches the tray: a grasp that slips on the way home drops
            # its object back into the bin, to be picked (and counted) again
            picked += 1
            cell.deliver_held()
        elif outcome.held_z_m is not None:
            place_held(task, cell, rng, outcome.held_z_m)
    return BinOutcome(picked, actions, support_actions)


def action_cap(max_support_episodes: int, max_pre_attempts: int = 3) -> int:
    """Primitives in one episode when every supporting episode needs all its pre-primitive
    tries: each episode's tries and its act, then the main pick."""
    return max_support_episodes * (max_pre_attempts + 1) + 1


def evaluate(
    task: TaskSpec,
    cell: Cell,
    main: ASRAgent,
    support: ASRAgent | None,
    episodes: int,
    max_actions: int | None = None,
    seed: int = 0,
    on_episode=None,
    max_support_episodes: int | None = None,
    sigma: float | None = None,
    fresh_scene: Callable[[int], None] | None = None,
    on_act: OnAct | None = None,
    max_pre_attempts: int = 3,
    compare_values: bool = False,
) -> EvalResult:
    """`sigma` and `max_support_episodes` None: the task's; `max_actions` None: room for
    every supporting episode (action_cap). The main policy acts frozen (ASRAgent.frozen),
    alone and with the supporting one. `fresh_scene(i)` sets up episode i's scene (default:
    the cell's own request, which the mock answers from its seeded generator).
    `compare_values`: VPG's selector (learning.selector.ValueSelector) instead of sigma's."""
    main = main.frozen()
    cap = task.max_support_episodes if max_support_episodes is None else max_support_episodes
    max_actions = action_cap(cap) if max_actions is None else max_actions
    selector = make_selector(task.sigma if sigma is None else sigma, cap, compare_values)
    rng = np.random.default_rng(seed)
    successes = support_actions = actions = objects = 0
    for i in range(episodes):
        if fresh_scene is None:
            cell.request_scene(f"evaluation episode {i + 1}: set up a {task.name} scene")
        else:
            fresh_scene(i)
        if task.clear_bin:
            present = cell.objects_in_scene() or task.objects_per_scene
            binned = run_bin(
                task, cell, main, support, selector, max_actions, rng, max_pre_attempts, on_act
            )
            successes += binned.picked
            objects += present
            actions += binned.actions
            support_actions += binned.support_actions
            if on_episode is not None:
                on_episode(i + 1, binned.picked / present)
            continue
        objects += 1
        outcome = run_episode(
            task, cell, main, support, selector, max_actions, rng, max_pre_attempts, on_act
        )
        successes += outcome.success
        actions += outcome.actions
        support_actions += outcome.support_actions
        if on_episode is not None:
            on_episode(i + 1, outcome.success)
    return EvalResult(
        objects, successes, support_actions, actions, episodes if task.clear_bin else 0
    )


def evaluate_main(
    agent: ASRAgent, cell: Cell, task: TaskSpec, episodes: int, on_episode=None
) -> EvalResult:
    """The main policy alone, one greedy pick per fresh scene (the learning curve's metric)."""
    return evaluate(task, cell, agent, None, episodes, on_episode=on_episode)


def evaluate_split(
    task: TaskSpec,
    cell_for: Callable[[str], Cell],
    main: ASRAgent,
    support: ASRAgent | None,
    episodes: int,
    **options,
) -> SplitResult:
    """`evaluate` on half the episodes with hard scenes and half with easy ones: `cell_for`
    builds the cell of a placement (the same seed for both methods: the same scenes)."""
    parts = {}
    for k, placement in enumerate(SPLIT_PLACEMENTS):
        cell = cell_for(placement)
        try:
            n = episodes - episodes // 2 if k == 0 else episodes // 2
            parts[placement] = evaluate(task, cell, main, support, n, **options)
        finally:
            cell.close()
    return SplitResult(parts)
