"""How often an explored supporting episode pays, in the engineered and the paper's action space.

Block-Push's cell with its block in the hard band (out of the main arm's reach), a fresh
supporting agent of each action space (the engineered masks, then the paper's), and one fully
explored episode (epsilon 1: Pre-Push, then the Push it prepares) per fresh scene. Per space:
how often the Pre-Push's closed fingers landed on top of an object (`pre_contact`), the Push
ran, the scene changed, the block moved by 2 cm or more, and the block ended in the main arm's
reach (`into_reach`: what a supporting episode is for; the
supporting reward pays it through the main's V^M). Ground-truth block poses from the
simulator: a diagnostic, never a training signal. With `--main RUN` (a Block-Push run with a
main checkpoint) also what the supporting reward pays those episodes: V^M(s') - V^M(s) of
the frozen main (`pays`: by `--pays` or more; `confident`: V^M(s') at the task's sigma or
above, where the main would take over). Prints one JSON object.

    python scripts/exploration_yield.py --episodes 200 [--main RUN] [--spaces paper]
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from app.domains.backends import make_cell  # noqa: E402
from app.domains.tasks import get_task, support_agent_config  # noqa: E402
from app.storage.runs import RunDir  # noqa: E402
from app.training.acting import act, observe  # noqa: E402
from app.training.evidence import wilson  # noqa: E402
from learning.agent import ASRAgent  # noqa: E402
from learning.rewards import scene_changed  # noqa: E402
from robot.placement import PlacementRegion  # noqa: E402
from robot.types import Primitive  # noqa: E402
from robot.workspace import Workspace  # noqa: E402

TASK = get_task("block-push")
MOVED_M = 0.02


def explored_episodes(
    masks: str,
    episodes: int,
    seed: int,
    main: ASRAgent | None = None,
    pays: float = 0.1,
) -> dict:
    ws = Workspace()
    agent = ASRAgent(support_agent_config(TASK.support, masks), seed=seed)
    cell = make_cell("sim", ws, TASK, seed, {"placement": "unreachable"})
    counts = dict(pre_contact=0, pushed=0, scene_changed=0, block_moved=0, into_reach=0)
    if main is not None:
        counts.update(pays=0, confident=0)
    gains = []
    region = PlacementRegion()
    t0 = time.monotonic()
    try:
        for _ in range(episodes):
            cell.request_scene("exploration yield")
            ((before, _),) = cell.object_poses()
            obs = start = observe(cell)
            for _ in range(2):  # Pre-Push, then the Push its flag opens
                step = act(agent, TASK.support, obs, cell, cell.support_arm, 1.0)
                if step.primitive is Primitive.PRE_PUSH:
                    counts["pre_contact"] += bool(step.result.contact)
                else:
                    counts["pushed"] += 1
                obs = step.after
                if step.ends_sequence or obs.flag == 0:
                    break
            ((after, _),) = cell.object_poses()
            counts["scene_changed"] += scene_changed(
                start.heightmap, cell.heightmap(), ws.resolution_m
            )
            counts["block_moved"] += math.dist(before[:2], after[:2]) >= MOVED_M
            counts["into_reach"] += region.in_inner(ws, after[0], after[1])
            if main is not None:
                v_after = main.value(cell.heightmap(), 0)
                gains.append(v_after - main.value(start.heightmap, 0))
                counts["pays"] += gains[-1] >= pays
                counts["confident"] += v_after >= TASK.sigma
    finally:
        cell.close()
    rates = {}
    for name, n in counts.items():
        lo, hi = wilson(n, episodes)
        rates[name] = f"{n / episodes:.3f} ({lo:.3f}-{hi:.3f})"  # the rate (95 % Wilson)
    out = {"episodes": episodes, "wall_s": round(time.monotonic() - t0, 1), "rates": rates}
    if gains:
        q = np.quantile(gains, [0.5, 0.9, 0.99, 1.0])
        out["value_gain"] = {"mean": round(float(np.mean(gains)), 4)} | {
            k: round(float(v), 4) for k, v in zip(("p50", "p90", "p99", "max"), q)
        }
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--episodes", type=int, default=200)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--main", type=Path, help="a Block-Push run whose main policy values scenes")
    ap.add_argument("--pays", type=float, default=0.1, help="a V^M gain that counts as paying")
    ap.add_argument("--spaces", default="engineered,paper", help="the action spaces to measure")
    args = ap.parse_args()
    torch.set_num_threads(1)
    main_agent = None
    if args.main is not None:
        run = RunDir.open(args.main)
        config = run.config()
        state, _ = run.load_latest_checkpoint("main")
        main_agent = ASRAgent(config.agent, seed=config.seed).frozen()
        main_agent.load_state_dict(state["agent"])
    out = {
        masks: explored_episodes(masks, args.episodes, args.seed, main_agent, args.pays)
        for masks in args.spaces.split(",")
    }
    head = {
        "task": TASK.name,
        "seed": args.seed,
        "main": None if args.main is None else str(args.main),
    }
    print(json.dumps({**head, **out}, indent=1))


if __name__ == "__main__":
    main()
