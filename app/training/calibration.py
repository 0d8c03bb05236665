"""Choosing sigma from the trained main policy's value distribution (paper §IV-D)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from app.domains.resets import is_empty, place_held
from app.domains.success import pick_succeeded
from app.domains.tasks import TaskSpec
from app.training.acting import act, observe
from app.training.evidence import MIN_SEPARATION, SIGMA_RANGE
from learning.agent import ASRAgent
from learning.selector import RepeatGuard
from robot.interfaces import Cell

SIGMA_GRID = (0.5, 0.6, 0.7)  # Table III's choices


@dataclass(frozen=True)
class SigmaProposal:
    values: np.ndarray  # V^M(s) before each greedy pick
    successes: np.ndarray  # bool
    sigma: float  # threshold that best separates successes from failures (Youden's J)
    grid_sigma: float  # the nearest of Table III's values
    true_positive_rate: float  # of successes at or above sigma
    false_positive_rate: float  # of failures at or above sigma


class NotSeparating(ValueError):
    """V^M does not tell good picks from bad ones: a threshold on it would be noise."""


def propose_sigma(values: np.ndarray, successes: np.ndarray) -> SigmaProposal:
    values, successes = np.asarray(values, float), np.asarray(successes, bool)
    if successes.all() or not successes.any():
        raise ValueError("need both successful and failed picks to separate them")
    candidates = np.unique(values)
    best, best_j = candidates[0], -np.inf
    for t in candidates:
        tpr = (values[successes] >= t).mean()
        fpr = (values[~successes] >= t).mean()
        if tpr - fpr > best_j + 1e-12:
            best, best_j = t, tpr - fpr
    # place it midway to the next lower observed value: a margin on both sides
    lower = values[values < best]
    sigma = float((best + lower.max()) / 2) if lower.size else float(best)
    # Q1 is a regression onto 0/1 rewards, so V^M can leave [0, 1]; the selector's sigma may not
    sigma = min(max(sigma, SIGMA_RANGE[0]), SIGMA_RANGE[1])
    grid = min(SIGMA_GRID, key=lambda g: abs(g - sigma))
    tpr = float((values[successes] >= sigma).mean())
    fpr = float((values[~successes] >= sigma).mean())
    if best_j < MIN_SEPARATION:
        raise NotSeparating(
            f"the main policy's V^M does not separate successful from failed "
            f"picks (at best {max(best_j, 0):.0%} more of the successes than of "
            "the failures lie above any threshold): no sigma is proposed; "
            "train the main policy longer, then calibrate again"
        )
    return SigmaProposal(values, successes, sigma, grid, tpr, fpr)


def separation_at(values: np.ndarray, successes: np.ndarray, sigma: float) -> float:
    """Youden's J of the threshold `sigma`: the share of successes at or above it minus the
    share of failures."""
    values, successes = np.asarray(values, float), np.asarray(successes, bool)
    return float((values[successes] >= sigma).mean() - (values[~successes] >= sigma).mean())


# Youden's J the task's sigma may give up to the run's own best threshold before the run's
# is used: Table III's value stays unless this main policy's values sit clearly elsewhere
# (Drag-Pick's mains were calibrated to 0.05-0.58 by hand: docs/experiments.md)
SIGMA_SLACK = 0.1


@dataclass(frozen=True)
class SigmaChoice:
    sigma: float
    source: str  # "task" | "run"
    reason: str  # one line, for the operator and run.json
    task_separation: float | None  # J of the task's sigma on the picks
    proposal: SigmaProposal | None


def choose_sigma(task_sigma: float, values: np.ndarray, successes: np.ndarray) -> SigmaChoice:
    """The hand-over's sigma from stage 1's judged greedy picks (no robot time): the task's,
    unless its J falls more than SIGMA_SLACK short of the proposal's (propose_sigma)."""
    n = len(values)
    try:
        proposal = propose_sigma(values, successes)
    except ValueError as exc:
        return SigmaChoice(
            task_sigma, "task", f"sigma {task_sigma:.2f}, the task's ({n} picks: {exc})", None, None
        )
    task_j = separation_at(values, successes, task_sigma)
    run_j = separation_at(values, successes, proposal.sigma)
    measured = (
        f"on stage 1's last {n} greedy picks the task's {task_sigma:.2f} separates successes "
        f"from failures at J {task_j:.2f}, {proposal.sigma:.2f} at J {run_j:.2f}"
    )
    if task_j >= run_j - SIGMA_SLACK:
        return SigmaChoice(
            task_sigma, "task", f"sigma {task_sigma:.2f}, the task's: {measured}", task_j, proposal
        )
    return SigmaChoice(
        proposal.sigma,
        "run",
        f"sigma {proposal.sigma:.2f}, this run's: {measured}",
        task_j,
        proposal,
    )


def rollout_values(
    task: TaskSpec, cell: Cell, main: ASRAgent, episodes: int, seed: int = 0, on_episode=None
) -> tuple[np.ndarray, np.ndarray]:
    """V^M(s) and the outcome of one greedy pick on each of `episodes` fresh scenes, the main
    policy frozen as stage 2 will use it. A bin-clearing task's picks go on in each bin
    until it is empty or its primitive cap is spent (what is left late in a bin, the corner
    blocks, is what the selector must hand over), each pick avoiding spots already tried."""
    main = main.frozen()
    rng = np.random.default_rng(seed)
    values, successes = [], []
    while len(values) < episodes:
        cell.request_scene(f"sigma calibration {len(values) + 1}: set up a {task.name} scene")
        guard = RepeatGuard(cell.workspace.resolution_m) if task.clear_bin else None
        for _ in range(task.bin_primitive_cap if task.clear_bin else 1):
            if len(values) >= episodes:
                break
            obs = observe(cell)
            if task.clear_bin and is_empty(obs.scene):
                break
            values.append(main.value(obs.scene, 0))
            step = act(main, task.main, obs, cell, cell.main_arm, 0.0, guard=guard)
            successes.append(pick_succeeded(task.success, step.result, cell))
            if task.clear_bin and successes[-1]:
                cell.deliver_held()
            elif step.after.held_z_m is not None:
                place_held(task, cell, rng, step.after.held_z_m)
            if on_episode is not None:
                on_episode(len(values))
    return np.array(values), np.array(successes)


def plot_values(proposal: SigmaProposal, path: Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    v, ok = proposal.values, proposal.successes
    bins = np.linspace(min(v.min(), 0.0), max(v.max(), 1.0), 30)
    fig, ax = plt.subplots(figsize=(6, 3.5))
    ax.hist(v[ok], bins, alpha=0.6, label=f"successful picks ({ok.sum()})", color="tab:green")
    ax.hist(v[~ok], bins, alpha=0.6, label=f"failed picks ({(~ok).sum()})", color="tab:red")
    ax.axvline(proposal.sigma, color="k", lw=1.2, label=f"proposed sigma {proposal.sigma:.2f}")
    ax.axvline(
        proposal.grid_sigma,
        color="k",
        ls="--",
        lw=0.8,
        label=f"Table III grid {proposal.grid_sigma:.1f}",
    )
    ax.set(xlabel="V^M(s) = max Q1", ylabel="scenes", title=title)
    ax.legend(fontsize=8)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
