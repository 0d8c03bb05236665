"""Where a trained Block-Push supporting policy's greedy Pre-Push goes, and how flat its map is.

Fresh scenes with the block out of the main arm's reach (Block-Push's cell), the run's
supporting policy at one checkpoint, one greedy Pre-Push decision per scene. Per checkpoint:
how often the chosen pixel lies within `--near-px` of the block's centre or in the 8 px band
along the map's edge, its median distance from the block, and the Pre-Push Q-map's spread
(its max over the median) with its best value near the block and in the edge band. A map
that has learnt where a push pays is high beside the block; a flat one leaves the choice to
the network's bias. Ground-truth block poses from the simulator: a diagnostic only.

    python scripts/push_qmap.py RUN [--steps 500,600] [--scenes 20]

Prints one JSON object: one entry per checkpoint (the newest without --steps).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from app.domains.backends import make_cell  # noqa: E402
from app.domains.tasks import get_task  # noqa: E402
from app.storage.runs import RunDir  # noqa: E402
from app.training.acting import observe  # noqa: E402
from learning.agent import ASRAgent  # noqa: E402
from robot.workspace import Workspace  # noqa: E402

TASK = get_task("block-push")
EDGE_PX = 8  # the band the wall of NetConfig.border_px borders


def checkpoint(run: RunDir, step: int | None) -> dict:
    if step is None:
        state, _ = run.load_latest_checkpoint("support")
        return state
    path = run.path / "checkpoints" / f"support_{step:07d}.pt"
    if not path.exists():
        raise SystemExit(f"error: {path} does not exist")
    return torch.load(path, map_location="cpu", weights_only=False)


def greedy_pre_pushes(agent: ASRAgent, scenes: int, near_px: float, seed: int) -> dict:
    ws = Workspace()
    cell = make_cell("sim", ws, TASK, seed, {"placement": "unreachable"})
    rows, cols = np.mgrid[0 : ws.pixels, 0 : ws.pixels]
    edge = np.minimum.reduce([rows, cols, ws.pixels - 1 - rows, ws.pixels - 1 - cols]) < EDGE_PX
    near = at_edge = 0
    dist, spread, q_near, q_edge = [], [], [], []
    try:
        for _ in range(scenes):
            cell.request_scene("push q-map")
            ((pos, _),) = cell.object_poses()
            decision = agent.act(observe(cell).heightmap, 0, 0.0)
            br, bc = ws.world_to_pixel(pos[0], pos[1])
            from_block = np.hypot(rows - br, cols - bc)
            q = decision.q1_map
            dist.append(float(from_block[decision.pixel]))
            near += dist[-1] <= near_px
            at_edge += bool(edge[decision.pixel])
            spread.append(float(q.max() - np.median(q)))
            q_near.append(float(q[from_block <= near_px].max()))
            q_edge.append(float(q[edge].max()))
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
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("run", type=Path, help="a Block-Push run with supporting checkpoints")
    ap.add_argument("--steps", default=None, help="checkpoint steps, comma-separated")
    ap.add_argument("--scenes", type=int, default=20)
    ap.add_argument("--near-px", type=float, default=15.0, help="'near the block' (px)")
    ap.add_argument("--seed", type=int, default=7)
    args = ap.parse_args()
    torch.set_num_threads(1)
    run = RunDir.open(args.run)
    config = run.config()
    if config.task != TASK.name:
        raise SystemExit(f"error: {args.run} is a {config.task} run, not block-push")
    steps = [None] if args.steps is None else [int(s) for s in args.steps.split(",")]
    out = {"run": str(args.run), "action_masks": config.action_masks, "checkpoints": {}}
    for step in steps:
        state = checkpoint(run, step)
        agent = ASRAgent(config.support_agent, seed=config.seed).frozen()
        agent.load_state_dict(state["agent"])
        out["checkpoints"][str(state["step"])] = greedy_pre_pushes(
            agent, args.scenes, args.near_px, args.seed
        )
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
