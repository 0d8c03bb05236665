"""A training stage's state and what both trainers share: the counters, the RNG, the
learner with its journal, the evidence tracker, checkpoints and the session state (so a
killed session resumes at the same step with every transition), metrics rows and events,
and the stage's end report with its robot time. app/training/supervisor.py holds the two
trainers built on it.
"""

from __future__ import annotations

import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from app.domains.resets import RESETS
from app.domains.tasks import TaskSpec
from app.events import StepEvent
from app.storage.journal import Counters, ReplayJournal
from app.storage.plots import plot_writer
from app.storage.runs import RunConfig, RunDir, valid_sigma
from app.training.acting import Step
from app.training.episode import step_event
from app.training.evidence import Tracker, Verdict, as_record, stage1_picks
from app.training.learner import Learner
from learning.agent import ASRAgent
from learning.replay import ReplayMemory
from robot.interfaces import Cell

OnStep = Callable[[StepEvent], None]


class StopRequested(Exception):
    """Raised by an `on_step` hook: end the session after the primitive that just ran."""


@dataclass
class Stage:
    """Counters, persistence and resets shared by both trainers."""

    name: str
    config: RunConfig
    task: TaskSpec
    cell: Cell
    run: RunDir | None
    rng: np.random.Generator
    agent: ASRAgent
    total: int
    learner: Learner = field(init=False)
    step_count: int = 0
    episode: int = 0
    recent: deque = field(default_factory=deque)
    request_scene: Callable[[str], None] | None = None  # the session's operator prompt
    sigma: float | None = None  # the selector's live threshold (supporting stage), kept for resume
    tracker: Tracker | None = None  # the stage's evidence (app.training.evidence)
    ended: str | None = None  # why the stage ended before its cap (kept for resume)
    # stage 1: the steps at which a main that never beat chance began exploring again
    explored_again: list[int] = field(default_factory=list)
    unsupported: int = 0  # stage 2: task episodes in a row the supporting policy did not act in
    notices: list[str] = field(default_factory=list)  # for the operator, as they happen
    # more state a trainer saves with this stage's (VPG-Equi's coin, read back by that trainer)
    extra_state: Callable[[], dict] | None = None
    _saved_step: int | None = None  # the step of this session's last checkpoint

    def __post_init__(self) -> None:
        main = self.name == "main"
        cfg = self.config.agent if main else self.config.support_agent
        journal = None if self.run is None else ReplayJournal(self.run.replay_path(self.name))
        self.learner = Learner(
            self.agent,
            ReplayMemory(pixels=self.cell.workspace.pixels),
            cfg.batch_size,
            self.config.train_start,
            self.rng,
            journal,
            self.config.background_training,
            self.config.updates_per_step if main else self.config.support_updates_per_step,
        )

    def counters(self) -> Counters:
        return Counters(self.step_count, self.episode)

    def reset_scene(self, held_z_m: float | None) -> float:
        t0 = time.perf_counter()
        RESETS[self.task.reset](
            self.task, self.cell, self.rng, held_z_m, self.episode, request_scene=self.request_scene
        )
        return time.perf_counter() - t0

    def publish(self, event: StepEvent, on_step: OnStep | None) -> None:
        """metrics.csv and the session state, a checkpoint when due, then the hook."""
        if self.run is not None:
            self.run.append_metrics(event.as_row())
            due = (
                self.step_count % self.config.checkpoint_every == 0
                or self.step_count == self.total
                or self.ended is not None
            )
            if event.policy == self.name and due:
                self.checkpoint()
            self.run.save_session_state(self.name, self._session_state())
        if on_step is not None:
            on_step(event)

    def checkpoint(self) -> None:
        if self.run is not None and self._saved_step != self.step_count:
            self.learner.drain()
            self.run.save_checkpoint(self.step_count, {"agent": self.agent.state_dict()}, self.name)
            self._saved_step = self.step_count
            plot_writer().request(self.run.path, self.name)  # plots/<stage>.png follows the run

    def _session_state(self) -> dict:
        return {
            "step": self.step_count,
            "episode": self.episode,
            "rng": self.rng.bit_generator.state,
            "agent_rng": self.agent.rng.bit_generator.state,
            "recent": [int(r) for r in self.recent],
            "sigma": self.sigma,
            "evidence": None if self.tracker is None else self.tracker.state(),
            "ended": self.ended,
            "explored_again": self.explored_again,
            "unsupported": self.unsupported,
            **(self.extra_state() if self.extra_state is not None else {}),
        }

    def restore(self) -> list[str]:
        """Continue from the run directory: the latest good checkpoint, every journalled
        transition, the counters and RNG state; then the updates the checkpoint missed."""
        assert self.run is not None
        warnings: list[str] = []
        if self.run.checkpoint_files(self.name):
            state, bad = self.run.load_latest_checkpoint(self.name)
            warnings += bad
            self.agent.load_state_dict(state["agent"])
        assert self.learner.journal is not None
        loaded = self.learner.journal.load_into(self.learner.replay)
        if loaded.warning:
            warnings.append(loaded.warning)
        self.step_count, self.episode = loaded.counters.step, loaded.counters.episode
        saved = self.run.load_session_state(self.name)
        # a kill between the journal's record and the state's save leaves it one step behind:
        # continue from it (that step's RNG draws are drawn again, which loses nothing)
        behind = None if saved is None else self.step_count - int(saved.get("step", -1))
        if saved is not None and behind in (0, 1):
            self.rng.bit_generator.state = saved["rng"]
            self.agent.rng.bit_generator.state = saved["agent_rng"]
            self.recent.extend(bool(r) for r in saved["recent"])
            self.episode = max(self.episode, int(saved["episode"]))
            if self.tracker is not None:
                self.tracker = Tracker.from_state(
                    self.tracker.rule, self.tracker.what, saved.get("evidence")
                )
            self.ended = saved.get("ended")
            self.explored_again = [int(n) for n in saved.get("explored_again", [])]
            self.unsupported = int(saved.get("unsupported", 0))
            if behind == 1:
                warnings.append(self._one_step_behind(int(saved["step"])))
                self.run.save_session_state(self.name, self._session_state())
        elif loaded.transitions:
            warnings.append(
                f"the saved session state does not match step {self.step_count} "
                "of the replay journal; exploration continues from the seed's RNG"
            )
        live = None if saved is None else saved.get("sigma")
        if self.sigma is not None and isinstance(live, (int, float)) and valid_sigma(live):
            self.sigma = float(live)  # the operator's last change, even between checkpoints
        expected = (
            max(0, loaded.transitions - self.config.train_start + 1)
            * self.learner.updates_per_transition
        )
        self.learner.catch_up(expected - self.agent.updates)
        return warnings

    def _one_step_behind(self, saved_step: int) -> str:
        """The last step's outcome, where its metrics row was written, goes into the evidence
        and the rolling rate as the step itself would have put it (stage 1: one pick a step)."""
        assert self.run is not None
        what = "its outcome is not in the stage's evidence"
        if self.name == "main" and self.tracker is not None:
            picks = stage1_picks(self.run.metrics_path)
            if len(picks) == self.step_count:
                success, value, explored = picks[-1]
                if explored:
                    self.tracker.add_chance(success)
                else:
                    self.tracker.add(success, value)
                self.rolling(success)
                what = "its outcome was read back from metrics.csv"
        return (
            f"the saved session state is one step behind the replay journal (step {saved_step} "
            f"of {self.step_count}: a kill between the two writes); continued from it, {what}"
        )

    def rolling(self, success: bool) -> float:
        self.recent.append(success)
        while len(self.recent) > self.config.rolling_window:
            self.recent.popleft()
        return self.rolling_rate()

    def rolling_rate(self) -> float:
        """Success of the recent episodes' main picks."""
        return sum(self.recent) / max(len(self.recent), 1)

    def event(
        self,
        policy: str,
        step: Step,
        *,
        reward: float,
        success: bool,
        epsilon: float,
        main_value: float,
        losses: dict[str, float],
        compute_s: float,
        motion_s: float,
        rolling: float,
    ) -> StepEvent:
        return step_event(
            step,
            step_count=self.step_count,
            episode=self.episode,
            stage=self.name,
            policy=policy,
            main_value=main_value,
            sigma=self.live_sigma(),
            success=success,
            rolling=rolling,
            reward=reward,
            epsilon=epsilon,
            losses=losses,
            compute_s=compute_s,
            motion_s=motion_s,
        )

    def live_sigma(self) -> float:
        """The selector's threshold: the operator's live one in stage 2, the run's in stage 1."""
        return self.sigma if self.sigma is not None else self.config.selector_sigma(self.task.sigma)


class Trainer:
    s: Stage

    @property
    def step_count(self) -> int:
        return self.s.step_count

    @property
    def stage(self) -> str:
        return self.s.name

    @property
    def learner(self) -> Learner:
        return self.s.learner

    @property
    def replay(self) -> ReplayMemory:
        return self.s.learner.replay

    @property
    def cell(self) -> Cell:
        return self.s.cell

    @property
    def done(self) -> bool:
        return self.s.step_count >= self.s.total or self.s.ended is not None

    def verdict(self) -> Verdict:
        raise NotImplementedError

    def take_notices(self) -> list[str]:
        """What happened in the stage that the operator should see now (then forgotten)."""
        notices, self.s.notices = self.s.notices, []
        return notices

    def end_report(self) -> str:
        """Why the stage ended, in one line; kept in run.json with its evidence."""
        s, verdict = self.s, self.verdict()
        why = (
            f"ended on evidence at step {s.step_count}: {s.ended}"
            if s.ended is not None
            else f"reached its cap of {s.total} steps: {verdict.reason}"
        )
        if s.run is not None:
            from app.domains.robot_time import MotionModel, stage_seconds
            from app.storage.provenance import record_stage

            cell_file = s.config.backend_options.get("cell_file")
            model = MotionModel() if cell_file is None else MotionModel.from_cell_file(cell_file)
            hours = (
                stage_seconds(s.run.metrics_path, s.name, model, s.cell.workspace, s.task.reset)
                / 3600
            )
            why += f" (estimated robot time {hours:.2f} h)"
            record = as_record(verdict, s.step_count, why) | {"robot_hours": round(hours, 3)}
            if s.explored_again:
                record["explored_again_at"] = s.explored_again
            record_stage(s.run.path, s.name, record)
        return f"{'stage 1 (main)' if s.name == 'main' else 'stage 2 (support)'} {why}"

    def set_request_scene(self, request: Callable[[str], None]) -> None:
        self.s.request_scene = request

    def restore(self) -> list[str]:
        return self.s.restore()

    def checkpoint(self) -> None:
        self.s.checkpoint()

    def prepare(self) -> list[str]:
        """Before the stage runs (after any restore); what the operator should know."""
        return []

    def close(self) -> None:
        self.s.learner.close()
