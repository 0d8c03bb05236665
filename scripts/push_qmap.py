"""Where a trained Block-Push supporting policy's greedy Pre-Push goes, and how flat its map is.

Fresh scenes with the block out of the main arm's reach (Block-Push's cell), the run's
supporting policy at one checkpoint, one greedy Pre-Push decision per scene. Per checkpoint:
how often the chosen pixel lies within `--near-px` of the block's centre or in the 8 px band
along the map's edge, its median distance from the block, and the Pre-Push Q-map's spread
(its max over the median) with its best value near the block and in the edge band. A map
that has learnt where a push pays is high beside the block; a flat one leaves the choice to
the network's bias. Then the Push: with the closed fingers drawn in 7 cm beyond the block's
centre on the side away from the bin's centre (where a push into reach starts), how often
the greedy Push's line passes within `--through-px` of the block's centre and ends nearer
the bin's centre than the block (beside the odds of an endpoint drawn at random), and that
map's spread. Last, what a bootstrapped Pre-Push learns from: the Push's best value from
there beside its best value from fingers at a random place, and whether the two Pushes end
at the same pixel. Ground-truth block poses from the simulator: a diagnostic only.

    python scripts/push_qmap.py RUN [--steps 500,600] [--scenes 20]

Prints one JSON object: one entry per checkpoint (the newest without --steps).
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from app.domains.backends import make_cell  # noqa: E402
from app.domains.tasks import get_task  # noqa: E402
from app.storage.runs import RunDir, RunError, read_checkpoint  # noqa: E402
from app.training.acting import observe  # noqa: E402
from learning.agent import ASRAgent  # noqa: E402
from robot.fingers import draw_fingers  # noqa: E402
from robot.types import Pose  # noqa: E402
from robot.workspace import Workspace  # noqa: E402

TASK = get_task("block-push")
EDGE_PX = 8  # the band the wall of NetConfig.border_px borders
FINGERS_OUT_M = 0.07  # past the block's half length (5 cm) and the pads
EDGE_M = 0.015  # the drawn fingers stay this far inside the heightmap


def checkpoints(run: RunDir, steps: list[int] | None) -> list[dict]:
    """The supporting policy's checkpoints of `steps` among those the run kept (the newest
    readable one without steps); each kept file is read once."""
    if steps is None:
        state, _ = run.load_latest_checkpoint("support")
        return [state]
    kept = {}
    for path in run.checkpoint_files("support"):
        state = read_checkpoint(path)
        kept[state["step"]] = state
    missing = [step for step in steps if step not in kept]
    if missing:
        have = ", ".join(str(step) for step in sorted(kept)) or "none"
        raise RunError(
            f"{run.path} kept no supporting checkpoint of step {missing[0]} (kept: {have})"
        )
    return [kept[step] for step in steps]


@dataclass(frozen=True)
class PushReading:
    """One scene's greedy Push from fingers beyond the block (`greedy_push`)."""

    through: bool  # its line runs through the block towards the bin's centre
    chance: float  # the share of all endpoints whose line would
    spread: float  # its map's max over median
    value: float  # its best value: what a bootstrapped Pre-Push there is trained towards
    value_elsewhere: float  # the best value from fingers at a random place instead
    end_px_from_centre: float
    same_end_elsewhere: bool  # the Push from the random place ends at the same pixel


def through_inwards(
    start: np.ndarray, ends: np.ndarray, block: np.ndarray, centre: np.ndarray, through_px: float
) -> np.ndarray:
    """For each end [N, 2] (pixels): whether the segment start -> end passes within
    `through_px` of the block's centre and ends nearer the bin's centre than the block."""
    d = ends - start
    dd = np.maximum((d * d).sum(axis=1), 1e-9)
    t = np.clip(((block - start) * d).sum(axis=1) / dd, 0.0, 1.0)
    closest = start + t[:, None] * d
    passes = np.linalg.norm(closest - block, axis=1) <= through_px
    inward = np.linalg.norm(ends - centre, axis=1) < np.linalg.norm(block - centre)
    return passes & inward


def greedy_push(
    agent: ASRAgent, ws: Workspace, heightmap: np.ndarray, block_xy, through_px, anywhere
):
    """The greedy Push from fingers drawn in beyond the block, away from the bin's centre,
    beside the one from fingers at `anywhere` (a point of [-1, 1]^2 scaled to the bin)."""
    centre = np.array([ws.center_x_m, ws.center_y_m])
    out = np.asarray(block_xy) - centre
    fingers_xy = np.asarray(block_xy) + FINGERS_OUT_M * out / np.linalg.norm(out)
    half = ws.size_m / 2 - EDGE_M  # inside the bin: a block near its wall has them closer
    fingers_xy = np.clip(fingers_xy, centre - half, centre + half)
    drawn = draw_fingers(heightmap, ws, Pose(*fingers_xy, 0.01), 0.0)
    decision = agent.act(drawn, 1, 0.0)
    start = np.array(ws.world_to_pixel(*fingers_xy), float)
    block = np.array(ws.world_to_pixel(*block_xy), float)
    end = np.array(decision.pixel, float)
    centre_px = np.array(ws.world_to_pixel(*centre), float)
    (through,) = through_inwards(start, end[None], block, centre_px, through_px)
    every = np.stack(np.mgrid[0 : ws.pixels, 0 : ws.pixels], axis=-1).reshape(-1, 2)
    chance = through_inwards(start, every.astype(float), block, centre_px, through_px).mean()
    q = decision.q1_map
    anywhere = centre + half * np.asarray(anywhere)
    elsewhere = agent.act(draw_fingers(heightmap, ws, Pose(*anywhere, 0.01), 0.0), 1, 0.0)
    return PushReading(
        through=bool(through),
        chance=float(chance),
        spread=float(q.max() - np.median(q)),
        value=decision.value,
        value_elsewhere=elsewhere.value,
        end_px_from_centre=float(np.linalg.norm(end - centre_px)),
        same_end_elsewhere=elsewhere.pixel == decision.pixel,
    )


def greedy_choices(
    agent: ASRAgent, scenes: int, near_px: float, through_px: float, seed: int
) -> dict:
    ws = Workspace()
    cell = make_cell("sim", ws, TASK, seed, {"placement": "unreachable"})
    rows, cols = np.mgrid[0 : ws.pixels, 0 : ws.pixels]
    edge = np.minimum.reduce([rows, cols, ws.pixels - 1 - rows, ws.pixels - 1 - cols]) < EDGE_PX
    near = at_edge = 0
    dist, spread, q_near, q_edge, pushes = [], [], [], [], []
    rng = np.random.default_rng(seed)
    try:
        for _ in range(scenes):
            cell.request_scene("push q-map")
            ((pos, _),) = cell.object_poses()
            heightmap = observe(cell).heightmap
            decision = agent.act(heightmap, 0, 0.0)
            br, bc = ws.world_to_pixel(pos[0], pos[1])
            from_block = np.hypot(rows - br, cols - bc)
            q = decision.q1_map
            dist.append(float(from_block[decision.pixel]))
            near += dist[-1] <= near_px
            at_edge += bool(edge[decision.pixel])
            spread.append(float(q.max() - np.median(q)))
            q_near.append(float(q[from_block <= near_px].max()))
            q_edge.append(float(q[edge].max()))
            pushes.append(
                greedy_push(agent, ws, heightmap, pos[:2], through_px, rng.uniform(-1, 1, 2))
            )
    finally:
        cell.close()

    def median(xs: list[float]) -> float:
        return round(float(np.median(xs)), 4)

    return {
        "scenes": scenes,
        "near_block": near,
        "at_edge": at_edge,
        "median_px_from_block": median(dist),
        "q_spread": median(spread),
        "q_best_near_block": median(q_near),
        "q_best_at_edge": median(q_edge),
        "push_through_block_inwards": sum(p.through for p in pushes),
        "push_through_by_chance": median([p.chance for p in pushes]),  # a random endpoint's
        "push_q_spread": median([p.spread for p in pushes]),
        # the Push's best value with the fingers beyond the block, and at a random place
        "push_value_beyond_block": median([p.value for p in pushes]),
        "push_value_elsewhere": median([p.value_elsewhere for p in pushes]),
        "push_value_beyond_exceeds_elsewhere": sum(p.value > p.value_elsewhere for p in pushes),
        # where that Push ends: its median distance from the bin's centre, and how often the
        # fingers at the random place gave the same endpoint
        "push_end_median_px_from_centre": median([p.end_px_from_centre for p in pushes]),
        "push_same_end_from_elsewhere": sum(p.same_end_elsewhere for p in pushes),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("run", type=Path, help="a Block-Push run with supporting checkpoints")
    ap.add_argument("--steps", default=None, help="checkpoint steps, comma-separated")
    ap.add_argument("--scenes", type=int, default=20)
    ap.add_argument("--near-px", type=float, default=15.0, help="'near the block' (px)")
    ap.add_argument("--through-px", type=float, default=6.0, help="a line 'through' it (px)")
    ap.add_argument("--seed", type=int, default=7)
    args = ap.parse_args()
    torch.set_num_threads(1)
    steps = None if args.steps is None else [int(s) for s in args.steps.split(",")]
    try:
        run = RunDir.open(args.run)
        config = run.config()
        if config.task != TASK.name:
            raise RunError(f"{args.run} is a {config.task} run, not block-push")
        states = checkpoints(run, steps)
    except RunError as exc:
        raise SystemExit(f"error: {exc}") from None
    out = {"run": str(args.run), "action_masks": config.action_masks, "checkpoints": {}}
    for state in states:
        agent = ASRAgent(config.support_agent, seed=config.seed).frozen()
        agent.load_state_dict(state["agent"])
        out["checkpoints"][str(state["step"])] = greedy_choices(
            agent, args.scenes, args.near_px, args.through_px, args.seed
        )
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
