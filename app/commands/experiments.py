"""`symrl-robot sweep` (tasks x methods x seeds as Ray tasks) and `symrl-robot report`
(Fig. 5 and the tables from a sweep's directory)."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import typer

from app.commands.common import out, say
from app.experiments.manifest import Manifest, SweepError, expand, is_done, read_manifest
from app.experiments.sweep import run_sweep


def _names(text: str | None) -> tuple[str, ...] | None:
    return None if text is None else tuple(t.strip() for t in text.split(",") if t.strip())


def sweep(
    manifest_file: Path | None = typer.Argument(
        None,
        help="MANIFEST.toml (its keys: app/experiments/sweep.py's Manifest); flags override it",
    ),
    results: Path = typer.Option(
        ..., help="the sweep's directory (on a cluster: a filesystem every node shares)"
    ),
    tasks: str | None = typer.Option(None, help="comma-separated, e.g. block-pick,block-push"),
    methods: str | None = typer.Option(None, help="comma-separated, e.g. m-equi,m-s-equi"),
    seeds: str | None = typer.Option(None, help="comma-separated, e.g. 0,1,2"),
    main_steps: int | None = typer.Option(None, min=1, help="default: each task's"),
    support_steps: int | None = typer.Option(None, min=1),
    eval_episodes: int | None = typer.Option(None, min=1, help="scenes per curve point"),
    action_masks: str | None = typer.Option(None, help="engineered (default) | paper"),
    address: str | None = typer.Option(
        None, help="a Ray cluster's address (default: Ray on this machine)"
    ),
    dry_run: bool = typer.Option(False, "--dry-run", help="list the runs, run nothing"),
) -> None:
    """Run a sweep of tasks x methods x seeds; finished runs are kept, the rest (re)run."""
    given = {
        "tasks": _names(tasks),
        "methods": _names(methods),
        "main_steps": main_steps,
        "support_steps": support_steps,
        "eval_episodes": eval_episodes,
        "action_masks": action_masks,
    }
    if seeds is not None:
        try:
            given["seeds"] = tuple(int(s) for s in _names(seeds))
        except ValueError:
            raise SweepError(f"--seeds takes comma-separated integers, not {seeds!r}") from None
    given = {k: v for k, v in given.items() if v is not None}
    try:
        if manifest_file is not None:
            manifest = replace(read_manifest(manifest_file), **given)
        else:
            manifest = Manifest(**given)
    except (TypeError, ValueError) as exc:
        missing = "tasks and --methods" if "required" in str(exc) or "missing" in str(exc) else ""
        raise SweepError(
            f"a sweep needs --{missing}" if missing else f"bad sweep settings: {exc}"
        ) from None
    runs = expand(manifest)
    done = [r for r in runs if is_done(results, r, manifest)]
    say(f"{len(runs)} runs in {results} ({len(done)} already done)")
    if dry_run:
        for r in runs:
            after = f"  after {r.needs}" if r.needs else ""
            say(f"  {'done ' if r in done else 'to do'}  {r.id}  [{r.kind}]{after}")
        return

    def on_done(run, result) -> None:
        final = result["final"]
        if final.get("refused"):
            say(f"done {run.id}: refused by the gate ({final['refused']})")
            return
        rate = final.get("declutter_rate", final.get("success_rate"))
        say(f"done {run.id}: {float(rate):.2f} at its last point, {result['wall_s']:.0f} s")

    run_sweep(manifest, results, address, on_done)
    say(f"all {len(runs)} runs done; the figures: symrl-robot report {results}")


def report(
    sweep_dir: Path = typer.Argument(..., help="a directory `symrl-robot sweep` wrote"),
    out_dir: Path | None = typer.Option(None, "--out", help="default: SWEEP_DIR/report"),
    cell: Path | None = typer.Option(
        None, help="the real cell's file: its speeds for the robot-time axis (default: UR5e's)"
    ),
    as_json: bool = typer.Option(False, "--json", help="print one JSON object"),
) -> None:
    """The paper's Figure 5 from a sweep: declutter rate against supporting steps per task
    (robot time on a second axis), the main policies' curves, the final rates as CSV and
    markdown."""
    from app.experiments.report import write_report

    if not sweep_dir.is_dir():
        raise SweepError(f"{sweep_dir} is not a sweep directory")
    summary = write_report(sweep_dir, out_dir, cell)
    if as_json:
        print(json.dumps(summary))
        return
    out.print((Path(out_dir or sweep_dir / "report") / "final.md").read_text(), markup=False)
    say("files: " + ", ".join(summary["files"]))
