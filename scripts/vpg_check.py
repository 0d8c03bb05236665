"""VPG-Equi on a scripted case (issue 37): does each of its two policies learn, so that its
low figure on the tasks is a result and not a bug?

The case: Block-Push's cell, the block always at one pose out of the main arm's reach
(13 cm from the centre along -x, long axis along y), so a pick fails until a push brings
the block into the centre square, and a pick there can succeed. VPG-Equi
(app.training.parallel.ParallelTrainer, the trainer `train --method vpg-equi` runs) learns
both policies from scratch on it for 2 x (steps + support steps) primitives. Before and
after, with no exploration, on the same seeded cell:
  - support_changes_scene: one supporting episode (Pre-Push, Push) from the scripted scene
    changes it (what VPG's scene-change reward pays);
  - support_into_reach: that episode leaves the block in the main arm's reach (what the
    task needs, and the scene reward does not pay);
  - main_pick_in_reach: the main policy's pick of the block at the centre (random yaw) holds;
  - vpg_episode: the whole task episode with VPG's selector (the higher best Q-value acts)
    ends in a held block.
Exploration (the choice's and the main pick's) decays over half the run's primitives, the
supporting policy's over half its share (the tasks' 500 and 150 steps are for runs ten
times this long). Prints one JSON object.

    python scripts/vpg_check.py --steps 150 --support-steps 150 --episodes 20 --seeds 0,1,2
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from app.domains.backends import make_cell  # noqa: E402
from app.domains.tasks import agent_config, get_task, support_agent_config  # noqa: E402
from app.storage.runs import RunConfig, RunDir  # noqa: E402
from app.training.acting import act, observe  # noqa: E402
from app.training.declutter import evaluate  # noqa: E402
from app.training.parallel import ParallelTrainer  # noqa: E402
from learning.agent import ASRAgent  # noqa: E402
from learning.rewards import scene_changed  # noqa: E402
from robot.placement import PlacementRegion  # noqa: E402
from robot.workspace import Workspace  # noqa: E402
from sim_backend.scenes import PlanarPose  # noqa: E402

TASK = get_task("block-push")
OUT_OF_REACH = PlanarPose(0.37, 0.0, math.pi / 2)  # 13 cm from the centre: the hard band


@dataclass(frozen=True)
class Checks:
    support_changes_scene: float
    support_into_reach: float
    main_pick_in_reach: float
    vpg_episode: float


def scripted_scene(cell) -> None:
    """The block at OUT_OF_REACH: dropped first if the gripper holds it."""
    if cell.holding:
        cell.deliver_held()
    cell.set_object_pose(0, OUT_OF_REACH)


def in_reach(cell) -> bool:
    ((pos, _),) = cell.object_poses()
    return PlacementRegion().in_inner(cell.workspace, pos[0], pos[1])


def checks(cell, main: ASRAgent, support: ASRAgent, episodes: int, seed: int) -> Checks:
    """The four greedy checks, `episodes` tries each."""
    rng = np.random.default_rng(seed)
    changed = into_reach = picked = 0
    for _ in range(episodes):
        scripted_scene(cell)
        obs = start = observe(cell)
        for _ in range(2):  # Pre-Push, then the Push it prepares (if the Pre-Push landed)
            step = act(support, TASK.support, obs, cell, cell.support_arm, 0.0)
            obs = step.after
            if step.ends_sequence or step.after.flag == 0:
                break
        changed += scene_changed(start.heightmap, cell.heightmap(), cell.workspace.resolution_m)
        into_reach += in_reach(cell)
        scripted_scene(cell)
        cell.set_object_pose(0, PlanarPose(0.5, 0.0, float(rng.uniform(0, math.pi))))
        step = act(main.frozen(), TASK.main, observe(cell), cell, cell.main_arm, 0.0)
        picked += bool(step.result.object_detected)
    episode = evaluate(
        TASK,
        cell,
        main,
        support,
        episodes,
        seed=seed,
        fresh_scene=lambda i: scripted_scene(cell),
        compare_values=True,
    )
    return Checks(changed / episodes, into_reach / episodes, picked / episodes, episode.rate)


def train(root: Path, steps: int, support_steps: int, seed: int, episodes: int) -> dict:
    config = RunConfig(
        task=TASK.name,
        method="vpg-equi",
        support_reward="scene",
        seed=seed,
        steps=steps,
        support_steps=support_steps,
        epsilon_decay_steps=max(1, steps + support_steps),  # the choice's, over primitives
        support_epsilon_decay_steps=max(1, support_steps // 2),
        agent=agent_config(TASK.main),
        support_agent=support_agent_config(TASK.support),
    )
    cell = make_cell("sim", Workspace(), TASK, seed)
    main = ASRAgent(config.agent, seed=seed)
    support = ASRAgent(config.support_agent, seed=seed + 1)
    try:
        before = checks(cell, main, support, episodes, seed)
        trainer = ParallelTrainer(config, TASK, cell, main, support, RunDir.create(root, config))
        for stage in (trainer.picker.s, trainer.s):  # every reset: the scripted scene again
            stage.reset_scene = lambda held_z_m: scripted_scene(cell) or 0.0
        scripted_scene(cell)
        t0 = time.perf_counter()
        try:
            trainer.train()
        finally:
            trainer.close()
        wall_s = time.perf_counter() - t0
        after = checks(cell, main, support, episodes, seed + 1000)
    finally:
        cell.close()
    return {
        "seed": seed,
        "primitives": trainer.primitives,
        "main_picks": trainer.picker.step_count,
        "support_steps": trainer.step_count,
        "main_updates": main.updates,
        "support_updates": support.updates,
        "train_wall_s": round(wall_s, 1),
        "before": before.__dict__,
        "after": after.__dict__,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--steps", type=int, default=150, help="main picks in the budget")
    ap.add_argument("--support-steps", type=int, default=150)
    ap.add_argument("--episodes", type=int, default=20, help="greedy tries of each check")
    ap.add_argument("--seeds", default="0", help="comma-separated")
    args = ap.parse_args()
    torch.set_num_threads(1)
    runs = []
    with tempfile.TemporaryDirectory() as tmp:
        for seed in (int(s) for s in args.seeds.split(",")):
            root = Path(tmp) / f"vpg-{seed}"
            runs.append(train(root, args.steps, args.support_steps, seed, args.episodes))
    print(json.dumps({"steps": args.steps, "support_steps": args.support_steps, "runs": runs}))


if __name__ == "__main__":
    main()
