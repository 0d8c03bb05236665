"""Greedy success rate vs training steps of the main picking policy, several seeds.

Each seed trains in its own process (one torch thread each, the simulator beside it) and is
evaluated every --eval-every steps on fresh scenes whose block lies within the main arm's
reach (the policy cannot pick the others by construction). Writes CSV + PNG to --out and
prints one JSON object.
"""

from __future__ import annotations

import argparse
import csv
import json
import multiprocessing as mp
import time
from pathlib import Path


def run_seed(task_name: str, seed: int, steps: int, eval_every: int, episodes: int) -> list[dict]:
    import torch

    torch.set_num_threads(1)
    from app.backends import make_cell
    from app.evaluate import evaluate_main
    from app.runs import RunConfig
    from app.supervisor import MainPolicyTrainer
    from app.tasks import get_task
    from learning.agent import ASRAgent
    from robot.workspace import Workspace

    task, ws = get_task(task_name), Workspace()
    config = RunConfig(task=task.name, seed=seed, steps=steps)
    cell = make_cell("sim", ws, task, seed)
    eval_cell = make_cell("sim", ws, task, 10_000 + seed, {"placement": "reachable"})
    trainer = MainPolicyTrainer(config, task, cell, ASRAgent(config.agent, seed=seed))
    rows: list[dict] = []
    t0 = time.perf_counter()
    train_s = 0.0

    def evaluate(step: int, rolling: float) -> None:
        result = evaluate_main(trainer.agent, eval_cell, task, episodes)
        lo, hi = result.wilson()
        rows.append({"seed": seed, "step": step, "success_rate": result.rate, "ci_lo": lo,
                     "ci_hi": hi, "rolling_train_success": rolling,
                     "train_wall_s": round(train_s, 1),
                     "wall_s": round(time.perf_counter() - t0, 1)})

    evaluate(0, float("nan"))
    while trainer.step_count < steps:
        t = time.perf_counter()
        record = trainer.step()
        train_s += time.perf_counter() - t
        if record.step % eval_every == 0 or record.step == steps:
            evaluate(record.step, record.rolling_success)
    cell.close()
    eval_cell.close()
    return rows


def plot(rows: list[dict], path: Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    steps = sorted({r["step"] for r in rows})
    seeds = sorted({r["seed"] for r in rows})
    table = np.array([[next(r["success_rate"] for r in rows if r["seed"] == s and r["step"] == st)
                       for st in steps] for s in seeds])
    mean, std = table.mean(0), table.std(0)
    fig, ax = plt.subplots(figsize=(6, 4))
    ax.plot(steps, mean, label=f"M-Equi (mean of {len(seeds)} seeds)")
    ax.fill_between(steps, mean - std, mean + std, alpha=0.25)
    ax.axhline(0.9, color="grey", ls="--", lw=0.8, label="0.9 target")
    ax.set(xlabel="training steps (picks)", ylabel="greedy success, reachable placements",
           ylim=(-0.02, 1.02), title=title)
    ax.legend(loc="lower right")
    fig.tight_layout()
    fig.savefig(path, dpi=120)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--task", default="block-pick")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--steps", type=int, default=1500)
    parser.add_argument("--eval-every", type=int, default=250)
    parser.add_argument("--episodes", type=int, default=50)
    parser.add_argument("--out", type=Path, default=Path("runs/learning_curve"))
    args = parser.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    with mp.get_context("spawn").Pool(len(args.seeds)) as pool:
        per_seed = pool.starmap(run_seed, [(args.task, s, args.steps, args.eval_every,
                                            args.episodes) for s in args.seeds])
    wall = time.perf_counter() - t0
    rows = [r for seed_rows in per_seed for r in seed_rows]
    csv_path, png_path = args.out / f"{args.task}-main.csv", args.out / f"{args.task}-main.png"
    with csv_path.open("w", newline="") as f:
        writer = csv.DictWriter(f, list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    plot(rows, png_path, f"{args.task}: main policy (C4-equivariant ASR)")
    first = {}
    for seed_rows in per_seed:
        hit = [r["step"] for r in seed_rows if r["step"] > 0 and r["success_rate"] >= 0.9]
        first[str(seed_rows[0]["seed"])] = hit[0] if hit else None
    final = [seed_rows[-1]["success_rate"] for seed_rows in per_seed]
    print(json.dumps({"task": args.task, "steps": args.steps, "seeds": args.seeds,
                      "eval_episodes": args.episodes, "wall_s": round(wall, 1),
                      "first_step_at_or_above_0.9": first, "final_success": final,
                      "csv": str(csv_path), "png": str(png_path)}, indent=2))


if __name__ == "__main__":
    main()
