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
it is removed and run again. Dependencies are Ray object refs, so a supporting run starts
only once its main run has finished, on whichever machine of the cluster.
"""

from __future__ import annotations

import csv
import json
import math
import os
import shutil
import time
import tomllib
from collections.abc import Callable
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

from app.domains.methods import METHODS, Method, get_method
from app.domains.tasks import TASKS, TaskSpec, get_task
from app.session.memory import give_back_large_blocks
from app.storage.runs import atomic_write
from robot.strict_config import build, strict_model, validate

DONE = "done.json"
CURVE = "curve.csv"


class SweepError(Exception):
    """A manifest or a sweep directory that cannot be run as asked."""


@dataclass(frozen=True)
class Manifest:
    """What to sweep (MANIFEST.toml, or `sweep`'s flags)."""

    tasks: tuple[str, ...]
    methods: tuple[str, ...]
    seeds: tuple[int, ...] = (0, 1, 2)
    main_steps: int | None = None  # None: each task's (`symrl-robot tasks`); product: a cap
    support_steps: int | None = None  # None: 300; product: a cap, None: train's default
    main_eval_every: int = 250
    support_eval_every: int = 100
    eval_episodes: int = 30  # scenes per curve point
    placement: str = "any"  # "split": half hard, half easy evaluation scenes
    device: str = "cpu"  # each run's --device
    net: str = "small"
    action_masks: str = "engineered"  # or "paper" (app.domains.tasks.PAPER_MASKS)
    cpus_per_run: float = 1.0
    gpus_per_run: float = 0.0  # a fraction of a GPU per run, where the cluster has GPUs
    product: bool = False  # through train, eval and run (app/experiments/reliability.py)
    records: str | None = None  # product: the compact records' directory (committed)
    gate: bool = True  # product: train's gate (off only for tiny demo sweeps)

    def __post_init__(self) -> None:
        for name in self.tasks:
            if name not in TASKS:
                raise ValueError(f"unknown task {name!r}; choose from: {', '.join(TASKS)}")
        for name in self.methods:
            if name not in METHODS:
                raise ValueError(f"unknown method {name!r}; choose from: {', '.join(METHODS)}")
        if not (self.tasks and self.methods and self.seeds):
            raise ValueError("a sweep needs at least one task, method and seed")
        if self.action_masks not in ("engineered", "paper"):
            raise ValueError(f"action_masks must be engineered or paper, not {self.action_masks!r}")
        if self.placement not in ("any", "split"):
            raise ValueError(f"placement must be any or split, got {self.placement!r}")
        for name in ("main_eval_every", "support_eval_every", "eval_episodes"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1")
        if self.support_steps is not None and self.support_steps < 1:
            raise ValueError("support_steps must be >= 1")
        if self.product and set(self.methods) != {"m-equi", "m-s-equi"}:
            raise ValueError(
                "a product sweep trains M-S-Equi and evaluates M-Equi beside it: "
                'methods = ["m-equi", "m-s-equi"]'
            )
        if self.main_steps is not None and self.main_steps < 1:
            raise ValueError("main_steps must be >= 1")

    def steps_of(self, task: TaskSpec) -> int:
        return task.main_steps if self.main_steps is None else self.main_steps

    @property
    def support_budget(self) -> int:
        """A curve sweep's supporting steps."""
        return 300 if self.support_steps is None else self.support_steps

    def record_path(self, run: SweepRun) -> Path | None:
        """A product run's compact record (None: not a product run, or no records kept)."""
        if run.kind != "product" or self.records is None:
            return None
        return Path(self.records) / f"{run.task}-s{run.seed}.json"


_MANIFEST = strict_model(Manifest)


def read_manifest(path: Path) -> Manifest:
    try:
        raw = tomllib.loads(Path(path).read_text())
        return build(Manifest, validate(_MANIFEST, raw, str(path)))
    except FileNotFoundError:
        raise SweepError(f"no manifest {path}") from None
    except (tomllib.TOMLDecodeError, ValueError) as exc:
        raise SweepError(f"{path} is malformed: {str(exc).removeprefix(f'{path}: ')}") from None


@dataclass(frozen=True)
class SweepRun:
    id: str  # stable: the same manifest gives the same ids and directories
    kind: str  # "main" | "support" | "alone" | "parallel"
    task: str  # a main run's: the first task in TASKS whose main policy it is
    method: str  # a main run's: the single-policy method whose main it trains
    seed: int
    needs: str | None = None  # the main run's id
    # the action masks a supporting or alone run acts under; a main run learns the same
    # way under both (its grasps' only mask is the height threshold while it learns)
    action_masks: str = "engineered"

    @property
    def path(self) -> str:
        return self.id


def _main_group(task: TaskSpec) -> str:
    """Tasks with the same main policy and scenes share one."""
    return next(t.name for t in TASKS.values() if (t.main, t.scene) == (task.main, task.scene))


def expand(manifest: Manifest) -> list[SweepRun]:
    """Every run of the sweep, each main run before the runs that need it."""
    mains: dict[str, SweepRun] = {}
    others: list[SweepRun] = []
    if manifest.product:
        return [
            SweepRun(f"runs/{task}/product/s{seed}", "product", task, "m-s-equi", seed)
            for task in manifest.tasks
            for seed in manifest.seeds
        ]
    for seed in manifest.seeds:
        for task_name in manifest.tasks:
            task = get_task(task_name)
            for method_name in manifest.methods:
                method = get_method(method_name)
                masks = manifest.action_masks
                name = method.name + ("" if masks == "engineered" else f"-{masks}-masks")
                run_id = f"runs/{task.name}/{name}/s{seed}"
                if method.parallel:  # no main to wait for: it learns its own
                    others.append(
                        SweepRun(run_id, "parallel", task.name, method.name, seed, None, masks)
                    )
                    continue
                main_method = method.main_label.lower()
                steps = manifest.steps_of(task)
                group = _main_group(task)
                main_id = f"mains/{group}/{main_method}-{steps}/s{seed}"
                mains.setdefault(main_id, SweepRun(main_id, "main", group, main_method, seed))
                kind = "support" if method.support else "alone"
                others.append(SweepRun(run_id, kind, task.name, method.name, seed, main_id, masks))
    return list(mains.values()) + others


def is_done(root: Path, run: SweepRun, manifest: Manifest | None = None) -> bool:
    """Its directory is marked done, or (a product run) its compact record is kept."""
    record = None if manifest is None else manifest.record_path(run)
    return (root / run.path / DONE).is_file() or (record is not None and record.is_file())


def read_done(root: Path, run: SweepRun) -> dict[str, Any]:
    return json.loads((root / run.path / DONE).read_text())


# -- one run ------------------------------------------------------------------------------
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
        kinds = {
            "main": _train_main,
            "support": _train_support,
            "alone": _main_alone,
            "parallel": _train_parallel,
        }
        rows, extra = kinds[run.kind](run, manifest, base), {}
    return _mark_done(run, path, started, rows, extra)


def _mark_done(run: SweepRun, path: Path, started: float, rows: list[dict], extra: dict) -> dict:
    """curve.csv, the plots complete, then done.json: the run is finished."""
    path.mkdir(parents=True, exist_ok=True)
    with (path / CURVE).open("w", newline="") as f:
        writer = csv.DictWriter(f, list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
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


def _config(run: SweepRun, manifest: Manifest, method: Method, main_agent=None, **fields):
    """The run's config.toml: `train`'s for this method, task and size; `main_agent`: the
    frozen main policy's own agent config (its run's)."""
    from app.domains.tasks import agent_config, support_agent_config
    from app.storage.runs import RunConfig
    from learning.networks import sized

    task = get_task(run.task)

    def agent(config):
        return method.agent(replace(config, net=sized(config.net, manifest.net)))

    return RunConfig(
        task=task.name,
        seed=run.seed,
        method=method.name,
        support_reward=method.support_reward,
        net=manifest.net,
        action_masks=manifest.action_masks,
        agent=main_agent or agent(agent_config(task.main, masks=manifest.action_masks)),
        support_agent=agent(support_agent_config(task.support, manifest.action_masks)),
        **fields,
    )


def _device(manifest: Manifest):
    from learning.device import resolve_device

    return resolve_device(manifest.device)


def _train_main(run: SweepRun, manifest: Manifest, root: Path) -> list[dict]:
    from app.domains.backends import make_cell
    from app.experiments.curves import main_point
    from app.storage.runs import RunDir
    from app.training.supervisor import MainPolicyTrainer
    from learning.agent import ASRAgent
    from robot.workspace import Workspace

    task = get_task(run.task)
    steps = manifest.steps_of(task)
    config = _config(run, manifest, get_method(run.method), stages=("main",), steps=steps)
    directory = RunDir.create(root / run.path, config)
    cell = make_cell("sim", Workspace(), task, run.seed)
    agent = ASRAgent(config.agent, seed=run.seed, device=_device(manifest))
    trainer = MainPolicyTrainer(config, task, cell, agent, directory)
    rows, t0 = [], time.perf_counter()

    def point(step: int) -> None:
        trainer.learner.drain()  # the policy of this step, its owed updates done
        result = main_point(agent, task, run.seed, manifest.eval_episodes)
        lo, hi = result.wilson()
        rows.append(
            {
                "kind": "main",
                "task": task.name,
                "method": run.method,
                "seed": run.seed,
                "main_step": step,
                "success_rate": result.rate,
                "ci_lo": lo,
                "ci_hi": hi,
                "wall_s": round(time.perf_counter() - t0, 1),
            }
        )

    try:
        point(0)
        while trainer.step_count < steps:
            record = trainer.step()
            if record.step % manifest.main_eval_every == 0 or record.step == steps:
                point(record.step)
        trainer.checkpoint()
    finally:
        trainer.close()
        cell.close()
    return rows


def _main_policy(run: SweepRun, manifest: Manifest, root: Path):
    from app.domains.tasks import agent_config, with_masks
    from app.storage.runs import RunDir
    from app.training.handover import choose_main
    from learning.agent import ASRAgent

    main_run = RunDir.open(root / run.needs)
    masks = agent_config(get_task(run.task).main, masks=manifest.action_masks)
    config, device = with_masks(main_run.config().agent, masks), _device(manifest)
    handover = choose_main(main_run, config, run.seed, device)
    agent = ASRAgent(config, seed=run.seed, device=device)
    agent.load_state_dict(handover.state["agent"])
    return agent, main_run, int(handover.state["step"])


def _curve_row(run, task, result, extra, step, t0, sigma) -> dict:
    lo, hi = result.wilson()
    return {
        "kind": run.kind,
        "task": task.name,
        "method": run.method,
        "seed": run.seed,
        "support_step": step,
        "declutter_rate": result.rate,
        "ci_lo": lo,
        "ci_hi": hi,
        "successes": result.successes,
        "episodes": result.episodes,
        "support_actions": result.support_actions,
        "sigma": sigma,
        **extra,
        "wall_s": round(time.perf_counter() - t0, 1),
    }


def _main_alone(run: SweepRun, manifest: Manifest, root: Path) -> list[dict]:
    from app.experiments.curves import support_point

    task = get_task(run.task)
    main, _, _ = _main_policy(run, manifest, root)
    (root / run.path).mkdir(parents=True)
    t0 = time.perf_counter()
    result, extra = support_point(
        task,
        main,
        None,
        manifest.eval_episodes,
        run.seed,
        None,
        task.max_support_episodes,
        manifest.placement,
    )
    return [_curve_row(run, task, result, extra, 0, t0, task.sigma)]


def _train_support(run: SweepRun, manifest: Manifest, root: Path) -> list[dict]:
    from app.domains.backends import make_cell
    from app.experiments.curves import support_point
    from app.storage.runs import RunDir
    from app.training.supervisor import SupportTrainer
    from learning.agent import ASRAgent
    from robot.workspace import Workspace

    task = get_task(run.task)
    main, main_run, _ = _main_policy(run, manifest, root)
    config = _config(
        run,
        manifest,
        get_method(run.method),
        stages=("support",),
        support_steps=manifest.support_budget,
        main_agent=main.config,
        main_from=str(main_run.path.resolve()),
    )
    directory = RunDir.create(root / run.path, config)
    cell = make_cell("sim", Workspace(), task, run.seed)
    support = ASRAgent(config.support_agent, seed=run.seed + 1, device=_device(manifest))
    trainer = SupportTrainer(config, task, cell, main, support, directory)
    cap = config.support_episode_cap(task.max_support_episodes)
    sigma = config.selector_sigma(task.sigma)
    rows, t0 = [], time.perf_counter()

    def point(step: int) -> None:
        trainer.learner.drain()
        result, extra = support_point(
            task, main, support, manifest.eval_episodes, run.seed, None, cap, manifest.placement
        )
        rows.append(_curve_row(run, task, result, extra, step, t0, sigma))

    try:
        point(0)
        next_point = manifest.support_eval_every
        while trainer.step_count < manifest.support_budget:
            trainer.episode()  # whole episodes: a curve point never interrupts one
            if trainer.step_count >= min(next_point, manifest.support_budget):
                point(trainer.step_count)
                next_point += manifest.support_eval_every
        trainer.checkpoint()
    finally:
        trainer.close()
        cell.close()
    return rows


def _train_parallel(run: SweepRun, manifest: Manifest, root: Path) -> list[dict]:
    from app.domains.backends import make_cell
    from app.experiments.curves import support_point
    from app.storage.runs import RunDir
    from app.training.parallel import ParallelTrainer
    from learning.agent import ASRAgent
    from robot.workspace import Workspace

    task = get_task(run.task)
    config = _config(
        run,
        manifest,
        get_method(run.method),
        steps=manifest.steps_of(task),
        support_steps=manifest.support_budget,
    )
    directory = RunDir.create(root / run.path, config)
    cell = make_cell("sim", Workspace(), task, run.seed)
    device = _device(manifest)
    main = ASRAgent(config.agent, seed=run.seed, device=device)
    support = ASRAgent(config.support_agent, seed=run.seed + 1, device=device)
    trainer = ParallelTrainer(config, task, cell, main, support, directory)
    t0 = time.perf_counter()
    try:
        trainer.train()
        trainer.checkpoint()
    finally:
        trainer.close()
        cell.close()
    cap = config.support_episode_cap(task.max_support_episodes)
    result, extra = support_point(
        task, main, support, manifest.eval_episodes, run.seed, None, cap, manifest.placement, True
    )
    extra = {"main_steps": trainer.picker.step_count, **extra}  # its final weights, both
    return [_curve_row(run, task, result, extra, trainer.step_count, t0, math.nan)]


# -- the sweep ------------------------------------------------------------------------------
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
    results = {r.id: read_done(root, r) for r in runs if (root / r.path / DONE).is_file()}
    todo = [r for r in runs if r.id not in results]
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
