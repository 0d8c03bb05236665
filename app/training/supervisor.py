"""The training loop: observe -> select -> act -> detect success -> store -> train -> reset.

Stage 1 trains the main picking policy bandit-style: every pick ends the episode with
reward 1 (success from the cell's signals) or 0. Stage 2 freezes it and trains the
supporting policy: while V^M(s) < sigma the supporting policy acts in episodes of a
pre-primitive and an action (the pre-primitive retried while it fails), rewarded with
V^M(s') - V^M(s) + beta * 1{success}; then the main policy picks and the scene is reset.

Every transition is journalled to the run directory as it is stored, with the counters, so
`resume` continues a killed session at the same step with every transition. The session
around this loop (states, commands, console, recording) is app/session/runner.py; it sees each
primitive through `on_step`, which may raise StopRequested to end the session between
primitives.
"""

from __future__ import annotations

import time
from collections import deque

import numpy as np

from app.domains.success import pick_succeeded
from app.domains.tasks import TaskSpec
from app.events import StepEvent
from app.storage.runs import RunConfig, RunDir, sigma_error, valid_sigma
from app.training.acting import (
    Observation,
    act,
    decide,
    execute,
    observe,
    pick_transition,
    transition,
)
from app.training.episode import EpisodeHooks, SupportStep, task_episode
from app.training.evidence import (
    Verdict,
    check_main_learnt,
    main_tracker,
    support_tracker,
)
from app.training.stage import OnStep, Stage, Trainer
from learning.agent import ASRAgent
from learning.rewards import scene_change_reward, value_reward
from learning.selector import ThresholdSelector
from robot.interfaces import Cell
from robot.types import Primitive


class MainPolicyTrainer(Trainer):
    """Stage 1: the main picking policy, one pick per episode."""

    def __init__(
        self,
        config: RunConfig,
        task: TaskSpec,
        cell: Cell,
        agent: ASRAgent,
        run: RunDir | None = None,
    ) -> None:
        rng = np.random.default_rng(np.random.SeedSequence(config.seed).spawn(2)[1])
        self.s = Stage("main", config, task, cell, run, rng, agent, config.steps)
        self.s.tracker = main_tracker()
        self.agent = agent

    def verdict(self) -> Verdict:
        assert self.s.tracker is not None
        return self.s.tracker.main_verdict()

    @property
    def recent(self) -> deque:
        return self.s.recent

    def step(self, on_step: OnStep | None = None, obs: Observation | None = None) -> StepEvent:
        """One pick: observe (unless `obs` is the camera's view now), decide, act on the
        cell (the learner's owed updates run during the motion), store the outcome, reset
        the scene, publish."""
        s, cfg = self.s, self.s.config
        explored_for = s.step_count - (s.explored_again or [0])[-1]  # since it last began
        epsilon = cfg.epsilon(explored_for)
        cell, arm, spec = s.cell, s.cell.main_arm, s.task.main
        obs = observe(cell) if obs is None else obs
        t0 = time.perf_counter()
        s.learner.wait()  # decide on weights no update is writing
        primitive, decision = decide(self.agent, spec, obs, cell, arm, epsilon)
        with s.learner.updating_during_motion():
            compute_s = time.perf_counter() - t0  # the hand-off to the learner included
            step = execute(primitive, decision, obs, cell, arm, spec, self.agent.config, compute_s)
        success = pick_succeeded(s.task.success, step.result, cell)
        t0 = time.perf_counter()
        s.step_count += 1
        s.episode += 1
        s.learner.store(pick_transition(step, float(success)), s.counters())
        compute_s += time.perf_counter() - t0
        if decision.explored and s.tracker is not None:  # says nothing of the policy,
            s.tracker.add_chance(success)  # but what chance achieves here
        elif s.tracker is not None:
            s.tracker.add(success, decision.value)
            verdict = s.tracker.main_verdict()
            if cfg.stop_on_evidence and verdict.learnt and verdict.stalled:
                s.ended = verdict.reason
            elif cfg.stop_on_evidence and verdict.lost and explored_for >= cfg.epsilon_decay_steps:
                self._explore_again(verdict)
        motion_s = step.result.motion_s + s.reset_scene(step.after.held_z_m)
        event = s.event(
            "main",
            step,
            reward=float(success),
            success=success,
            epsilon=epsilon,
            main_value=decision.value,
            losses=s.learner.last_losses,
            compute_s=compute_s,
            motion_s=motion_s,
            rolling=s.rolling(success),
        )
        s.publish(event, on_step)
        return event

    def _explore_again(self, verdict: Verdict) -> None:
        """Exploration decays by step count; a main whose greedy picks never beat its random
        ones by then (too few successes to learn from) gets the whole decay again."""
        s = self.s
        s.explored_again.append(s.step_count)
        s.notices.append(
            f"stage 1 explores again from step {s.step_count} (epsilon "
            f"{s.config.epsilon_start:.2f}): {verdict.reason}"
        )

    def relabel(self, step: int, episode: int, success: bool) -> str:
        """An operator corrected a pick's label: its reward in replay changes."""
        if not 1 <= step <= self.replay.added:
            raise IndexError(f"no pick at step {step} in this session")
        self.s.learner.set_reward(step - 1, float(success))  # one transition per step
        return f"pick of step {step} relabelled as {'success' if success else 'failure'}"

    def train(self, on_step: OnStep | None = None) -> None:
        while not self.done:
            self.step(on_step)
        self.s.learner.drain()


class SupportTrainer(Trainer, EpisodeHooks[bool]):
    """Stage 2: the supporting policy, with the main policy frozen (greedy)."""

    # Stage 2's cap and evidence count supporting steps, so a main policy that is confident
    # on every scene would keep the stage running forever; this many task episodes in a row
    # without a supporting step end it (the longest in the runs at hand: 12, Block-Push 40)
    unsupported_limit = 50

    def __init__(
        self,
        config: RunConfig,
        task: TaskSpec,
        cell: Cell,
        main: ASRAgent,
        support: ASRAgent,
        run: RunDir | None = None,
    ) -> None:
        rng = np.random.default_rng(np.random.SeedSequence(config.seed).spawn(3)[2])
        self.s = Stage(
            "support",
            config,
            task,
            cell,
            run,
            rng,
            support,
            config.support_steps,
            sigma=config.selector_sigma(task.sigma),
            tracker=support_tracker(),
        )
        self.main = main.frozen()
        self.support = support
        self._last: tuple[int, float] | None = None  # last supporting transition, its base reward
        self._bonus_of: dict[int, tuple[int, float]] = {}  # episode -> its bonus transition
        self._on_step: OnStep | None = None  # the episode's hook, for the engine's callbacks

    def exploring(self) -> bool:
        cfg = self.s.config
        return cfg.support_epsilon(self.s.step_count) > cfg.support_epsilon_end + 1e-9

    def verdict(self) -> Verdict:
        assert self.s.tracker is not None
        return self.s.tracker.support_verdict(self.exploring())

    def _judge(self, success: bool) -> None:
        """An episode the supporting policy acted in: the evidence, the best weights so
        far kept (the newest within min_gain of the best rate; `eval` and `run` use them),
        and the stage's end once it stopped rising."""
        s = self.s
        assert s.tracker is not None
        s.tracker.add(success)
        verdict = self.verdict()
        if s.tracker.keep and s.run is not None:
            s.learner.drain()
            s.run.save_best(
                s.name, s.step_count, {"agent": self.support.state_dict()}, verdict.reason
            )
        if s.config.stop_on_evidence and verdict.learnt and verdict.stalled:
            s.ended = verdict.reason

    def _idle(self, v: float) -> None:
        """A task episode the main policy was confident in from the start: count it, and end
        the stage when the supporting policy has had nothing to act on for too long."""
        s = self.s
        s.unsupported += 1
        if s.unsupported >= self.unsupported_limit and s.ended is None:
            s.ended = (
                f"the main policy was confident (V^M >= sigma {s.live_sigma():.2f}, last "
                f"{v:.2f}) in each of the last {s.unsupported} task episodes: nothing left "
                "for the supporting policy to act on"
            )
            s.checkpoint()  # a main pick ends it: its event is not a checkpointing step

    def set_sigma(self, sigma: float) -> None:
        """The operator's change (console slider): it holds from the selector's next decision
        on and is saved with the session state, so a resumed run keeps it."""
        if not valid_sigma(sigma):
            raise ValueError(sigma_error(sigma))
        self.s.sigma = float(sigma)
        if self.s.run is not None:
            self.s.run.save_session_state(self.s.name, self.s._session_state())

    def _reward(
        self, before: Observation, after: Observation, v_before: float, v_after: float, bonus: bool
    ) -> float:
        if self.s.config.support_reward == "scene":
            return scene_change_reward(
                before.scene, after.scene, self.s.cell.workspace.resolution_m
            )
        return value_reward(v_before, v_after, bonus, self.s.task.beta)

    # the episode engine's hooks (app.training.episode): exploring, every primitive stored and
    # learnt from, the stage's budget; the frozen main policy picks greedily

    def selector(self) -> ThresholdSelector:
        assert self.s.sigma is not None  # the operator's live threshold
        cap = self.s.config.support_episode_cap(self.s.task.max_support_episodes)
        return ThresholdSelector(self.s.sigma, cap)

    def epsilon(self) -> float:
        return self.s.config.support_epsilon(self.s.step_count)

    def budget_left(self) -> bool:
        return not self.done

    def cut_short(self, obs: Observation) -> None:
        self.s.reset_scene(obs.held_z_m)  # the stage ends here: leave the scene clean
        return None

    def main_pick(self, obs: Observation, v: float, support_episodes: int) -> bool:
        """The frozen main policy's pick: the bonus of the supporting episode before it, the
        evidence, the scene reset, and an event and a metrics row (not a supporting step)."""
        s, cfg, task = self.s, self.s.config, self.s.task
        step = act(self.main, task.main, obs, s.cell, s.cell.main_arm, 0.0)
        success = pick_succeeded(task.success, step.result, s.cell)
        if self._last is not None and task.bonus == "main-pick" and cfg.support_reward == "value":
            if success:
                index, base = self._last
                s.learner.set_reward(index, base + (task.beta or 0.0))
            self._bonus_of[s.episode] = self._last  # an operator may still relabel the pick
            self._bonus_of.pop(s.episode - 20, None)  # recent episodes only
        rolling = s.rolling(success)
        if support_episodes:
            self._judge(success)
            s.unsupported = 0
        else:
            self._idle(v)
        motion_s = step.result.motion_s + s.reset_scene(step.after.held_z_m)
        s.publish(
            s.event(
                "main",
                step,
                reward=float(success),
                success=success,
                epsilon=0.0,
                main_value=v,
                losses={},
                compute_s=step.compute_s,
                motion_s=motion_s,
                rolling=rolling,
            ),
            self._on_step,
        )
        return success

    def episode(self, on_step: OnStep | None = None) -> None:
        """Supporting episodes while the main policy is not confident, then its pick."""
        self.s.episode += 1
        self._last = None
        self._on_step = on_step
        task_episode(
            self,
            self.s.cell,
            self.main,
            self.support,
            self.s.task.support,
            self.s.config.max_pre_attempts,
        )

    def on_support(self, ss: SupportStep) -> None:
        """One supporting primitive: its reward, the transition, the event."""
        s, task, step = self.s, self.s.task, ss.step
        bonus = (
            task.bonus == "support-pick"
            and step.primitive is Primitive.PICK
            and step.result.object_detected
        ) or (
            task.bonus == "support-contact"
            and step.primitive is Primitive.PRE_DRAG
            and step.after.flag == 1
        )
        reward = self._reward(step.before, step.after, ss.v_before, ss.v_after, bonus)
        epsilon = s.config.support_epsilon(s.step_count)  # what the primitive explored at
        t0 = time.perf_counter()
        s.step_count += 1
        # a missed pre-primitive is a transition's end: bootstrapped from its own retry (the
        # same scene) it would be worth 0.9 of the best spot, wherever it missed, and the
        # supporting map could not tell a spot that seals from one that never does
        done = ss.ends_episode or step.missed
        index = s.learner.store(transition(step, reward, done), s.counters())
        # the last transition of the episode gets the main pick's bonus when it lands
        self._last = (index, reward) if ss.ends_episode else None
        s.publish(
            s.event(
                "support",
                step,
                reward=reward,
                success=bonus,
                epsilon=epsilon,
                main_value=ss.v_before,
                losses=s.learner.last_losses,
                compute_s=step.compute_s + time.perf_counter() - t0,
                motion_s=step.result.motion_s,
                rolling=s.rolling_rate(),
            ),
            self._on_step,
        )

    def relabel(self, step: int, episode: int, success: bool) -> str:
        """A main pick's label, as its bonus on the supporting episode before it."""
        if episode not in self._bonus_of:
            raise IndexError(
                f"the main pick of episode {episode} gave no supporting transition a bonus"
            )
        index, base = self._bonus_of[episode]
        self.s.learner.set_reward(index, base + (self.s.task.beta or 0.0) * success)
        return (
            f"episode {episode}: main pick relabelled as "
            f"{'success' if success else 'failure'} (supporting transition {index})"
        )

    def prepare(self) -> list[str]:
        """The gate (a run's config asks for it): a main policy that has not learnt, by
        stage 1's own evidence, is not trained on. Then, in a run that trained its main
        policy too, freeze the checkpoint app.training.handover chooses (the newest whose V^M holds
        up), not whatever weights stage 1 ended with; a `--main-from` run's main policy was
        chosen so when it was loaded."""
        s, run, cfg = self.s, self.s.run, self.s.config
        if run is not None and cfg.gate and s.step_count == 0:
            check_main_learnt(run.main_policy_run(cfg))
        said = []
        if run is not None and cfg.sigma_from_evidence and cfg.sigma is None and s.step_count == 0:
            said.append(self._choose_sigma(run))
        if run is None or not run.checkpoint_files("main"):
            return said
        from app.training.handover import choose_main

        handover = choose_main(run, self.main.config, cfg.seed, self.main.device)
        self.main.load_state_dict(handover.state["agent"])
        return said + list(handover.warnings)

    def _choose_sigma(self, run: RunDir) -> str:
        """Stage 2's sigma from stage 1's judged picks (app.training.calibration.choose_sigma), kept
        in the session state (a resume, `eval` and `run` use it) and in run.json's handover."""
        from app.storage.provenance import record_handover
        from app.training.calibration import choose_sigma
        from app.training.evidence import judged_picks

        s = self.s
        choice = choose_sigma(
            s.task.sigma, *judged_picks(run.main_policy_run(s.config).metrics_path)
        )
        s.sigma = choice.sigma
        run.save_session_state(s.name, s._session_state())
        record_handover(
            run.path,
            {
                "sigma": choice.sigma,
                "source": choice.source,
                "task_separation": choice.task_separation,
                "reason": choice.reason,
            },
        )
        return choice.reason

    def train(self, on_step: OnStep | None = None) -> None:
        while not self.done:
            self.episode(on_step)
        self.s.learner.drain()
