"""What a trained Pre-Push -> Push supporting policy does with an out-of-reach block.

On fresh sim scenes whose block lies in the hard band, one greedy supporting episode each;
prints one JSON object: per episode and as means, where the pre-push went relative to the
block (`pre_outward_m` > 0: on the wall side, which is where a push back into reach starts),
whether the closed fingers landed on something (`pre_contact`), the push's length and its
direction against the way back to the centre (`push_inward_cos`, 1 = straight back), how far
the block moved towards the centre, and the frozen main policy's V^M after the push. The
push's Q-map: `push_map_spread` is its max less its median (near 0: the map barely tells
one endpoint from another, and its argmax is set by small differences), and
`push_end_from_centre_m` how far the chosen endpoint lies from the workspace centre.
Ground-truth block poses are read from the simulator: a diagnostic, never a success signal.

    .venv/bin/python scripts/push_diagnostics.py runs/push1 --episodes 20
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("run_dir", type=Path, help="a block-push run with a support checkpoint")
    parser.add_argument("--episodes", type=int, default=20)
    parser.add_argument("--seed", type=int, default=777)
    args = parser.parse_args()

    import torch

    torch.set_num_threads(1)
    from app.domains.backends import make_cell
    from app.domains.tasks import get_task
    from app.storage.runs import RunDir
    from app.training.acting import act, observe
    from learning.agent import ASRAgent
    from robot.types import Primitive
    from robot.workspace import Workspace

    run = RunDir.open(args.run_dir)
    config = run.config()
    task = get_task(config.task)
    if task.support.primitives[0] is not Primitive.PRE_PUSH:
        raise SystemExit(f"{config.task} has no Pre-Push -> Push supporting policy")
    main_run = run.main_policy_run(config)
    agents = {}
    for stage, source, cfg in (
        ("main", main_run, config.agent),
        ("support", run, config.support_agent),
    ):
        state, _ = source.load_latest_checkpoint(stage)
        agents[stage] = ASRAgent(cfg, seed=config.seed)
        agents[stage].load_state_dict(state["agent"])
    ws = Workspace()
    cell = make_cell("sim", ws, task, args.seed, {"placement": "unreachable"})
    rows = []
    try:
        for _ in range(args.episodes):
            cell.request_scene("diagnostics")
            (bx, by, _), _ = cell.object_poses()[0]
            outward = np.array([bx - ws.center_x_m, by - ws.center_y_m])
            outward /= np.linalg.norm(outward)
            pre = act(agents["support"], task.support, observe(cell), cell, cell.support_arm, 0.0)
            push = act(agents["support"], task.support, pre.after, cell, cell.support_arm, 0.0)
            (ax, ay, _), _ = cell.object_poses()[0]
            stroke = np.array([push.pose.x_m - pre.pose.x_m, push.pose.y_m - pre.pose.y_m])
            length = float(np.linalg.norm(stroke))
            rows.append(
                {
                    "pre_outward_m": round(
                        float(np.array([pre.pose.x_m - bx, pre.pose.y_m - by]) @ outward), 4
                    ),
                    "pre_contact": bool(pre.result.contact),
                    "push_length_m": round(length, 4),
                    "push_inward_cos": round(float(-(stroke @ outward) / max(length, 1e-9)), 3),
                    "block_moved_in_m": round(float(-(np.array([ax - bx, ay - by]) @ outward)), 4),
                    "main_value_after": round(agents["main"].value(observe(cell).scene, 0), 3),
                    "push_map_spread": round(
                        push.decision.value - float(np.median(push.decision.q1_map)), 4
                    ),
                    "push_end_from_centre_m": round(
                        float(
                            np.hypot(push.pose.x_m - ws.center_x_m, push.pose.y_m - ws.center_y_m)
                        ),
                        4,
                    ),
                }
            )
    finally:
        cell.close()
    means = {k: round(float(np.mean([r[k] for r in rows])), 4) for k in rows[0]}
    means["main_value_after_above_sigma"] = float(
        np.mean([r["main_value_after"] >= config.selector_sigma(task.sigma) for r in rows])
    )
    print(
        json.dumps(
            {
                "run_dir": str(args.run_dir),
                "episodes": args.episodes,
                "mean": means,
                "per_episode": rows,
            },
            indent=2,
        )
    )


if __name__ == "__main__":
    main()
