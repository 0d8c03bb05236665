"""The supervisor loop: observe -> select -> act -> detect success -> store -> train -> reset.

Stage 1 trains the main picking policy bandit-style: every pick ends the episode with
reward 1 (success from the cell's signals) or 0. Stage 2 freezes it and trains the
supporting policy: while V^M(s) < sigma the supporting policy acts in episodes of a
pre-primitive and an action (the pre-primitive retried while it fails), rewarded with
V^M(s') - V^M(s) + beta * 1{success}; then the main policy picks and the scene is reset.
"""

from __future__ import annotations

import math
import time
from collections import deque
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from app.acting import Observation, Step, act, observe
from app.resets import RESETS
from app.runs import RunConfig, RunDir
from app.success import pick_succeeded
from app.tasks import TaskSpec
from learning.agent import ASRAgent
from learning.replay import ReplayMemory, Transition
from learning.rewards import scene_change_reward, value_reward
from learning.selector import ThresholdSelector
from robot.interfaces import Cell
from robot.types import Primitive


@dataclass(frozen=True)
class StepRecord:
    """One primitive, as the terminal, metrics.csv (and later the console) see it."""

    step: int
    episode: int
    policy: str
    primitive: str
    pixel: tuple[int, int]
    rotation_bin: int
    reward: float
    success: bool
    explored: bool
    epsilon: float
    value: float  # the acting policy's max Q
    main_value: float  # V^M(s) of the scene it acted on
    sigma: float
    losses: dict[str, float]
    compute_ms: float
    motion_ms: float
    rolling_success: float
    fault: str | None

    def as_row(self) -> dict:
        return {"step": self.step, "episode": self.episode, "policy": self.policy,
                "primitive": self.primitive, "row": self.pixel[0], "col": self.pixel[1],
                "rotation_bin": self.rotation_bin, "reward": round(self.reward, 5),
                "success": int(self.success), "explored": int(self.explored),
                "epsilon": round(self.epsilon, 4), "value": round(self.value, 4),
                "main_value": round(self.main_value, 4), "sigma": self.sigma,
                "loss_q1": round(self.losses.get("loss_q1", math.nan), 5),
                "loss_q2": round(self.losses.get("loss_q2", math.nan), 5),
                "compute_ms": round(self.compute_ms, 2), "motion_ms": round(self.motion_ms, 2),
                "rolling_success": round(self.rolling_success, 4), "fault": self.fault or ""}


@dataclass
class _Learner:
    """An agent with its replay memory and update schedule."""

    agent: ASRAgent
    replay: ReplayMemory
    batch_size: int
    train_start: int
    rng: np.random.Generator

    def store_and_train(self, transition: Transition) -> dict[str, float]:
        self.replay.add(transition)
        if len(self.replay) < self.train_start:
            return {}
        return self.agent.update(self.replay.sample(self.batch_size, self.rng))


@dataclass
class _Stage:
    """Counters and hooks shared by both trainers."""

    config: RunConfig
    task: TaskSpec
    cell: Cell
    run: RunDir | None
    rng: np.random.Generator
    step_count: int = 0
    episode: int = 0
    recent: deque = field(default_factory=deque)

    def reset_scene(self, held_z_m: float | None) -> float:
        t0 = time.perf_counter()
        RESETS[self.task.reset](self.task, self.cell, self.rng, held_z_m, self.episode)
        return time.perf_counter() - t0

    def finish(self, record: StepRecord, stage: str, agent: ASRAgent, total: int) -> StepRecord:
        if self.run is not None:
            self.run.append_metrics(record.as_row())
            if self.step_count % self.config.checkpoint_every == 0 or self.step_count == total:
                self.run.save_checkpoint(self.step_count, {"agent": agent.state_dict()}, stage)
        return record

    def rolling(self, success: bool) -> float:
        self.recent.append(success)
        while len(self.recent) > self.config.rolling_window:
            self.recent.popleft()
        return self.rolling_rate()

    def rolling_rate(self) -> float:
        """Success of the recent episodes' main picks."""
        return sum(self.recent) / max(len(self.recent), 1)


def _record(stage: _Stage, policy: str, step: Step, reward: float, success: bool,
            epsilon: float, main_value: float, losses: dict[str, float], compute_s: float,
            motion_s: float, rolling: float) -> StepRecord:
    d = step.decision
    return StepRecord(stage.step_count, stage.episode, policy, step.primitive.value, d.pixel,
                      d.rotation_bin, reward, success, d.explored, epsilon, d.value, main_value,
                      stage.task.sigma, losses, compute_s * 1e3, motion_s * 1e3, rolling,
                      step.result.fault)


class MainPolicyTrainer:
    """Stage 1: the main picking policy, one pick per episode."""

    def __init__(self, config: RunConfig, task: TaskSpec, cell: Cell, agent: ASRAgent,
                 run: RunDir | None = None) -> None:
        rng = np.random.default_rng(np.random.SeedSequence(config.seed).spawn(2)[1])
        self.s = _Stage(config, task, cell, run, rng)
        self.agent = agent
        self.learner = _Learner(agent, ReplayMemory(pixels=cell.workspace.pixels),
                                config.agent.batch_size, config.train_start, rng)

    @property
    def step_count(self) -> int:
        return self.s.step_count

    @property
    def recent(self) -> deque:
        return self.s.recent

    @property
    def replay(self) -> ReplayMemory:
        return self.learner.replay

    @property
    def cell(self) -> Cell:
        return self.s.cell

    def step(self) -> StepRecord:
        s, cfg = self.s, self.s.config
        epsilon = cfg.epsilon(s.step_count)
        obs = observe(s.cell)
        step = act(self.agent, s.task.main, obs, s.cell, s.cell.main_arm, epsilon)
        success = pick_succeeded(s.task.success, step.result, s.cell)
        reward = float(success)
        t0 = time.perf_counter()
        losses = self.learner.store_and_train(Transition(
            obs.heightmap, 0, step.decision.pixel, step.decision.rotation_bin, reward,
            obs.heightmap, 0, True))
        compute_s = step.compute_s + time.perf_counter() - t0
        motion_s = step.result.motion_s + s.reset_scene(step.after.held_z_m)
        s.step_count += 1
        s.episode += 1
        record = _record(s, "main", step, reward, success, epsilon, step.decision.value, losses,
                         compute_s, motion_s, s.rolling(success))
        return s.finish(record, "main", self.agent, cfg.steps)

    def train(self, on_step: Callable[[StepRecord], None] | None = None) -> None:
        while self.s.step_count < self.s.config.steps:
            record = self.step()
            if on_step is not None:
                on_step(record)


class SupportTrainer:
    """Stage 2: the supporting policy, with the main policy frozen (greedy)."""

    def __init__(self, config: RunConfig, task: TaskSpec, cell: Cell, main: ASRAgent,
                 support: ASRAgent, run: RunDir | None = None) -> None:
        rng = np.random.default_rng(np.random.SeedSequence(config.seed).spawn(3)[2])
        self.s = _Stage(config, task, cell, run, rng)
        self.main = main
        self.support = support
        self.learner = _Learner(support, ReplayMemory(pixels=cell.workspace.pixels),
                                config.support_agent.batch_size, config.train_start, rng)
        self.selector = ThresholdSelector(task.sigma, config.max_support_episodes)

    @property
    def step_count(self) -> int:
        return self.s.step_count

    def main_value(self, obs: Observation) -> float:
        return self.main.value(obs.scene, 0)

    def _reward(self, before: Observation, after: Observation, v_before: float,
                v_after: float, bonus: bool) -> float:
        if self.s.config.support_reward == "scene":
            return scene_change_reward(before.scene, after.scene)
        return value_reward(v_before, v_after, bonus, self.s.task.beta)

    def episode(self, on_step: Callable[[StepRecord], None] | None = None) -> None:
        """Supporting episodes while the main policy is not confident, then its pick."""
        s, cfg, task = self.s, self.s.config, self.s.task
        s.episode += 1
        obs = observe(s.cell)
        pending: Transition | None = None  # the last supporting step, awaiting a main bonus
        support_episodes = 0
        while s.step_count < cfg.support_steps:
            v = self.main_value(obs)
            if self.selector.choose(v, support_episodes) == "main":
                break
            support_episodes += 1
            if pending is not None:  # a new supporting episode: no main pick followed
                self.learner.store_and_train(pending)
                pending = None
            obs, pending = self._support_episode(obs, v, on_step)
        else:
            if pending is not None:
                self.learner.store_and_train(pending)
            s.reset_scene(obs.held_z_m)
            return
        step = act(self.main, task.main, obs, s.cell, s.cell.main_arm, 0.0)
        success = pick_succeeded(task.success, step.result, s.cell)
        if pending is not None:
            bonus = task.bonus == "main-pick" and success and cfg.support_reward == "value"
            self.learner.store_and_train(Transition(
                pending.heightmap, pending.flag, pending.pixel, pending.rotation_bin,
                pending.reward + (task.beta or 0.0) * bonus, pending.next_heightmap,
                pending.next_flag, pending.done))
        rolling = s.rolling(success)
        motion_s = step.result.motion_s + s.reset_scene(step.after.held_z_m)
        # the frozen main policy's pick: a metrics row, not a supporting step
        record = _record(s, "main", step, float(success), success, 0.0, v, {},
                         step.compute_s, motion_s, rolling)
        if s.run is not None:
            s.run.append_metrics(record.as_row())
        if on_step is not None:
            on_step(record)

    def _support_episode(self, obs: Observation, v: float,
                         on_step: Callable[[StepRecord], None] | None
                         ) -> tuple[Observation, Transition | None]:
        """Pre-primitive (retried while it fails) -> action. Returns the observation after
        it and, for a main-pick bonus, the final transition still to be stored."""
        s, cfg, task = self.s, self.s.config, self.s.task
        attempts = 0
        while True:
            epsilon = cfg.support_epsilon(s.step_count)
            step = act(self.support, task.support, obs, s.cell, s.cell.support_arm, epsilon)
            after = step.after
            v_after = self.main_value(after) if after.scene is not obs.scene else v
            bonus = (task.bonus == "support-pick" and step.primitive is Primitive.PICK
                     and step.result.object_detected)
            reward = self._reward(obs, after, v, v_after, bonus)
            attempts += int(after.flag == 0)
            done = step.ends_sequence or (after.flag == 0 and attempts >= cfg.max_pre_attempts)
            transition = Transition(obs.heightmap, obs.flag, step.decision.pixel,
                                    step.decision.rotation_bin, reward, after.heightmap,
                                    after.flag, done)
            defer = done and task.bonus == "main-pick"
            t0 = time.perf_counter()
            losses = {} if defer else self.learner.store_and_train(transition)
            s.step_count += 1
            record = _record(s, "support", step, reward, bonus, epsilon, v, losses,
                             step.compute_s + time.perf_counter() - t0, step.result.motion_s,
                             s.rolling_rate())
            s.finish(record, "support", self.support, cfg.support_steps)
            if on_step is not None:
                on_step(record)
            obs, v = after, v_after
            if done:
                return obs, transition if defer else None
            if s.step_count >= cfg.support_steps:
                return obs, None

    def train(self, on_step: Callable[[StepRecord], None] | None = None) -> None:
        while self.s.step_count < self.s.config.support_steps:
            self.episode(on_step)
