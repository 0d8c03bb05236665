"""An agent with its replay memory (and journal on disk) and its update schedule.

`updates_per_transition` gradient steps are owed per stored transition once `train_start`
are stored (on a robot, updates are cheap beside seconds of motion: more of them per
transition buys sample efficiency). With `background=True` the steps run on a worker thread
while the arm moves: `wait` collects the steps in flight before a decision (acting must not
read weights an update is writing) and `updating_during_motion` starts the owed ones around
the primitive, so its motion hides them. Batches are sampled on the control thread when the
steps start, and steps and decisions alternate in a fixed order, so a seeded run is as
reproducible as with inline updates; only action selection stays on the critical path.
"""

from __future__ import annotations

from collections.abc import Iterator
from concurrent.futures import Future, ThreadPoolExecutor
from contextlib import contextmanager

import numpy as np

from app.storage.journal import Counters, ReplayJournal
from learning.agent import ASRAgent
from learning.replay import Batch, ReplayMemory, Transition


class Learner:
    def __init__(
        self,
        agent: ASRAgent,
        replay: ReplayMemory,
        batch_size: int,
        train_start: int,
        rng: np.random.Generator,
        journal: ReplayJournal | None = None,
        background: bool = True,
        updates_per_transition: int = 1,
    ) -> None:
        self.agent = agent
        self.replay = replay
        self.batch_size = batch_size
        self.train_start = train_start
        self.rng = rng
        self.journal = journal
        self.updates_per_transition = updates_per_transition
        self.owed = 0
        self.last_losses: dict[str, float] = {}
        self._pool = ThreadPoolExecutor(1, thread_name_prefix="learner") if background else None
        self._in_flight: Future | None = None

    def store(self, transition: Transition, counters: Counters) -> int:
        """Keeps the transition (journal first, so a crash cannot lose a stored one) and owes
        one update for it; returns its index for a later reward change."""
        item = ReplayMemory.encode(transition)
        if self.journal is not None:
            self.journal.append(item, counters)
        index = self.replay.add_stored(item)
        if len(self.replay) >= self.train_start:
            self.owed += self.updates_per_transition
            if self._pool is None:
                self._run(self._batches())
        return index

    def set_reward(self, index: int, reward: float) -> None:
        if self.journal is not None:
            self.journal.set_reward(index, reward)
        self.replay.set_reward(index, reward)

    @contextmanager
    def updating_during_motion(self) -> Iterator[None]:
        """Around a primitive's motion: the owed updates start on the learner's thread (their
        batches sampled here, on the control thread) and run while the arm moves; the next
        `wait()`, before the next decision, collects them. Inline updates ran in `store`."""
        if self._pool is not None and self.owed:
            self._in_flight = self._pool.submit(self._run, self._batches())
        yield

    def wait(self) -> None:
        """Block until the updates in flight are done (re-raising what failed in them)."""
        if self._in_flight is not None:
            future, self._in_flight = self._in_flight, None
            future.result()

    def drain(self) -> None:
        """All owed updates done, on this thread: before a checkpoint or at the end."""
        self.wait()
        if self.owed:
            self._run(self._batches())

    def catch_up(self, updates: int) -> None:
        """After a resume: the updates the lost weights had made since the checkpoint."""
        self.owed += max(0, updates)
        self.drain()

    def close(self) -> None:
        self.wait()
        if self._pool is not None:
            self._pool.shutdown(wait=True)
        if self.journal is not None:
            self.journal.close()

    def _batches(self) -> list[Batch]:
        cfg = self.agent.config
        gamma = cfg.gamma if cfg.return_target else None
        batches = [self.replay.sample(self.batch_size, self.rng, gamma) for _ in range(self.owed)]
        self.owed = 0
        return batches

    def _run(self, batches: list[Batch]) -> None:
        for batch in batches:
            self.last_losses = self.agent.update(batch)
