"""The reliability run: each task x seed through the product's own commands, as an operator
runs them — `train TASK --seed S` with the README's defaults (stages that end on evidence),
`eval RUN --episodes N`, `run TASK --policies RUN --episodes N` — then one compact record
per seed. Prints one JSON object: every seed's figures and each task's mean.

    python scripts/reliability.py --tasks block-pick,block-push --seeds 30-34 \
        --runs runs/reliability --records docs/results/reliability

A seed whose record exists is not run again, and a step whose output exists is skipped
(a killed `train` is resumed), so an interrupted run continues with the same command in a
later session from the committed records. A record keeps what the report needs (the
stages' ends from run.json, eval's and run's summaries, robot and wall time), not the
replay journals.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

CLI = [sys.executable, "-m", "app.cli"]


def seeds_of(text: str) -> list[int]:
    if "-" in text:
        lo, hi = (int(v) for v in text.split("-"))
        return list(range(lo, hi + 1))
    return [int(v) for v in text.split(",")]


class Refused(Exception):
    """The gate ended `train`: the seed's record says so, with the line."""


def _run(args: list[str], log: Path) -> float:
    t0 = time.monotonic()
    with log.open("a") as f:
        done = subprocess.run(CLI + args, stdout=f, stderr=subprocess.PIPE, text=True)
        f.write(done.stderr)
    if done.returncode != 0:
        if "has not learnt" in done.stderr:
            raise Refused(done.stderr.strip())
        raise SystemExit(f"{' '.join(args)} failed ({done.returncode}); see {log}")
    return time.monotonic() - t0


def one_seed(task: str, seed: int, runs: Path, episodes: int) -> dict:
    run = runs / f"{task}-s{seed}"
    production = runs / f"{task}-s{seed}-production"
    log = runs / f"{task}-s{seed}.log"
    wall: dict[str, float] = {}
    quiet = ["--no-console", "--no-record"]
    if not (run / "run.json").is_file() or "support" not in _stages(run):
        resume = ["--resume"] if (run / "config.toml").is_file() else []
        seeded = [] if resume else ["--seed", str(seed)]
        try:
            wall["train_s"] = _run(
                ["train", task, *seeded, "--run-dir", str(run), "--exit-when-done"]
                + quiet
                + resume,
                log,
            )
        except Refused as refused:
            return {"task": task, "seed": seed, "refused": str(refused), "stages": _stages(run)}
    evals = sorted(run.glob("eval-any-*.json"))
    if not evals:
        wall["eval_s"] = _run(["eval", str(run), "--episodes", str(episodes)], log)
        evals = sorted(run.glob("eval-any-*.json"))
    if not (production / "production.json").is_file():
        wall["run_s"] = _run(
            ["run", task, "--policies", str(run), "--episodes", str(episodes), "--out"]
            + [str(production)]
            + quiet,
            log,
        )
    return record(task, seed, run, json.loads(evals[0].read_text()), production, wall)


def _stages(run: Path) -> dict:
    return json.loads((run / "run.json").read_text()).get("stages", {})


def _train_wall_s(run: Path) -> float:
    """The wall time of the run's `train` sessions (run.json's start and stop stamps)."""
    from datetime import datetime

    total = 0.0
    for session in json.loads((run / "run.json").read_text()).get("sessions", []):
        if session.get("command") == "train" and session.get("stopped"):
            start, stop = (
                datetime.strptime(session[k], "%Y-%m-%dT%H:%M:%S%z") for k in ("started", "stopped")
            )
            total += (stop - start).total_seconds()
    return total


def record(task: str, seed: int, run: Path, ev: dict, production: Path, wall: dict) -> dict:
    stages = _stages(run)
    prod = json.loads((production / "production.json").read_text())
    methods = {k: v for k, v in ev.items() if isinstance(v, dict) and "declutter_rate" in v}
    return {
        "task": task,
        "seed": seed,
        "eval": {
            k: {
                "rate": v["declutter_rate"],
                "ci95": v["ci95"],
                "support_actions": v.get("support_actions_per_episode"),
            }
            for k, v in methods.items()
        },
        "support_checkpoint": ev.get("support_checkpoint"),
        "production": {
            "pick_success": prod["pick_success"],
            "scene_success": prod.get("scene_success"),
            "support_actions_per_pick": prod["support_actions_per_pick"],
            "picks_per_robot_hour": prod.get("picks_per_robot_hour"),
        },
        "stages": {
            name: {k: s.get(k) for k in ("step", "ended", "learnt", "auc", "robot_hours")}
            for name, s in stages.items()
        },
        "robot_hours": round(sum(s.get("robot_hours") or 0.0 for s in stages.values()), 3),
        "train_wall_h": round(_train_wall_s(run) / 3600, 3),
        "commit": json.loads((run / "run.json").read_text())["sessions"][0].get("commit"),
        "wall_s": wall,
    }


def summary(records: list[dict]) -> dict:
    by_task: dict[str, dict] = {}
    refused = [r for r in records if "refused" in r]
    records = [r for r in records if "refused" not in r]
    for r in refused:
        by_task.setdefault(r["task"], {"seeds": []}).setdefault("refused", []).append(r["seed"])
    for r in records:
        t = by_task.setdefault(r["task"], {"seeds": []})
        t["seeds"].append(r["seed"])
    for task, t in by_task.items():
        rs = [r for r in records if r["task"] == task]
        if not rs:
            continue
        for label in rs[0]["eval"]:
            t[label] = round(sum(r["eval"][label]["rate"] for r in rs) / len(rs), 3)
        t["production_pick_success"] = round(
            sum(r["production"]["pick_success"] or 0 for r in rs) / len(rs), 3
        )
        t["robot_hours"] = round(sum(r["robot_hours"] for r in rs) / len(rs), 2)
        mains = sorted(r["stages"]["main"]["step"] for r in rs if "main" in r["stages"])
        t["stage1_picks_median"] = mains[len(mains) // 2] if mains else None
    return by_task


def markdown(records: list[dict]) -> str:
    """The README's table: one row per seed."""
    rows = [
        "| task | seed | M-Equi | M-S-Equi (95 % CI) | run: scenes / picks | stage 1 picks "
        "| stage 2 steps | robot h (1 + 2) | train wall h |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in records:
        if "refused" in r:
            rows.append(f"| {r['task']} | {r['seed']} | refused: {r['refused']} ||||||||")
            continue
        e, p, st = r["eval"], r["production"], r["stages"]
        ms = e["M-S-Equi"]
        scene = p.get("scene_success")
        rows.append(
            f"| {r['task']} | {r['seed']} | {e['M-Equi']['rate']:.2f} | **{ms['rate']:.2f}** "
            f"({ms['ci95'][0]:.2f}-{ms['ci95'][1]:.2f}) | "
            + ("-" if scene is None else f"{scene:.2f}")
            + f" / {p['pick_success']:.2f} | {st['main']['step']} | {st['support']['step']} | "
            f"{st['main']['robot_hours']:.2f} + {st['support']['robot_hours']:.2f} | "
            f"{r['train_wall_h']:.2f} |"
        )
    return "\n".join(rows)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--tasks", default="block-pick")
    p.add_argument("--seeds", default="30-34")
    p.add_argument("--runs", type=Path, default=Path("runs/reliability"))
    p.add_argument("--records", type=Path, default=Path("docs/results/reliability"))
    p.add_argument("--episodes", type=int, default=100)
    p.add_argument(
        "--markdown", action="store_true", help="the README's table of the recorded seeds only"
    )
    args = p.parse_args()
    args.runs.mkdir(parents=True, exist_ok=True)
    args.records.mkdir(parents=True, exist_ok=True)
    records = []
    for task in args.tasks.split(","):
        for seed in seeds_of(args.seeds):
            path = args.records / f"{task}-s{seed}.json"
            if args.markdown and not path.is_file():
                continue  # the table of what is recorded; nothing runs
            if not path.is_file():
                path.write_text(json.dumps(one_seed(task, seed, args.runs, args.episodes)) + "\n")
            records.append(json.loads(path.read_text()))
    if args.markdown:
        print(markdown(records))
        return
    print(json.dumps({"tasks": summary(records), "runs": records}, indent=1))


if __name__ == "__main__":
    main()
