"""`symrl-robot eval`: the declutter rates of a run's trained policies (M-Equi, M-S-Equi) on
the same scenes; `run` (production) is app/commands/production.py."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import typer

from app.commands.common import (
    cell_options,
    device_option,
    out,
    write_json,
)
from app.commands.policy_session import ConsoleOptions, load_trained, run_session
from app.domains.backends import BACKENDS, get_backend, make_cell
from app.domains.tasks import get_task
from app.storage.runs import RunDir, RunError
from app.training.builder import check_sigma
from learning.device import describe, resolve_device
from robot.placement import PLACEMENTS
from robot.workspace import Workspace


@dataclass(frozen=True)
class EvalOptions:
    """`eval`'s options (None: the run's or the task's default)."""

    run_dir: Path
    episodes: int = 50
    max_actions: int | None = None
    seed: int | None = None  # the scenes' seed; None: the run's + 10000
    placement: str | None = None
    sigma: float | None = None
    backend: str | None = None
    cell: Path | None = None
    view: ConsoleOptions = ConsoleOptions()
    console_asked: bool | None = None  # --console/--no-console as given (None: on a real cell)
    speed_scale: float = 1.0
    as_json: bool = False
    device: str = "auto"


def evaluate_cmd(
    run_dir: Path = typer.Argument(..., help="a run directory made by `train`"),
    episodes: int = typer.Option(50, min=1),
    max_actions: int | None = typer.Option(
        None,
        min=1,
        help="cap on an episode's primitives: the supporting ones and the main "
        "policy's one pick (default: room for the run's supporting episodes, each of up to 3 "
        "pre-primitive tries and an action, then the pick: 13 for 3)",
    ),
    seed: int | None = typer.Option(None, help="scene seed (default: the run's seed + 10000)"),
    placement: str | None = typer.Option(
        None,
        help="sim only: any | reachable | unreachable placements, or split: half the "
        "episodes unreachable (Targeted-Pick: buried), half reachable, reported each and as "
        "their even mix",
    ),
    sigma: float | None = typer.Option(
        None, help="the selector's threshold (default: the run's, else the task's)"
    ),
    backend: str | None = typer.Option(
        None, help=f"where to evaluate (default: where the run trained): {', '.join(BACKENDS)}"
    ),
    cell: Path | None = typer.Option(None, help="the real cell's file (--backend ur5e)"),
    console: bool | None = typer.Option(
        None, "--console/--no-console", help="the viser console (default: on a real cell)"
    ),
    operator: str | None = typer.Option(None, help="who sets up scenes: auto | console"),
    host: str = typer.Option("127.0.0.1", help="console address"),
    port: int = typer.Option(8080, min=1, max=65535, help="console port"),
    token: str | None = typer.Option(
        None, help="the console's access token (default: a random one when --host is not loopback)"
    ),
    speed_scale: float = typer.Option(1.0, help="real cell: fraction of the move speeds"),
    as_json: bool = typer.Option(False, "--json", help="print one JSON object"),
    device: str = device_option(),
) -> None:
    """Declutter rate of M-Equi (main only) and, once trained, M-S-Equi (main + support),
    in the sim or on the real cell; the results go to RUN_DIR/eval-*.json."""
    evaluate_run(
        EvalOptions(
            run_dir=run_dir,
            episodes=episodes,
            max_actions=max_actions,
            seed=seed,
            placement=placement,
            sigma=sigma,
            backend=backend,
            cell=cell,
            view=ConsoleOptions(console is not False, operator, host, port, token),
            console_asked=console,
            speed_scale=speed_scale,
            as_json=as_json,
            device=device,
        )
    )


def evaluate_run(o: EvalOptions) -> None:
    """`eval` once its options are parsed."""
    from app.session.policy_stages import EvalStage
    from app.training.declutter import EvalResult, action_cap, evaluate, evaluate_split

    run_dir, episodes, placement, sigma, seed = o.run_dir, o.episodes, o.placement, o.sigma, o.seed
    check_sigma(sigma)
    where = resolve_device(o.device)
    if placement is not None and placement not in (*PLACEMENTS, "split"):
        raise RunError(
            f"unknown placement {placement!r}; choose one of: {', '.join((*PLACEMENTS, 'split'))}"
        )
    run = RunDir.open(run_dir)
    config = run.config()
    spec = get_task(config.task)
    name, options = cell_options(config, o.backend, o.cell)
    real = get_backend(name).needs_cell_file
    if real and placement is not None:
        raise RunError("--placement is for the sim: on a real cell the operator sets the scenes up")
    sigma = run.trained_sigma(spec.sigma) if sigma is None else sigma
    method = config.the_method()  # its labels: M-Equi and M-S-Equi, M-Norm-Aug and ...
    trained = load_trained(run, where)
    main_agent, main_step = trained.main, trained.main_step
    support, support_step = trained.support, trained.support_step
    if placement is not None and placement != "split":
        options["placement"] = placement
    if spec.eval_objects != "train" and not real:
        options["objects"] = spec.eval_objects
    scene_seed = config.seed + 10_000 if seed is None else seed
    cap = config.support_episode_cap(spec.max_support_episodes)
    max_actions = o.max_actions or action_cap(cap, config.max_pre_attempts)
    summary = {
        "run_dir": str(run.path),
        "task": spec.name,
        "backend": name,
        "episodes": episodes,
        "placement": placement or "any",
        "max_actions": max_actions,
        "sigma": sigma,
        "max_support_episodes": cap,
        "seed": scene_seed,
        "main_checkpoint_step": main_step,
        "device": describe(where),
    }
    summary["method"] = method.name
    agents = {method.main_label: None} | ({method.label: support} if support is not None else {})
    # (VPG-Equi's two labels are one: its policies act together, there is no main alone)

    def cell_for(kind: str | None):
        chosen = options if kind is None else options | {"placement": kind}
        return make_cell(name, Workspace(), spec, scene_seed, chosen, o.speed_scale)

    def described(result) -> dict:
        lo, hi = result.wilson()
        return {
            "declutter_rate": result.rate,
            "ci95": [lo, hi],
            "successes": result.successes,
            "episodes": result.episodes,
            "support_actions_per_episode": result.support_actions / result.episodes,
        } | ({"bins": result.bins, "objects": result.episodes} if result.bins else {})

    settings = dict(
        max_actions=max_actions,
        seed=scene_seed,
        max_support_episodes=cap,
        sigma=sigma,
        max_pre_attempts=config.max_pre_attempts,
        compare_values=method.compares_values,
    )
    if real or o.console_asked:  # a session: the operator's prompts, the console, stop and faults
        the_cell = cell_for(None)
        try:
            stages = [
                EvalStage(
                    label,
                    episodes,
                    max_actions,
                    task=spec,
                    cell=the_cell,
                    main=main_agent,
                    support=sup,
                    sigma=sigma,
                    max_support_episodes=cap,
                    max_pre_attempts=config.max_pre_attempts,
                    seed=scene_seed,
                    compare_values=method.compares_values,
                )
                for label, sup in agents.items()
            ]
            totals = {stage.stage: episodes for stage in stages}
            run_session(the_cell, stages, spec.name, sigma, o.view, name, totals)
        finally:
            the_cell.close()
        for stage in stages:
            if stage.result is None:
                raise RunError(f"evaluation stopped before {stage.name} finished; nothing written")
            summary[stage.name] = described(stage.result)
    else:
        for label, sup in agents.items():
            # the same scenes for both: the cell is rebuilt from the same seed
            with out.status(f"evaluating {label} on {episodes} scenes", spinner="dots"):
                if placement == "split":
                    split = evaluate_split(spec, cell_for, main_agent, sup, episodes, **settings)
                    summary[label] = described(split) | {
                        "by_placement": {p: described(r) for p, r in split.parts.items()}
                    }
                    continue
                the_cell = cell_for(None)
                try:
                    result: EvalResult = evaluate(
                        spec, the_cell, main_agent, sup, episodes, **settings
                    )
                finally:
                    the_cell.close()
            summary[label] = described(result)
    if support is not None:
        summary["support_checkpoint_step"] = support_step
        best, _ = run.load_best("support")
        summary["support_checkpoint"] = (
            f"best by stage 2's evidence ({best['evidence']})"
            if best is not None and int(best["step"]) == support_step
            else "newest"
        )
        if method.main_label != method.label:
            base = summary[method.main_label]["declutter_rate"]
            summary["ratio"] = summary[method.label]["declutter_rate"] / base if base else None
    stem = ("eval" if name == "sim" else f"eval-{name}") + f"-{placement or 'any'}-{scene_seed}"
    written = write_json(run.path, stem, summary)
    if o.as_json:
        print(json.dumps(summary))
        return
    for label in agents:
        r = summary[label]
        parts = r.get("by_placement", {})
        # a bin-clearing task counts objects (EvalResult.episodes), not bins
        count = "an even mix" if parts else f"{r['successes']}/{r['episodes']}"
        if r.get("bins"):
            count += f" objects in {r['bins']} bins"
        out.print(
            f"{spec.name} {label:8s}: declutter {count} = {r['declutter_rate']:.2f} "
            f"(95 % CI {r['ci95'][0]:.2f}-{r['ci95'][1]:.2f}), "
            f"{r['support_actions_per_episode']:.1f} supporting actions per episode"
            + "".join(
                f"; {p} {q['successes']}/{q['episodes']} = {q['declutter_rate']:.2f}"
                for p, q in parts.items()
            ),
            highlight=False,
            markup=False,
        )
    out.print(f"results: {written}", highlight=False, soft_wrap=True, markup=False)
