"""The reliability run: a task x seed through the product's own commands, as an operator
runs them — `train TASK --seed S` with the defaults (stages that end on evidence, the gate),
`eval RUN --episodes N`, `run TASK --policies RUN --episodes N` — then one compact record.

A sweep whose manifest says `product = true` runs these (app/experiments/sweep.py, kind "product");
`symrl-robot report` tables the records. A record keeps what the report needs (the stages'
ends from run.json, eval's and run's summaries, robot and wall time), not the replay
journals, so a sweep interrupted by the end of a working session continues in a later one
from the records the repository holds. Each command runs as its own process (`python -m
app.cli`), exactly what a user types, with its own log beside the run.
"""

from __future__ import annotations

import json
import subprocess
import sys
import time
from dataclasses import dataclass
from datetime import datetime
from pathlib import Path

CLI = [sys.executable, "-m", "app.cli"]
QUIET = ["--no-console", "--no-record"]


class Refused(Exception):
    """The gate ended `train`: the seed's record says so, with the line."""


@dataclass(frozen=True)
class Budgets:
    """`train`'s caps (None: its defaults) and the scenes `eval` and `run` take."""

    steps: int | None = None
    support_steps: int | None = None
    episodes: int = 100
    gate: bool = True

    def train_flags(self) -> list[str]:
        flags = [] if self.gate else ["--no-gate"]
        if self.steps is not None:
            flags += ["--steps", str(self.steps)]
        if self.support_steps is not None:
            flags += ["--support-steps", str(self.support_steps)]
        return flags


def _command(args: list[str], log: Path) -> float:
    t0 = time.monotonic()
    with log.open("a") as f:
        done = subprocess.run(CLI + args, stdout=f, stderr=subprocess.PIPE, text=True)
        f.write(done.stderr)
    if done.returncode != 0:
        if "has not learnt" in done.stderr:
            raise Refused(done.stderr.strip().splitlines()[-1])
        raise RuntimeError(f"`symrl-robot {' '.join(args)}` failed ({done.returncode}); see {log}")
    return time.monotonic() - t0


def _run_json(run: Path) -> dict:
    return json.loads((run / "run.json").read_text())


def stages(run: Path) -> dict:
    return _run_json(run).get("stages", {})


def one_seed(task: str, seed: int, root: Path, budgets: Budgets = Budgets()) -> dict:
    """train, eval and run for one seed under `root` (its run, its production directory and
    one log); a step whose output exists is skipped and a killed `train` resumed."""
    root.mkdir(parents=True, exist_ok=True)
    run, production, log = root / "train", root / "production", root / "commands.log"
    wall: dict[str, float] = {}
    if not (run / "run.json").is_file() or "support" not in stages(run):
        resumed = (run / "config.toml").is_file()
        started = ["--resume"] if resumed else ["--seed", str(seed)]
        try:
            wall["train_s"] = _command(
                ["train", task, *started, "--run-dir", str(run), "--exit-when-done"]
                + QUIET
                + budgets.train_flags(),
                log,
            )
        except Refused as refused:
            return {"task": task, "seed": seed, "refused": str(refused), "stages": stages(run)}
    evals = sorted(run.glob("eval-any-*.json"))
    if not evals:
        wall["eval_s"] = _command(["eval", str(run), "--episodes", str(budgets.episodes)], log)
        evals = sorted(run.glob("eval-any-*.json"))
    if not (production / "production.json").is_file():
        wall["run_s"] = _command(
            ["run", task, "--policies", str(run), "--episodes", str(budgets.episodes)]
            + ["--out", str(production)]
            + QUIET,
            log,
        )
    return record(task, seed, run, json.loads(evals[0].read_text()), production, wall)


def _train_wall_s(sessions: list[dict]) -> float:
    """The wall time of the run's `train` sessions (run.json's start and stop stamps)."""
    total = 0.0
    for session in sessions:
        if session.get("command") == "train" and session.get("stopped"):
            start, stop = (
                datetime.strptime(session[k], "%Y-%m-%dT%H:%M:%S%z") for k in ("started", "stopped")
            )
            total += (stop - start).total_seconds()
    return total


def record(task: str, seed: int, run: Path, ev: dict, production: Path, wall: dict) -> dict:
    """The compact record of a finished seed."""
    kept = _run_json(run)
    done = kept.get("stages", {})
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
            for name, s in done.items()
        },
        "sigma": {k: kept.get("handover", {}).get(k) for k in ("sigma", "source", "reason")},
        "robot_hours": round(sum(s.get("robot_hours") or 0.0 for s in done.values()), 3),
        "train_wall_h": round(_train_wall_s(kept.get("sessions", [])) / 3600, 3),
        "commit": kept["sessions"][0].get("commit"),
        "wall_s": wall,
    }


def summary(records: list[dict]) -> dict:
    """Each task's seeds, the methods' mean rates, M-S-Equi's ratio to M-Equi, production,
    robot time and the median stage 1; refused seeds listed apart."""
    by_task: dict[str, dict] = {}
    for r in records:
        t = by_task.setdefault(r["task"], {"seeds": []})
        if "refused" in r:
            t.setdefault("refused", []).append(r["seed"])
        else:
            t["seeds"].append(r["seed"])
    for task, t in by_task.items():
        rs = [r for r in records if r["task"] == task and "refused" not in r]
        if not rs:
            continue
        for label in rs[0]["eval"]:
            t[label] = round(sum(r["eval"][label]["rate"] for r in rs) / len(rs), 3)
        if t.get("M-Equi"):
            t["ratio"] = round(t["M-S-Equi"] / t["M-Equi"], 2)
        t["production_pick_success"] = round(
            sum(r["production"]["pick_success"] or 0 for r in rs) / len(rs), 3
        )
        t["robot_hours"] = round(sum(r["robot_hours"] for r in rs) / len(rs), 2)
        mains = sorted(r["stages"]["main"]["step"] for r in rs if "main" in r["stages"])
        t["stage1_picks_median"] = mains[len(mains) // 2] if mains else None
    return by_task


def markdown(records: list[dict]) -> str:
    """One row per seed."""
    rows = [
        "| task | seed | M-Equi | M-S-Equi (95 % CI) | run: scenes / picks | stage 1 picks "
        "| stage 2 steps | sigma | robot h (1 + 2) | train wall h |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in records:
        if "refused" in r:
            main = r.get("stages", {}).get("main", {})
            why = main.get("ended") or r["refused"]  # the verdict, without the run's paths
            rows.append(
                f"| {r['task']} | {r['seed']} | refused by the gate: stage 1 {why} |||||||||"
            )
            continue
        e, p, st = r["eval"], r["production"], r["stages"]
        ms = e["M-S-Equi"]
        scene = p.get("scene_success")
        rows.append(
            f"| {r['task']} | {r['seed']} | {e['M-Equi']['rate']:.2f} | **{ms['rate']:.2f}** "
            f"({ms['ci95'][0]:.2f}-{ms['ci95'][1]:.2f}) | "
            + ("-" if scene is None else f"{scene:.2f}")
            + f" / {p['pick_success']:.2f} | {st['main']['step']} | {st['support']['step']} | "
            f"{_sigma(r)} | "
            f"{st['main']['robot_hours']:.2f} + {st['support']['robot_hours']:.2f} | "
            f"{r['train_wall_h']:.2f} |"
        )
    return "\n".join(rows)


def _sigma(record: dict) -> str:
    """The hand-over's sigma and whose it was ("-" in records from before it was chosen)."""
    chosen = record.get("sigma") or {}
    if chosen.get("sigma") is None:
        return "-"
    return f"{chosen['sigma']:.2f} ({chosen['source']})"
