"""`symrl-robot report SWEEP_DIR`: the paper's Fig. 5 from a sweep's finished runs.

- fig5.png: declutter rate against supporting-policy steps per task, mean and standard
  deviation over seeds for each method (single-policy methods as flat lines), with the
  estimated robot time on a second axis (app.domains.robot_time);
- main.png: the main policies' learning curves (greedy success against main steps);
- final.csv / final.md: each method's final declutter rate per task (mean, standard
  deviation over seeds, a Wilson 95 % interval over all its final episodes), its ratio to
  the single-policy method whose main it uses, supporting actions per successful pick,
  and each main method's steps to 90 % of its final success.

A product sweep (the reliability run, app/experiments/reliability.py) is reported per seed instead:
final.md's table of every seed (eval, production, stage ends, robot and wall time) and each
task's means; final.csv one row per seed; reliability.json the records and the summary.
"""

from __future__ import annotations

import csv
import json
import math
import statistics
from collections import defaultdict
from dataclasses import dataclass
from pathlib import Path

from app.domains.methods import METHODS
from app.domains.robot_time import MotionModel, session_seconds
from app.experiments.manifest import CURVE, DONE, SweepError, read_record
from app.training.declutter import EvalResult
from robot.workspace import Workspace


@dataclass(frozen=True)
class Finished:
    path: Path
    done: dict
    curve: list[dict]

    @property
    def kind(self) -> str:
        return self.done["run"]["kind"]


def finished_runs(root: Path) -> list[Finished]:
    """A sweep directory's finished runs, or a records directory's (a manifest's `records`:
    one JSON file per run, its done.json and curve), so the committed records report alone."""
    runs = []
    for marker in sorted(Path(root).rglob(DONE)):
        with (marker.parent / CURVE).open() as f:
            curve = list(csv.DictReader(f))
        runs.append(Finished(marker.parent, json.loads(marker.read_text()), curve))
    if not runs:
        for kept in sorted(Path(root).glob("*.json")):
            record = read_record(kept)
            if isinstance(record, dict) and "curve" in record and "run" in record:
                curve = record.pop("curve")
                runs.append(Finished(Path(root) / record["run"]["id"], record, curve))
    if not runs:
        raise SweepError(f"{root} has no finished sweep runs (no {DONE} or records under it)")
    return runs


def label(run: dict) -> str:
    """A run's method as the report names it: Table V's label, and the action masks when
    they are the paper's."""
    return _with_masks(METHODS[run["method"]].label, run)


def base_label(run: dict) -> str:
    """The single-policy method a run's ratio is taken to (under the same masks): its own
    main's, and M-Equi for VPG-Equi, whose main learns beside its supporting policy."""
    method = METHODS[run["method"]]
    return _with_masks("M-Equi" if method.parallel else method.main_label, run)


def _with_masks(name: str, run: dict) -> str:
    masks = run.get("action_masks", "engineered")
    return name + ("" if masks == "engineered" else f" ({masks} masks)")


def _mean_sd(values: list[float]) -> tuple[float, float]:
    return statistics.fmean(values), statistics.stdev(values) if len(values) > 1 else 0.0


def final_table(runs: list[Finished]) -> list[dict]:
    """One row per (task, method): the last curve point of each seed."""
    by: dict[tuple[str, str], list[dict]] = defaultdict(list)
    bases: dict[str, str] = {}
    for r in runs:
        if r.kind != "main":
            by[(r.done["run"]["task"], label(r.done["run"]))].append(r.curve[-1])
            bases[label(r.done["run"])] = base_label(r.done["run"])
    rows = []
    for (task, name), finals in sorted(by.items()):
        mean, sd = _mean_sd([float(p["declutter_rate"]) for p in finals])
        successes = sum(int(p["successes"]) for p in finals)
        episodes = sum(int(p["episodes"]) for p in finals)
        support_actions = sum(int(p["support_actions"]) for p in finals)
        lo, hi = EvalResult(episodes, successes).wilson()
        rows.append(
            {
                "task": task,
                "method": name,
                "seeds": len(finals),
                "support_step": max(int(p["support_step"]) for p in finals),
                "declutter_mean": round(mean, 3),
                "declutter_sd": round(sd, 3),
                "ci95_lo": round(lo, 3),
                "ci95_hi": round(hi, 3),
                "support_actions_per_successful_pick": (
                    round(support_actions / successes, 2) if successes else None
                ),
                "_main_label": bases[name],
            }
        )
    alone = {(r["task"], r["method"]): r["declutter_mean"] for r in rows}
    for r in rows:
        base = alone.get((r["task"], r.pop("_main_label")))
        r["ratio_to_main_alone"] = round(r["declutter_mean"] / base, 2) if base else None
    return rows


def steps_to_90(runs: list[Finished]) -> list[dict]:
    """Each main method's first evaluated step at 90 % of its seed's final success."""
    by: dict[tuple[str, str], list[int | None]] = defaultdict(list)
    for r in runs:
        if r.kind != "main":
            continue
        points = [(int(p["main_step"]), float(p["success_rate"])) for p in r.curve]
        final = points[-1][1]
        hit = next((s for s, v in points if s > 0 and v >= 0.9 * final), None) if final else None
        by[(r.done["run"]["task"], r.done["run"]["method"])].append(hit)
    return [
        {
            "main_of": task,
            "method": METHODS[method].label,
            "seeds": len(hits),
            "steps_to_90pc_of_final": hits,
        }
        for (task, method), hits in sorted(by.items())
    ]


def robot_seconds_per_step(runs: list[Finished], task: str, model: MotionModel) -> float | None:
    """Mean estimated robot seconds per supporting step of a task's supporting runs (their
    main policy's picks between supporting episodes included): from metrics.csv at `model`'s
    speeds, or, for a run restored from its compact record, the record's (UR5e's speeds)."""
    ws, rates = Workspace(), []
    for r in runs:
        if r.kind == "support" and r.done["run"]["task"] == task:
            steps = max(int(p["support_step"]) for p in r.curve)
            metrics = r.path / "metrics.csv"
            if not metrics.is_file():
                kept = r.done.get("robot_s_per_support_step")
                if kept:
                    rates.append(float(kept))
                continue
            seconds = session_seconds(metrics, model, ws)
            if seconds and steps:
                rates.append(seconds[-1] / steps)
    return statistics.fmean(rates) if rates else None


def method_colours(runs: list[Finished]) -> dict[str, str]:
    """One colour per method label across every panel of a report: Table V's order, then the
    paper-mask variants, so a method keeps its colour whichever methods a panel lacks."""
    order = {m.label: k for k, m in enumerate(METHODS.values())}
    labels = {label(r.done["run"]) for r in runs}
    ranked = sorted(labels, key=lambda n: (" (" in n, order.get(n.split(" (")[0], 99), n))
    return {name: f"C{k % 10}" for k, name in enumerate(ranked)}


def plot_fig5(runs: list[Finished], path: Path, model: MotionModel) -> None:
    fig = fig5_figure(runs, model)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    import matplotlib.pyplot as plt

    plt.close(fig)


def fig5_figure(runs: list[Finished], model: MotionModel):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    colour = method_colours(runs)
    tasks = sorted({r.done["run"]["task"] for r in runs if r.kind != "main"})
    fig, axes = plt.subplots(1, len(tasks), figsize=(5 * len(tasks), 5.2), squeeze=False)
    for ax, task in zip(axes[0], tasks):
        # by the point's index: curve points come after whole episodes, so the seeds' k-th
        # points lie a step or two apart (100, 102, 104); each is drawn at their mean step
        curves: dict[str, dict[int, list[tuple[int, float]]]] = defaultdict(
            lambda: defaultdict(list)
        )
        finals: dict[str, list[float]] = defaultdict(list)  # VPG-Equi: its last weights only
        last = 1
        for r in runs:
            if r.kind == "main" or r.done["run"]["task"] != task:
                continue
            if r.kind == "parallel":
                finals[label(r.done["run"])].append(float(r.curve[-1]["declutter_rate"]))
                continue
            for k, p in enumerate(r.curve):
                step = int(p["support_step"])
                curves[label(r.done["run"])][k].append((step, float(p["declutter_rate"])))
                last = max(last, step)
        for name, points in sorted(curves.items()):
            steps = [statistics.fmean(s for s, _ in points[k]) for k in sorted(points)]
            mean = [statistics.fmean(v for _, v in points[k]) for k in sorted(points)]
            sd = [_mean_sd([v for _, v in points[k]])[1] for k in sorted(points)]
            if len(steps) == 1:  # a single-policy method: one value, the same at every step
                steps, mean, sd = [0, last], mean * 2, sd * 2
                ax.plot(steps, mean, "--", color=colour[name], label=name)
            else:
                ax.plot(steps, mean, marker="o", color=colour[name], label=name)
            lo = [m - s for m, s in zip(mean, sd)]
            hi = [m + s for m, s in zip(mean, sd)]
            ax.fill_between(steps, lo, hi, color=colour[name], alpha=0.15)
        for name, values in sorted(finals.items()):
            mean, sd = _mean_sd(values)
            ax.errorbar(
                [last],
                [mean],
                [sd],
                fmt="*",
                markersize=12,
                capsize=4,
                color=colour[name],
                label=f"{name} (final, 2x samples)",
            )
        ax.set_title(task)
        ax.set_xlabel("supporting-policy steps")
        ax.set_ylabel("declutter rate")
        ax.set_ylim(-0.02, 1.02)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.16), ncol=2)
        per_step = robot_seconds_per_step(runs, task, model)
        if per_step:
            top = ax.secondary_xaxis(
                "top",
                functions=(lambda s, k=per_step: s * k / 3600, lambda h, k=per_step: h * 3600 / k),
            )
            top.set_xlabel("estimated robot time (h)")
    fig.tight_layout()
    return fig


def plot_mains(runs: list[Finished], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    colour = method_colours(runs)  # the method's colour of fig5.png, a marker per task
    fig, ax = plt.subplots(figsize=(6, 4))
    by: dict[tuple[str, str], dict[int, list[float]]] = defaultdict(lambda: defaultdict(list))
    for r in runs:
        if r.kind == "main":
            key = (label(r.done["run"]), r.done["run"]["task"])
            for p in r.curve:
                by[key][int(p["main_step"])].append(float(p["success_rate"]))
    markers = {task: "osD^v"[k % 5] for k, task in enumerate(sorted({t for _, t in by}))}
    for (name, task), points in sorted(by.items()):
        steps = sorted(points)
        mean = [statistics.fmean(points[s]) for s in steps]
        sd = [_mean_sd(points[s])[1] for s in steps]
        ax.plot(steps, mean, marker=markers[task], color=colour[name], label=f"{name} ({task})")
        lo, hi = [m - s for m, s in zip(mean, sd)], [m + s for m, s in zip(mean, sd)]
        ax.fill_between(steps, lo, hi, color=colour[name], alpha=0.15)
    ax.set_xlabel("main-policy steps (picks)")
    ax.set_ylabel("greedy success, reachable scenes")
    ax.set_ylim(-0.02, 1.02)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def markdown(rows: list[dict]) -> str:
    if not rows:
        return ""
    keys = list(rows[0])
    lines = ["| " + " | ".join(keys) + " |", "|" + "---|" * len(keys)]
    for r in rows:
        lines.append("| " + " | ".join("-" if r[k] is None else str(r[k]) for k in keys) + " |")
    return "\n".join(lines)


def write_report(root: Path, out: Path | None = None, cell_file: Path | None = None) -> dict:
    """The figures and tables into `out` (default SWEEP_DIR/report); returns their paths
    and the tables."""
    runs = finished_runs(root)
    out = Path(out or Path(root) / "report")
    out.mkdir(parents=True, exist_ok=True)
    if all(r.kind == "product" for r in runs):
        return write_reliability(runs, out)
    model = MotionModel() if cell_file is None else MotionModel.from_cell_file(cell_file)
    finals, mains = final_table(runs), steps_to_90(runs)
    if finals:
        with (out / "final.csv").open("w", newline="") as f:
            writer = csv.DictWriter(f, list(finals[0]))
            writer.writeheader()
            writer.writerows(finals)
        plot_fig5(runs, out / "fig5.png", model)
    if any(r.kind == "main" for r in runs):
        plot_mains(runs, out / "main.png")
    text = (
        "## Final declutter rates\n\n"
        + markdown(finals)
        + "\n\n## Main policies: steps to 90 % of the final success (per seed)\n\n"
        + markdown(mains)
        + "\n"
    )
    (out / "final.md").write_text(text)
    tasks = sorted({r["task"] for r in finals})
    seconds = {t: robot_seconds_per_step(runs, t, model) for t in tasks}
    return {
        "runs": len(runs),
        "final": finals,
        "mains": mains,
        "robot_seconds_per_support_step": {
            t: None if s is None or math.isnan(s) else round(s, 1) for t, s in seconds.items()
        },
        "files": sorted(str(p) for p in out.iterdir()),
    }


def write_reliability(runs: list[Finished], out: Path) -> dict:
    """A product sweep's tables: every seed, then each task's means and targets' figures."""
    from app.domains.tasks import TASKS
    from app.experiments import reliability

    order = list(TASKS)
    records = sorted(
        (r.done["record"] for r in runs), key=lambda r: (order.index(r["task"]), r["seed"])
    )
    by_task = reliability.summary(records)
    rows = []
    for r in records:
        if "refused" in r:
            rows.append({"task": r["task"], "seed": r["seed"], "refused": r["refused"]})
            continue
        ms, me, p = r["eval"]["M-S-Equi"], r["eval"]["M-Equi"], r["production"]
        rows.append(
            {
                "task": r["task"],
                "seed": r["seed"],
                "m_equi": me["rate"],
                "m_s_equi": ms["rate"],
                "m_s_equi_ci_lo": ms["ci95"][0],
                "m_s_equi_ci_hi": ms["ci95"][1],
                "run_scene_success": p.get("scene_success"),
                "run_pick_success": p["pick_success"],
                "run_support_actions_per_pick": p["support_actions_per_pick"],
                "stage1_picks": r["stages"]["main"]["step"],
                "stage2_steps": r["stages"]["support"]["step"],
                "robot_h_stage1": r["stages"]["main"]["robot_hours"],
                "robot_h_stage2": r["stages"]["support"]["robot_hours"],
                "train_wall_h": r["train_wall_h"],
                "refused": "",
            }
        )
    fields = list(next((row for row in rows if not row.get("refused")), rows[0]))
    with (out / "final.csv").open("w", newline="") as f:
        writer = csv.DictWriter(f, fields, restval="")
        writer.writeheader()
        writer.writerows(rows)
    tasks = [
        "| task | seeds | M-Equi | M-S-Equi | x M-Equi | lowest seed (M-S-Equi) | run: picks "
        "| robot h | stage 1 median | refused |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for task, t in by_task.items():
        ok = [r for r in records if r["task"] == task and "refused" not in r]
        low = min(ok, key=lambda r: r["eval"]["M-S-Equi"]["rate"]) if ok else None
        tasks.append(
            f"| {task} | {len(t['seeds'])} | {t.get('M-Equi', '-')} | {t.get('M-S-Equi', '-')} "
            f"| {t.get('ratio', '-')} | "
            + ("-" if low is None else f"{low['eval']['M-S-Equi']['rate']:.2f} (s{low['seed']})")
            + f" | {t.get('production_pick_success', '-')} | {t.get('robot_hours', '-')} "
            f"| {t.get('stage1_picks_median', '-')} | "
            + ", ".join(str(s) for s in t.get("refused", []))
            + " |"
        )
    text = (
        "## Every seed\n\n"
        + reliability.markdown(records)
        + "\n\n## Each task (means over its seeds)\n\n"
        + "\n".join(tasks)
        + "\n"
    )
    (out / "final.md").write_text(text)
    summary = {"tasks": by_task, "runs": records}
    (out / "reliability.json").write_text(json.dumps(summary, indent=1) + "\n")
    return {
        "runs": len(runs),
        "final": rows,
        "tasks": by_task,
        "files": sorted(str(p) for p in out.iterdir()),
    }
