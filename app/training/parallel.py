"""VPG-Equi (Table V): the main and the supporting policy learnt from scratch, together, as
VPG does (Zeng et al. 2018), with the C4 networks of the other methods.

At each decision the policy whose best Q-value on the scene is the higher acts
(learning.selector.ValueSelector, no threshold; the choice explored as VPG explores it,
a coin flip at the run's epsilon): a supporting episode (its reward the
scene change: VPG's push reward) or the pick that ends the task episode, which is learnt
from too (the main policy is not frozen). Its budget is twice the sequential methods'
primitives, 2 x (steps + support_steps), counted over both policies; it is judged by its
last weights, as VPG's training reports them. The episode is app/training/episode.py's, as every
method's: this trainer differs from stage 2's only in its selector, budget and main pick.
"""

from __future__ import annotations

import numpy as np

from app.training.acting import Observation
from app.training.stage import OnStep
from app.training.supervisor import MainPolicyTrainer, SupportTrainer
from learning.selector import ValueSelector


def budget(steps: int, support_steps: int) -> int:
    """VPG-Equi's primitives, both policies together: twice the sequential methods'."""
    return 2 * (steps + support_steps)


class ParallelTrainer(SupportTrainer):
    """Both stages in one: the supporting stage's episodes, the main stage's picks."""

    def __init__(self, config, task, cell, main, support, run=None) -> None:
        if config.support_reward != "scene":
            raise ValueError("VPG-Equi's supporting policy learns from the scene change")
        super().__init__(config, task, cell, main, support, run)
        self.main = main  # the learning policy itself: no frozen view, no jaw-room check
        self.picker = MainPolicyTrainer(config, task, cell, main, run)
        self.picker.s.tracker = None  # VPG-Equi runs its budget, as VPG's training does
        self.s.tracker = None
        self.budget = budget(config.steps, config.support_steps)
        self.choice_rng = np.random.default_rng([config.seed, 7])  # the selector's coin
        # the coin is drawn before either policy's primitive, so both stages save it
        self.s.extra_state = self.picker.s.extra_state = self._coin_state

    def _coin_state(self) -> dict:
        return {"coin": self.choice_rng.bit_generator.state, "primitives": self.primitives}

    def end_report(self) -> str:
        return f"VPG-Equi spent its budget of {self.budget} primitives"

    def selector(self) -> ValueSelector:
        """VPG's selector, its choice explored as the main stage's epsilon over all of the
        run's primitives."""
        config = self.s.config
        return ValueSelector(
            config.support_episode_cap(self.s.task.max_support_episodes),
            explore=config.epsilon(self.primitives),
            rng=self.choice_rng,
        )

    @property
    def primitives(self) -> int:
        return self.picker.step_count + self.step_count

    @property
    def done(self) -> bool:
        return self.primitives >= self.budget

    def set_request_scene(self, request) -> None:
        super().set_request_scene(request)
        self.picker.set_request_scene(request)

    def prepare(self) -> list[str]:
        return []  # the main policy is this run's own, learning: no hand-over to choose

    def restore(self) -> list[str]:
        """Both stages, then the coin as the later of their saved states left it (a state
        that does not match the journals' counts leaves the seed's coin: the stages warn)."""
        warnings = self.picker.restore() + super().restore()
        run = self.s.run
        assert run is not None
        saved = [run.load_session_state(name) for name in (self.picker.s.name, self.s.name)]
        coins = [s for s in saved if s is not None and "coin" in s]
        latest = max(coins, key=lambda s: int(s["primitives"]), default=None)
        if latest is not None and int(latest["primitives"]) == self.primitives:
            self.choice_rng.bit_generator.state = latest["coin"]
        return warnings

    def checkpoint(self) -> None:
        self.picker.checkpoint()
        super().checkpoint()

    def close(self) -> None:
        self.picker.close()
        super().close()

    def settle(self) -> None:
        """Both policies learn while the arm moves: the selector compares their values only
        once neither has an update in flight (else it read weights being written, and a
        seeded run was not reproducible)."""
        self.picker.s.learner.wait()
        self.s.learner.wait()

    def main_pick(self, obs: Observation, v: float, support_episodes: int) -> bool:
        """The learning main policy's pick: a main-stage step (explored, stored, learnt
        from, the scene reset), on the scene the supporting episodes left."""
        return self.picker.step(self._on_step, obs).success

    def train(self, on_step: OnStep | None = None) -> None:
        while not self.done:
            self.episode(on_step)
        self.picker.s.learner.drain()
        self.s.learner.drain()
