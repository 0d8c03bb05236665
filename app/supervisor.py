"""The supervisor loop: observe -> act -> detect success -> store -> train -> reset.

This is stage 1 of the method, the main picking policy, trained bandit-style: every pick
ends the episode with reward 1 (the gripper still holds an object after the lift) or 0.
"""

from __future__ import annotations

import math
import time
from collections import deque
from dataclasses import dataclass
from typing import Callable

import numpy as np

from app.resets import RESETS, grasp_z
from app.runs import RunConfig, RunDir
from app.tasks import TaskSpec
from learning.agent import ASRAgent, Decision
from learning.replay import ReplayMemory, Transition
from robot.interfaces import Cell
from robot.types import Pose, PrimitiveResult


@dataclass(frozen=True)
class StepRecord:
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
    value: float
    losses: dict[str, float]
    compute_ms: float
    motion_ms: float
    rolling_success: float
    fault: str | None

    def as_row(self) -> dict:
        return {"step": self.step, "episode": self.episode, "policy": self.policy,
                "primitive": self.primitive, "row": self.pixel[0], "col": self.pixel[1],
                "rotation_bin": self.rotation_bin, "reward": self.reward,
                "success": int(self.success), "explored": int(self.explored),
                "epsilon": round(self.epsilon, 4), "value": round(self.value, 4),
                "loss_q1": round(self.losses.get("loss_q1", math.nan), 5),
                "loss_q2": round(self.losses.get("loss_q2", math.nan), 5),
                "compute_ms": round(self.compute_ms, 2), "motion_ms": round(self.motion_ms, 2),
                "rolling_success": round(self.rolling_success, 4), "fault": self.fault or ""}


def decision_to_pose(decision: Decision, heightmap: np.ndarray, cell: Cell,
                     rotations: int) -> Pose:
    """Pixel -> world through the workspace geometry; grasp height from the local maximum."""
    ws = cell.workspace
    row, col = decision.pixel
    x, y = ws.pixel_to_world(row, col)
    top = ws.grasp_height(heightmap, row, col)
    return Pose(x, y, grasp_z(top), ws.yaw_from_bin(decision.rotation_bin, rotations))


def pick_once(agent: ASRAgent, cell: Cell, task: TaskSpec, epsilon: float
              ) -> tuple[np.ndarray, Decision, Pose, PrimitiveResult, float]:
    """One main-policy pick: returns the observation, choice, pose, result, compute seconds."""
    heightmap = cell.heightmap()
    t0 = time.perf_counter()
    decision = agent.act(heightmap, flag=0, epsilon=epsilon)
    compute_s = time.perf_counter() - t0
    pose = decision_to_pose(decision, heightmap, cell, task.main.rotations)
    return heightmap, decision, pose, cell.main_arm.pick(pose), compute_s


class MainPolicyTrainer:
    def __init__(self, config: RunConfig, task: TaskSpec, cell: Cell, agent: ASRAgent,
                 run: RunDir | None = None) -> None:
        self.config = config
        self.task = task
        self.cell = cell
        self.agent = agent
        self.run = run
        self.replay = ReplayMemory(pixels=cell.workspace.pixels)
        self.rng = np.random.default_rng(np.random.SeedSequence(config.seed).spawn(2)[1])
        self.reset = RESETS[task.reset]
        self.step_count = 0
        self.recent: deque[bool] = deque(maxlen=config.rolling_window)

    def step(self) -> StepRecord:
        cfg = self.config
        epsilon = cfg.epsilon(self.step_count)
        heightmap, decision, pose, result, compute_s = pick_once(self.agent, self.cell,
                                                                 self.task, epsilon)
        success = result.object_detected
        reward = 1.0 if success else 0.0
        self.replay.add(Transition(heightmap, 0, decision.pixel, decision.rotation_bin, reward,
                                   heightmap, 0, True))
        losses: dict[str, float] = {}
        t0 = time.perf_counter()
        if len(self.replay) >= cfg.train_start:
            losses = self.agent.update(self.replay.sample(cfg.agent.batch_size, self.rng))
        compute_s += time.perf_counter() - t0
        t1 = time.perf_counter()
        self.reset(self.task, self.cell, self.rng, pose.z_m if success else None)
        motion_s = result.motion_s + time.perf_counter() - t1
        self.step_count += 1
        self.recent.append(success)
        record = StepRecord(self.step_count, self.step_count, "main", result.primitive.value,
                            decision.pixel, decision.rotation_bin, reward, success,
                            decision.explored, epsilon, decision.value, losses,
                            compute_s * 1e3, motion_s * 1e3,
                            sum(self.recent) / len(self.recent), result.fault)
        if self.run is not None:
            self.run.append_metrics(record.as_row())
            if self.step_count % cfg.checkpoint_every == 0 or self.step_count == cfg.steps:
                self.checkpoint()
        return record

    def checkpoint(self) -> None:
        if self.run is not None:
            self.run.save_checkpoint(self.step_count, {"agent": self.agent.state_dict()})

    def train(self, on_step: Callable[[StepRecord], None] | None = None) -> None:
        while self.step_count < self.config.steps:
            record = self.step()
            if on_step is not None:
                on_step(record)
