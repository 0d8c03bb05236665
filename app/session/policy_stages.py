"""Frozen policies at work inside a Session (console, recording, prompts, stop, faults):
`EvalStage` evaluates them (the declutter rate, as in app/training/declutter.py) and
`ProductionStage` picks with them until stopped. Nothing learns; each primitive is published
as a StepEvent.

A stage offers what app/session/runner.py drives: `train(on_step)` runs it, `done`, `step_count`,
`checkpoint()`, `close()`, `prepare()`, `relabel()` and `set_request_scene()`.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable

import numpy as np

from app.domains.resets import RESETS, bin_empty, place_held, scene_instruction
from app.domains.robot_time import MotionClock, MotionModel
from app.domains.tasks import TaskSpec
from app.events import StepEvent
from app.training.acting import Step
from app.training.declutter import EvalResult, action_cap, evaluate, run_episode
from app.training.episode import step_event
from learning.agent import ASRAgent
from learning.selector import make_selector
from robot.interfaces import Cell

OnStep = Callable[[StepEvent], None]


class _FrozenStage:
    stage = "frozen"

    def __init__(
        self,
        task: TaskSpec,
        cell: Cell,
        main: ASRAgent,
        support: ASRAgent | None,
        sigma: float,
        max_support_episodes: int,
        max_pre_attempts: int,
        seed: int,
        compare_values: bool = False,
    ) -> None:
        """`compare_values`: VPG's selector (the higher best Q-value acts), not sigma's."""
        self.task, self.cell = task, cell
        self.compare_values = compare_values
        self.main = main.frozen()
        self.support = support
        self.sigma = sigma
        self.cap = max_support_episodes
        self.max_pre_attempts = max_pre_attempts
        self.seed = seed
        self.rng = np.random.default_rng(seed)
        self.step_count = 0
        self.episode = 0
        self.request_scene: Callable[[str], None] = cell.request_scene
        self.done = False
        self._on_step: OnStep | None = None
        self._successes: list[bool] = []

    def set_request_scene(self, request: Callable[[str], None]) -> None:
        self.request_scene = request

    def prepare(self) -> list[str]:
        return []

    def checkpoint(self) -> None:
        pass  # nothing learns

    def close(self) -> None:
        pass

    def relabel(self, step: int, episode: int, success: bool) -> str:
        raise IndexError("frozen policies learn nothing from a relabel")

    def _rolling(self) -> float:
        recent = self._successes[-50:]
        return sum(recent) / max(len(recent), 1)

    def _publish(self, policy: str, step: Step, main_value: float) -> None:
        self.step_count += 1
        success = policy == "main" and bool(step.result.object_detected)
        if self._on_step is not None:
            self._on_step(
                step_event(
                    step,
                    step_count=self.step_count,
                    episode=self.episode,
                    stage=self.stage,
                    policy=policy,
                    main_value=main_value,
                    sigma=self.sigma,
                    success=success,
                    rolling=self._rolling(),
                )
            )

    def fresh_scene(self, i: int) -> None:
        """The cell's autonomous reset where the task has one that needs no person (a block
        re-placed at random), else a prompt: the operator sets the scene up. The mock answers
        a prompt from its seeded generator, as a plain `evaluate` asks it to: the same
        scenes, so sim figures stay comparable."""
        if self.task.reset == "block-centroid" and not self.cell.rebuilds_scenes:
            RESETS[self.task.reset](
                self.task, self.cell, self.rng, None, i, request_scene=self.request_scene
            )
        else:
            self.request_scene(
                f"episode {i + 1}: set up a {self.task.name} scene"
                + (f" ({scene_instruction(self.task, i + 1)})" if self.task.scene_every else "")
            )


class EvalStage(_FrozenStage):
    """M-Equi (the main policy alone) or M-S-Equi over `episodes` fresh scenes."""

    stage = "eval"

    def __init__(self, name: str, episodes: int, max_actions: int | None = None, **kw) -> None:
        super().__init__(**kw)
        self.name = name
        self.stage = f"eval {name}"
        self.episodes = episodes
        self.max_actions = max_actions or action_cap(self.cap, self.max_pre_attempts)
        self.result: EvalResult | None = None

    def train(self, on_step: OnStep | None = None) -> None:
        self._on_step = on_step

        def episode_done(i: int, ok: bool) -> None:
            self.episode = i
            self._successes.append(ok)

        self.result = evaluate(
            self.task,
            self.cell,
            self.main,
            self.support,
            self.episodes,
            self.max_actions,
            seed=self.seed,  # the put-backs' draws, as a plain `evaluate` seeds them
            on_episode=episode_done,
            max_support_episodes=self.cap,
            sigma=self.sigma,
            fresh_scene=self._fresh,
            on_act=self._publish,
            max_pre_attempts=self.max_pre_attempts,
            compare_values=self.compare_values,
        )
        self.done = True

    def _fresh(self, i: int) -> None:
        self.episode = i + 1
        self.fresh_scene(i)


class ProductionStage(_FrozenStage):
    """Greedy picking with the selector until stopped: a picked target goes to the output
    tray; then (the bin holds no more of it) the operator refills it. After
    `max_failed_picks` failed picks in a row the operator is asked to look at the scene."""

    stage = "run"

    def __init__(
        self,
        max_failed_picks: int = 5,
        max_episodes: int | None = None,
        report: Callable[[str], None] | None = None,
        motion: MotionModel | None = None,
        **kw,
    ) -> None:
        super().__init__(**kw)
        self.max_failed_picks = max_failed_picks
        self.max_episodes = max_episodes  # tests and demos; None: until stopped
        self.report = report
        self.picks = self.attempts = self.support_actions = self.faults = 0
        self.given_up = 0  # scenes handed back to the operator after max_failed_picks
        self.started = time.monotonic()
        # what the same primitives take on the cell (app.domains.robot_time)
        self.clock = MotionClock(MotionModel() if motion is None else motion)

    @property
    def picks_per_hour(self) -> float:
        """By this process's wall clock: the simulator's speed, on the sim."""
        hours = (time.monotonic() - self.started) / 3600
        return self.picks / hours if hours > 0 else math.nan

    @property
    def picks_per_robot_hour(self) -> float:
        """By the robot time the same primitives take on the cell (the motion model)."""
        hours = self.clock.seconds / 3600
        return self.picks / hours if hours > 0 else math.nan

    def _publish(self, policy: str, step: Step, main_value: float) -> None:
        x, y = self.cell.workspace.pixel_to_world(*step.decision.pixel)
        self.clock.add(step.primitive.value, x, y, step.result.fault)
        super()._publish(policy, step, main_value)

    def summary(self) -> dict:
        return {
            "picks": self.picks,
            "attempts": self.attempts,
            "pick_success": self.picks / self.attempts if self.attempts else None,
            # per scene, as `eval` counts: a picked target, or a scene given up on (a
            # scene's failed attempts all count against pick_success)
            "scene_success": (
                self.picks / (self.picks + self.given_up) if self.picks + self.given_up else None
            ),
            "scenes_given_up": self.given_up,
            "picks_per_hour": round(self.picks_per_hour, 1),
            "robot_hours_estimated": round(self.clock.seconds / 3600, 4),
            "picks_per_robot_hour": round(self.picks_per_robot_hour, 1),
            "support_actions_per_pick": (self.support_actions / self.picks if self.picks else None),
            "hours": round((time.monotonic() - self.started) / 3600, 4),
            "primitives": self.step_count,
        }

    def describe(self) -> str:
        per_pick = f"{self.support_actions / self.picks:.1f}" if self.picks else "-"
        return (
            f"picks {self.picks}/{self.attempts} attempts · {self.picks_per_robot_hour:.0f} "
            f"picks per robot-hour (est.), {self.picks_per_hour:.0f} picks/h by the wall clock · "
            f"{per_pick} supporting actions per pick"
        )

    def train(self, on_step: OnStep | None = None) -> None:
        self._on_step = on_step
        selector = make_selector(self.sigma, self.cap, self.compare_values)
        max_actions = action_cap(self.cap, self.max_pre_attempts)
        failed = 0
        self.fresh_scene(0)
        while self.max_episodes is None or self.episode < self.max_episodes:
            self.episode += 1
            outcome = run_episode(
                self.task,
                self.cell,
                self.main,
                self.support,
                selector,
                max_actions,
                self.rng,
                self.max_pre_attempts,
                on_act=self._publish,
                keep_held=True,
            )
            self.attempts += 1
            self.support_actions += outcome.support_actions
            self._successes.append(outcome.success)
            if outcome.success:
                self.picks += 1
                self.cell.deliver_held()
                self.clock.add("place", 0.0, 0.0)  # to the output tray: a place, anywhere
            elif outcome.held_z_m is not None:  # a wrong object (not the target): back in the bin
                place_held(self.task, self.cell, self.rng, outcome.held_z_m)
            failed = 0 if outcome.success else failed + 1
            if self.report is not None:
                self.report(self.describe())
            if self.max_episodes is not None and self.episode >= self.max_episodes:
                break
            if outcome.success and (not self.task.clear_bin or bin_empty(self.cell)):
                self.request_scene(
                    f"picked {self.picks}: refill the bin ({self.task.summary.split(';')[0]})"
                )
            elif failed >= self.max_failed_picks:
                self.request_scene(
                    f"{failed} picks in a row failed: rearrange the scene, then confirm"
                )
                failed = 0
                self.given_up += 1
        self.done = True
