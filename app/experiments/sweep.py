"""Experiment sweeps: tasks x methods x seeds, expanded into runs with stable ids and
directories, run as Ray tasks, each finished run marked so that a rerun skips it.

A sweep's runs are of three kinds:
- `main`: trains a main policy (M-Equi's or M-Norm-Aug's) and records its learning curve
  (greedy picks on reachable scenes every `main_eval_every` steps). Tasks whose main
  policies and scenes are the same share one per seed (none today: Block-Pick's main sees
  the pixels' positions, Block-Push's does not; app/domains/tasks.py says why).
- `support`: a supporting method (M-S-*): its main run's policy frozen, the supporting
  policy trained for `support_steps`, the declutter rate every `support_eval_every` steps.
- `alone`: a single-policy method (M-*) on a task: its main run's policy alone on the
  task's scenes, once (a flat line in the report).
- `parallel`: VPG-Equi: both policies from scratch, together, for twice the primitives of
  the sequential methods (main_steps + support_steps, twice), judged once at the end.
- `product` (a manifest with `product = true`): one per task and seed, through the product's
  own commands as an operator runs them, `train` (stages that end on evidence, the gate),
  `eval` (M-Equi and M-S-Equi) and `run` (app/experiments/reliability.py). Each finished one
  also writes its compact record into the manifest's `records` directory (committed), and a
  run whose record is there is done: a sweep continues from what the repository holds.
Each is an ordinary run directory (config.toml, checkpoints, replay, metrics.csv) with
curve.csv beside it and done.json written last. A run without done.json was interrupted:
it is removed and run again. A manifest with `records` also keeps each finished curve run's
done.json and curve as one small JSON file there (committed): a later session's sweep
writes them back and runs only the rest, training a recorded main again only where a run
still to do needs its weights. Dependencies are Ray object refs, so a supporting run starts
only once its main run has finished, on whichever machine of the cluster. The manifest and
its expansion are app/experiments/manifest.py; how each kind trains, sweep_training.py.
"""

from __future__ import annotations

import csv
import json
import math
import os
import shutil
import time
from collections.abc import Callable
from dataclasses import asdict, replace
from pathlib import Path
from typing import Any

from app.experiments.manifest import (
    CURVE,
    DONE,
    Manifest,
    SweepError,
    SweepRun,
    expand,
    read_done,
    read_record,
)
from app.session.memory import give_back_large_blocks
from app.storage.runs import atomic_write


def execute(run: SweepRun, manifest: Manifest, root: str, *_needs: Any) -> dict[str, Any]:
    """Run one sweep run to its end (a Ray task; `_needs`: the results it waits for).
    A finished run is left as it is; an interrupted one is removed and run again."""
    import torch

    torch.set_num_threads(1)  # the simulator beside it (FIELD-NOTES)
    give_back_large_blocks()
    base = Path(root)
    path = base / run.path
    if (path / DONE).is_file():
        return read_done(base, run)
    started = time.time()
    if run.kind == "product":
        rows, extra = _product(run, manifest, path)
    else:
        if path.exists():
            shutil.rmtree(path)
        from app.experiments import sweep_training as trains

        kinds = {
            "main": trains.train_main,
            "support": trains.train_support,
            "alone": trains.main_alone,
            "parallel": trains.train_parallel,
        }
        rows, extra = kinds[run.kind](run, manifest, base)
    done = _mark_done(run, path, started, rows, extra)
    kept = manifest.record_path(run)
    if kept is not None and run.kind != "product":  # a product run keeps its own record
        kept.parent.mkdir(parents=True, exist_ok=True)
        atomic_write(kept, (json.dumps(done | {"curve": rows}) + "\n").encode())
    return done


def _write_curve(path: Path, rows: list[dict]) -> None:
    path.mkdir(parents=True, exist_ok=True)
    with (path / CURVE).open("w", newline="") as f:
        # every row's columns (a supporting run's last point says which checkpoint it judged)
        writer = csv.DictWriter(f, list(dict.fromkeys(k for row in rows for k in row)))
        writer.writeheader()
        writer.writerows(rows)


def restore_records(manifest: Manifest, root: Path, runs: list[SweepRun]) -> None:
    """A curve run whose compact record the repository holds, and whose directory does not:
    its curve.csv and done.json written back (no weights: a run that needs them, a main
    with dependents still to run, is trained again)."""
    for run in runs:
        kept = manifest.record_path(run)
        path = root / run.path
        if run.kind == "product" or kept is None or not kept.is_file() or (path / DONE).is_file():
            continue
        record = read_record(kept)
        if path.exists():
            shutil.rmtree(path)  # an interrupted rerun of a recorded main
        _write_curve(path, record.pop("curve"))
        atomic_write(path / DONE, (json.dumps(record, indent=1) + "\n").encode())


def _weights_needed(root: Path, runs: list[SweepRun], todo: list[SweepRun]) -> list[SweepRun]:
    """The mains restored from a record (no checkpoints) that a run still to do needs."""
    wanted = {r.needs for r in todo if r.kind in ("support", "alone")}
    return [
        r
        for r in runs
        if r.kind == "main"
        and r.id in wanted
        and (root / r.path / DONE).is_file()
        and not (root / r.path / "checkpoints").is_dir()
    ]


def _mark_done(run: SweepRun, path: Path, started: float, rows: list[dict], extra: dict) -> dict:
    """curve.csv, the plots complete, then done.json: the run is finished."""
    _write_curve(path, rows)
    done = {
        "run": asdict(run),
        "started": started,
        "finished": time.time(),
        "wall_s": round(time.time() - started, 1),
        "host": os.uname().nodename,
        "node": _ray_node(),  # which node of a Ray cluster ran it
        "final": rows[-1],
        **extra,
    }
    from app.storage.plots import plot_writer

    plot_writer().flush()  # the run's plots/ complete before it is marked done
    atomic_write(path / DONE, (json.dumps(done, indent=1) + "\n").encode())
    return done


def _product(run: SweepRun, manifest: Manifest, path: Path) -> tuple[list[dict], dict]:
    """train, eval and run (app/experiments/reliability.py); its record kept, or taken from
    the records directory when an earlier session finished it. An interrupted one continues: `train
    --resume`, and the commands whose outputs exist are skipped."""
    from app.experiments.reliability import Budgets, one_seed

    kept = manifest.record_path(run)
    if kept is not None and kept.is_file():
        record = json.loads(kept.read_text())
    else:
        budgets = Budgets(
            manifest.main_steps, manifest.support_steps, manifest.eval_episodes, manifest.gate
        )
        record = one_seed(run.task, run.seed, path, budgets)
        if kept is not None:
            kept.parent.mkdir(parents=True, exist_ok=True)
            atomic_write(kept, (json.dumps(record) + "\n").encode())
    ms = record.get("eval", {}).get("M-S-Equi", {})
    row = {
        "kind": "product",
        "task": run.task,
        "method": run.method,
        "seed": run.seed,
        "declutter_rate": ms.get("rate", math.nan),
        "refused": record.get("refused", ""),
    }
    return [row], {"record": record}


def _ray_node() -> str | None:
    try:
        import ray
    except ImportError:  # `execute` called outside a sweep
        return None
    return ray.get_runtime_context().get_node_id() if ray.is_initialized() else None


def import_ray():
    try:
        import ray
    except ImportError:
        raise SweepError(
            "sweeps run on Ray, which is not installed: pip install -e '.[sweep]'"
        ) from None
    return ray


def run_sweep(
    manifest: Manifest,
    root: Path,
    address: str | None = None,
    on_done: Callable[[SweepRun, dict], None] | None = None,
) -> dict[str, dict]:
    """Every run not yet done, as Ray tasks (mains first; each dependent run waits for its
    main's result); returns every run's done.json by id."""
    ray = import_ray()
    root = Path(root).resolve()
    if manifest.records is not None:  # relative to where the sweep starts, not a worker's cwd
        manifest = replace(manifest, records=str(Path(manifest.records).resolve()))
    root.mkdir(parents=True, exist_ok=True)
    atomic_write(root / "manifest.json", json.dumps(asdict(manifest), indent=1).encode())
    runs = expand(manifest)
    restore_records(manifest, root, runs)
    results = {r.id: read_done(root, r) for r in runs if (root / r.path / DONE).is_file()}
    todo = [r for r in runs if r.id not in results]
    for again in _weights_needed(root, runs, todo):  # trained again: its record is replaced
        (root / again.path / DONE).unlink()
        del results[again.id]
        todo.insert(0, again)
    if not todo:
        return results
    if not ray.is_initialized():
        if address is None:
            ray.init(include_dashboard=False, log_to_driver=False, configure_logging=False)
        else:
            ray.init(address=address, log_to_driver=False, configure_logging=False)
    task = ray.remote(execute).options(
        num_cpus=manifest.cpus_per_run, num_gpus=manifest.gpus_per_run, max_retries=0
    )
    refs: dict[str, Any] = {}
    for run in todo:  # mains come first in `expand`
        needs = [refs[run.needs]] if run.needs in refs else []
        refs[run.id] = task.remote(run, manifest, str(root), *needs)
    by_ref = {ref: run for run, ref in zip(todo, refs.values())}
    pending = list(by_ref)
    errors = []
    while pending:
        ready, pending = ray.wait(pending, num_returns=1)
        run = by_ref[ready[0]]
        try:
            results[run.id] = ray.get(ready[0])
        except Exception as exc:  # a failed run: the others go on; said at the end
            errors.append(f"{run.id}: {type(exc).__name__}: {str(exc).splitlines()[-1]}")
            continue
        if on_done is not None:
            on_done(run, results[run.id])
    if errors:
        raise SweepError(f"{len(errors)} run(s) failed ({'; '.join(errors)}); rerun to retry")
    return results
