"""The wall time a sweep manifest would take, from the run times of sweeps already finished.

    python scripts/sweep_estimate.py sweeps/fig5.toml --from runs/sweep-tp runs/sweep-bpm

Each finished run's curve.csv gives its evaluation time (its first point: nothing trained
yet) and so its training time per step; a manifest's run is then priced at its own steps
and evaluation points. Rates come from runs of the same task, kind and method (a main's
task: its main group's), measured as they ran, that is with the machine shared by as many
runs at once as it had cores. The wall time is the larger of the total over --slots runs at
once and the longest chain (a main, then its longest dependent run). Prints one JSON object;
a run whose task, kind and method were not measured borrows another task's or method's
rate (listed, with the source); one with none is listed under "unmeasured" and left out.
"""

from __future__ import annotations

import argparse
import csv
import json
import statistics
import sys
from collections import defaultdict
from dataclasses import replace
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from app.domains.tasks import get_task  # noqa: E402
from app.experiments.manifest import CURVE, DONE, Manifest, SweepRun, expand, read_manifest  # noqa: E402
from app.training.parallel import budget  # noqa: E402


def _steps_and_points(run: SweepRun, manifest: Manifest) -> tuple[int, int, int]:
    """(training steps, evaluation points, scenes per point) of a run under a manifest."""
    task = get_task(run.task)
    if run.kind == "main":
        steps = manifest.steps_of(task)
        return steps, 1 + -(-steps // manifest.main_eval_every), manifest.eval_episodes
    if run.kind == "support":
        steps = manifest.support_budget
        return steps, 1 + -(-steps // manifest.support_eval_every), manifest.eval_episodes
    if run.kind == "parallel":  # both policies learn; one evaluation, of its last weights
        return budget(manifest.steps_of(task), manifest.support_budget), 1, manifest.eval_episodes
    return 0, 1, manifest.eval_episodes  # alone: one evaluation


def measured_rates(roots: list[Path]) -> dict[tuple, dict[str, float]]:
    """Seconds per training step and per evaluation scene, medians over the finished runs."""
    samples: dict[tuple, dict[str, list[float]]] = defaultdict(lambda: defaultdict(list))
    for root in roots:
        manifest = Manifest(**_manifest_fields(root))
        for marker in Path(root).rglob(DONE):
            done = json.loads(marker.read_text())
            run = SweepRun(**done["run"])
            with (marker.parent / CURVE).open() as f:
                curve = list(csv.DictReader(f))
            steps, _, scenes = _steps_and_points(run, manifest)
            key = (run.kind, run.task, run.method)
            if run.kind == "parallel":  # its one final evaluation counted in its step rate
                samples[key]["step_s"].append(done["wall_s"] / max(steps, 1))
                continue
            eval_s = float(curve[0]["wall_s"])
            samples[key]["scene_s"].append(eval_s / scenes)
            if steps:
                train_s = done["wall_s"] - eval_s * len(curve)
                samples[key]["step_s"].append(max(train_s, 0.0) / steps)
    return {k: {n: statistics.median(v) for n, v in s.items()} for k, s in samples.items()}


def _manifest_fields(root: Path) -> dict:
    fields = json.loads((Path(root) / "manifest.json").read_text())
    return {k: tuple(v) if isinstance(v, list) else v for k, v in fields.items()}


def _rate(rates: dict, run: SweepRun) -> tuple[dict | None, tuple | None]:
    """The run's own rate; else the same kind and method on another task; else another
    method of the same kind on the same task (M-S-Equi-Scene does M-S-Equi's work)."""
    own = (run.kind, run.task, run.method)
    candidates = [own]
    candidates += sorted(k for k in rates if k[0] == run.kind and k[2] == run.method)
    candidates += sorted(k for k in rates if k[0] == run.kind and k[1] == run.task)
    for key in candidates:
        if key in rates:
            return rates[key], key
    return None, None


def estimate(manifest: Manifest, rates: dict, slots: int) -> dict:
    runs, seconds, unmeasured, borrowed = expand(manifest), {}, [], []
    for run in runs:
        rate, source = _rate(rates, run)
        if rate is None:
            unmeasured.append(run.id)
            continue
        if source != (run.kind, run.task, run.method):
            borrowed.append(f"{run.id} <- {' '.join(source)}")
        steps, points, scenes = _steps_and_points(run, manifest)
        seconds[run.id] = steps * rate.get("step_s", 0.0) + points * scenes * rate.get(
            "scene_s", 0.0
        )
    chains = [
        seconds[r.id] + max((seconds.get(d.id, 0.0) for d in runs if d.needs == r.id), default=0)
        for r in runs
        if r.kind in ("main", "parallel") and r.id in seconds
    ]
    total = sum(seconds.values())
    wall = max(total / slots, max(chains, default=0.0))
    by_kind: dict[str, float] = defaultdict(float)
    for run in runs:
        by_kind[f"{run.task} {run.kind} {run.method}"] += seconds.get(run.id, 0.0) / 3600
    return {
        "runs": len(runs),
        "priced": len(seconds),
        "run_hours": round(total / 3600, 2),
        "slots": slots,
        "wall_hours": round(wall / 3600, 2),
        "longest_chain_hours": round(max(chains, default=0.0) / 3600, 2),
        "hours_by_task_kind_method": {k: round(v, 2) for k, v in sorted(by_kind.items())},
        "priced_from_another_task_or_method": borrowed,
        "unmeasured": unmeasured,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("manifest", type=Path)
    parser.add_argument("--from", dest="roots", type=Path, nargs="+", required=True)
    parser.add_argument("--slots", type=int, default=2, help="runs at once (default: 2 cores)")
    parser.add_argument("--tasks", help="comma-separated: the manifest's tasks narrowed to these")
    args = parser.parse_args()
    rates = measured_rates(args.roots)
    manifest = read_manifest(args.manifest)
    if args.tasks:
        manifest = replace(manifest, tasks=tuple(args.tasks.split(",")))
    out = estimate(manifest, rates, args.slots)
    out["rates"] = {" ".join(k): {n: round(v, 3) for n, v in r.items()} for k, r in rates.items()}
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
