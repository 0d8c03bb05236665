"""When a stage has learnt enough: its stopping rule and the gate between the stages, from
the stage's own outcomes (no extra robot time).

Stage 1 judges the main policy on its greedy picks (an explored pick says nothing of the
policy): it has learnt when its picks beat chance (the success of its own random, explored
picks) and V^M separates the successful picks from the failed ones (an AUC, the chance that
a success was valued above a failure), and it may stop once its windowed success has also
stopped rising. A main that has stopped rising without beating chance never got off the
ground (`lost`): at its exploration's floor it explores again. Stage 2 judges the joint
success of the episodes in which the supporting policy acted, and stops once that has
stopped rising with its exploration at the floor (or at once when nearly every such episode
succeeds). "Stopped rising" is early stopping's patience: no new best of the windowed rate
(by `min_gain`) for `patience` evaluations. Nothing here depends on the task or the seed;
`--steps` and `--support-steps` stay caps. The numbers behind the defaults are in
docs/experiments.md ("Training that ends on evidence").
"""

from __future__ import annotations

import csv
import math
from collections import deque
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from app.storage.runs import RunDir, RunError

# The selector's sigma lies in this range (RunConfig.sigma in (0, 1)), and a threshold there
# that separates by less than MIN_SEPARATION (Youden's J) says next to nothing about a pick:
# Drawer-Pick 42's V^M ranked its picks at AUC 0.91, all of them between 0.03 and 0.045.
SIGMA_RANGE = (0.05, 0.95)
MIN_SEPARATION = 0.2


@dataclass(frozen=True)
class Rule:
    window: int  # outcomes in one success estimate
    every: int  # outcomes between two evaluations
    patience: int  # evaluations without a new best: stopped rising
    min_gain: float = 0.02  # a new best beats the old one by more than this
    # V^M separates: a success valued above a failure this often (0.8 handed Block-Push's
    # pushes a V^M too weak to learn from: docs/experiments.md)
    min_auc: float = 0.9
    min_each: int = 5  # successes and failures needed to measure the separation
    all_succeed: float = 0.95  # with fewer failures than min_each: learnt at this success
    # beats chance: the window's success has its Wilson lower bound at this z above the
    # random picks' rate (Drawer-Pick 41's 5 in 100 against chance's 0.036 did not, but
    # separated at AUC 0.92 and went to stage 2)
    chance_z: float = 1.96
    min_separation: float = MIN_SEPARATION  # J of the best sigma inside SIGMA_RANGE


MAIN_RULE = Rule(window=100, every=25, patience=4)  # judged on greedy picks
SUPPORT_RULE = Rule(window=40, every=10, patience=6)  # on episodes the support acted in


def wilson(successes: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """The Wilson score interval of `successes` in `n` (NaN without any)."""
    if n == 0:
        return (float("nan"), float("nan"))
    p, z2 = successes / n, z * z
    centre = (p + z2 / (2 * n)) / (1 + z2 / n)
    half = z * math.sqrt(p * (1 - p) / n + z2 / (4 * n * n)) / (1 + z2 / n)
    return max(0.0, centre - half), min(1.0, centre + half)


def auc(values: np.ndarray, successes: np.ndarray) -> float | None:
    """P(V of a success > V of a failure), ties counted half; None without both kinds."""
    values, successes = np.asarray(values, float), np.asarray(successes, bool)
    good, bad = values[successes], values[~successes]
    if good.size == 0 or bad.size == 0:
        return None
    greater = (good[:, None] > bad[None, :]).mean()
    ties = (good[:, None] == bad[None, :]).mean()
    return float(greater + 0.5 * ties)


@dataclass(frozen=True)
class Verdict:
    """Where a stage stands: `learnt` by the separation (stage 1) or by a rate that rose
    (stage 2), `stalled` once the rate stopped rising; `reason` says it in one line."""

    outcomes: int  # judged so far (greedy picks, or supported episodes)
    rate: float | None  # success over the last window
    best_rate: float | None
    best_at: int  # outcomes when the best was reached
    auc: float | None
    learnt: bool
    stalled: bool
    reason: str
    chance: float | None = None  # stage 1: the success of its random picks
    lost: bool = False  # stage 1: stopped rising without beating chance


@dataclass
class Tracker:
    """Feeds on one outcome at a time (success, and V^M before it for stage 1); `verdict()`
    is cheap and `state()` / `from_state()` carry it through a resume."""

    rule: Rule
    what: str = "greedy picks"  # how the reason names the outcomes
    recent: deque = field(default_factory=deque)  # (success, value) of the last window
    count: int = 0
    best: float | None = None
    best_at: int = 0
    # the last evaluation came within min_gain of the best: stage 2 keeps these weights
    # (the newest of those as good, within the noise, as the best)
    keep: bool = False
    last: float | None = None  # the rate at the last evaluation
    chance_hits: int = 0  # stage 1's explored (random) picks: successes, and how many
    chance_tries: int = 0

    def add(self, success: bool, value: float = float("nan")) -> None:
        self.recent.append((bool(success), float(value)))
        while len(self.recent) > self.rule.window:
            self.recent.popleft()
        self.count += 1
        self.keep = False
        if self.count >= self.rule.window and self.count % self.rule.every == 0:
            rate = self.rate()
            assert rate is not None
            if self.best is None or rate > self.best + self.rule.min_gain:
                self.best, self.best_at = rate, self.count
            self.keep = rate >= self.best - self.rule.min_gain
            self.last = rate

    def add_chance(self, success: bool) -> None:
        """An explored pick: what a random pick achieves on these scenes."""
        self.chance_hits += bool(success)
        self.chance_tries += 1

    def chance(self) -> float | None:
        return self.chance_hits / self.chance_tries if self.chance_tries else None

    def beats_chance(self) -> bool:
        """The window's success is above the random picks' beyond its own noise."""
        if len(self.recent) < self.rule.window:
            return False
        hits = sum(s for s, _ in self.recent)
        low, _ = wilson(hits, len(self.recent), self.rule.chance_z)
        return low > (self.chance() or 0.0)

    def rate(self) -> float | None:
        if len(self.recent) < self.rule.window:
            return None
        return sum(s for s, _ in self.recent) / len(self.recent)

    def stalled(self) -> bool:
        return self.best is not None and (
            self.count - self.best_at >= self.rule.patience * self.rule.every
        )

    def separation(self) -> float | None:
        successes = np.array([s for s, _ in self.recent], bool)
        values = np.array([v for _, v in self.recent], float)
        if min(successes.sum(), (~successes).sum()) < self.rule.min_each:
            return None
        return auc(values, successes)

    def threshold_separation(self) -> float:
        """Youden's J of the best threshold the selector could use (inside SIGMA_RANGE) on
        the window: the share of successes at or above it minus the share of failures."""
        successes = np.array([s for s, _ in self.recent], bool)
        values = np.array([v for _, v in self.recent], float)
        if successes.all() or not successes.any():
            return 0.0
        good, bad = np.sort(values[successes]), np.sort(values[~successes])
        thresholds = np.unique(np.clip(values, *SIGMA_RANGE))
        # the shares at or above each threshold by bisection (this runs at every greedy pick)
        tpr = 1.0 - np.searchsorted(good, thresholds, "left") / good.size
        fpr = 1.0 - np.searchsorted(bad, thresholds, "left") / bad.size
        return float(np.max(tpr - fpr))

    def main_verdict(self) -> Verdict:
        """Stage 1: learnt when V^M separates (or nearly every pick succeeds)."""
        rate, sep, rule, chance = self.rate(), self.separation(), self.rule, self.chance()
        beats = self.beats_chance()
        if rate is None:
            learnt = False
            why = f"{self.count} {self.what}, fewer than the {rule.window} to judge on"
        elif not beats:
            learnt = False
            versus = "chance" if chance is None else f"its random picks' {chance:.2f}"
            why = f"success {rate:.2f} over the last {rule.window} {self.what}, "
            why += f"no better than {versus}"
        elif sep is None:
            learnt = rate >= rule.all_succeed
            why = f"success {rate:.2f} over the last {rule.window} {self.what}, " + (
                "too few failures to separate" if learnt else "too few successes to separate"
            )
        else:
            j = self.threshold_separation()
            learnt = sep >= rule.min_auc and j >= rule.min_separation
            why = (
                f"success {rate:.2f} over the last {rule.window} {self.what}, V^M separates "
                f"successes from failures at AUC {sep:.2f} (needs {rule.min_auc:.2f})"
            )
            if sep >= rule.min_auc and not learnt:
                why += (
                    f" but no sigma from {SIGMA_RANGE[0]:.2f} up does (J {j:.2f}, needs "
                    f"{rule.min_separation:.2f})"
                )
        verdict = self._verdict(learnt, why, sep)
        lost = rate is not None and verdict.stalled and not beats
        return replace(verdict, chance=chance, lost=lost)

    def support_verdict(self, exploring: bool) -> Verdict:
        """Stage 2: stopped rising, or as good as it gets (`all_succeed`), with its
        exploration at the floor (`exploring` False)."""
        rate = self.rate()
        if rate is None:
            why = f"{self.count} {self.what}, fewer than the {self.rule.window} to judge on"
        else:
            why = f"joint success {rate:.2f} over the last {self.rule.window} {self.what}"
        # judged where the rate is evaluated, so the weights kept there are the ones it ends on
        top = self.last is not None and self.last >= self.rule.all_succeed
        return self._verdict(rate is not None and not exploring, why, None, top)

    def _verdict(self, learnt: bool, why: str, sep: float | None, top: bool = False) -> Verdict:
        stalled = self.stalled() or top
        if self.best is not None:
            why += f"; best {self.best:.2f} at {self.best_at}" + (
                ", nothing left to gain"
                if top
                else (", no longer rising" if stalled else ", still rising")
            )
        return Verdict(self.count, self.rate(), self.best, self.best_at, sep, learnt, stalled, why)

    def state(self) -> dict[str, Any]:
        return {
            "recent": [list(r) for r in self.recent],
            "count": self.count,
            "best": self.best,
            "best_at": self.best_at,
            "last": self.last,
            "chance": [self.chance_hits, self.chance_tries],
        }

    @classmethod
    def from_state(cls, rule: Rule, what: str, state: dict[str, Any] | None) -> Tracker:
        tracker = cls(rule, what)
        if state:
            tracker.recent.extend((bool(s), float(v)) for s, v in state["recent"])
            tracker.count = int(state["count"])
            tracker.best = None if state["best"] is None else float(state["best"])
            tracker.best_at = int(state["best_at"])
            tracker.last = state.get("last")
            tracker.chance_hits, tracker.chance_tries = state.get("chance", (0, 0))
        return tracker


def main_tracker() -> Tracker:
    return Tracker(MAIN_RULE, "greedy picks")


def support_tracker() -> Tracker:
    return Tracker(SUPPORT_RULE, "supported episodes")


def stage1_picks(metrics_path: Path) -> list[tuple[bool, float, bool]]:
    """Stage 1's picks in a run's metrics.csv, in order: (success, V^M before it, explored)."""
    picks = []
    try:
        with Path(metrics_path).open(newline="") as f:
            for row in csv.DictReader(f):
                if row.get("stage") != "main" or row.get("policy") != "main":
                    continue
                picks.append(
                    (
                        row.get("success") in ("1", "True"),
                        float(row.get("value") or "nan"),
                        row.get("explored") in ("1", "True"),
                    )
                )
    except FileNotFoundError:
        pass
    return picks


def greedy_picks(metrics_path: Path) -> list[tuple[bool, float]]:
    """Stage 1's greedy picks in a run's metrics.csv, in order: (success, V^M before it)."""
    return [(s, v) for s, v, explored in stage1_picks(metrics_path) if not explored]


def main_evidence(metrics_path: Path) -> Verdict:
    """A run's main policy judged again from its metrics.csv (the stage-1 picks as they
    happened): what the gate, the hand-over's sigma and a `--main-from` stage 2 use."""
    tracker = main_tracker()
    for success, value, explored in stage1_picks(metrics_path):
        if explored:
            tracker.add_chance(success)
        else:
            tracker.add(success, value)
    return tracker.main_verdict()


def judged_picks(metrics_path: Path) -> tuple[np.ndarray, np.ndarray]:
    """V^M and the outcomes of the greedy picks stage 1 was last judged on (its window)."""
    picks = greedy_picks(metrics_path)[-MAIN_RULE.window :]
    return np.array([v for _, v in picks], float), np.array([s for s, _ in picks], bool)


def as_record(verdict: Verdict, step: int, why: str) -> dict[str, Any]:
    """What run.json keeps of a stage's end: the step, why, and the evidence."""
    return {"step": step, "ended": why} | asdict(verdict)


class MainNotLearnt(RunError):
    """The gate: stage 2 does not start on this main policy; the message says why and what
    to do, in one line."""


def check_main_learnt(main_run: RunDir) -> Verdict:
    """Stage 1's evidence, judged again from the main run's metrics.csv (no robot time)."""
    verdict = main_evidence(main_run.metrics_path)
    if not verdict.learnt:
        raise MainNotLearnt(
            f"the main policy in {main_run.path} has not learnt ({verdict.reason}); stage 2 "
            f"would train on it: continue its stage 1 with a larger cap (symrl-robot train "
            f"{main_run.config().task} --run-dir {main_run.path} --resume --steps N) or "
            "train another --seed"
        )
    return verdict
