"""Which main-policy checkpoint stage 2 freezes (and `eval` and `calibrate-sigma` use).

A main policy's weights can lose in a few updates what they knew: its Q1 map goes flat
(docs/experiments.md, "A main policy that collapsed"). The supporting stage is rewarded by
V^M and handed over to by it, so it takes the newest checkpoint whose V^M on the main
stage's last successful picks holds up: a median at least half the best median among the
kept checkpoints. The picks are replayed from the main stage's journal, so the check costs
no robot time; a run without one (or without successful picks) keeps its newest checkpoint.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from app.storage.journal import JournalError, ReplayJournal
from app.storage.runs import RunDir, RunError, read_checkpoint, unreadable
from learning.agent import AgentConfig, ASRAgent
from learning.replay import ReplayMemory, decode_heightmap

RECENT_PICKS = 50
HOLD_FRACTION = 0.5


@dataclass(frozen=True)
class Handover:
    state: dict[str, Any]  # the chosen checkpoint
    medians: dict[int, float]  # checkpoint step -> median V^M on the recent successful picks
    warnings: tuple[str, ...]  # unreadable checkpoints, and an older one chosen


def recent_successes(run: RunDir, count: int = RECENT_PICKS) -> list[np.ndarray]:
    """The heightmaps of the main stage's last `count` successful picks (read only)."""
    path = run.replay_path("main")
    if not path.exists():
        return []
    memory = ReplayMemory()
    try:
        ReplayJournal(path, fsync=False).load_into(memory, repair=False)
    except JournalError:
        return []  # an inconsistent journal says nothing about the picks
    wins = [item.heightmap for item in memory.items() if item.reward > 0.5][-count:]
    return [decode_heightmap(blob, memory.pixels) for blob in wins]


def choose_main(run: RunDir, config: AgentConfig, seed: int, device="cpu") -> Handover:
    files = run.checkpoint_files("main")
    if not files:
        raise RunError(f"{run.path} has no main-policy checkpoint yet; train it first")
    wins = recent_successes(run)
    states: list[dict[str, Any]] = []
    warnings: list[str] = []
    for path in reversed(files):  # newest first
        try:
            state = read_checkpoint(path)
        except Exception as exc:  # any unreadable file: say which, try the previous one
            warnings.append(unreadable(path, exc))
            continue
        states.append(state)
        if not wins:
            return Handover(state, {}, tuple(warnings))  # nothing to check it on: the newest
    if not states:
        raise RunError("; ".join(warnings) + "; no usable checkpoint left")
    medians: dict[int, float] = {}
    for state in states:
        agent = ASRAgent(config, seed=seed, device=device)
        agent.load_state_dict(state["agent"])
        medians[int(state["step"])] = float(np.median([agent.value(h, 0) for h in wins]))
    best = max(medians.values())
    if not best > 0:  # none has learnt to value a pick yet: nothing has collapsed
        return Handover(states[0], medians, tuple(warnings))
    chosen = next(
        state
        for state in states  # the best one holds, so one does
        if medians[int(state["step"])] >= HOLD_FRACTION * best
    )
    step, newest = int(chosen["step"]), int(states[0]["step"])
    if step != newest:
        warnings.append(
            f"the main policy's checkpoint at step {newest} values its last {len(wins)} "
            f"successful picks at {medians[newest]:.2f} (median), against {medians[step]:.2f} "
            f"at step {step}: its weights collapsed; using the one at step {step}"
        )
    return Handover(chosen, medians, tuple(warnings))
