"""A sweep's manifest (tasks x methods x seeds, budgets, resources; read strictly) and its
expansion into runs with stable ids and directories, and which of them are done
(done.json). app/experiments/sweep.py runs them.
"""

from __future__ import annotations

import json
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from app.domains.methods import METHODS, get_method
from app.domains.tasks import TASKS, TaskSpec, get_task
from strict_toml import build, strict_model, validate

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
    records: str | None = None  # the finished runs' compact records' directory (committed)
    # stages end on evidence (main_steps and support_steps become caps, sigma from each
    # main's own picks), a supporting run is judged on the checkpoint `eval` loads, and
    # VPG-Equi's budget is twice what the task's M-S-Equi used (app/experiments/sweep_training.py)
    evidence: bool = False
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
        """A finished run's compact record (None: no records kept): a product run's
        (app/experiments/reliability.py), or a curve run's done.json with its curve."""
        if self.records is None:
            return None
        if run.kind == "product":
            return Path(self.records) / f"{run.task}-s{run.seed}.json"
        return Path(self.records) / f"{run.id.replace('/', '-')}.json"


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
    parallel: list[SweepRun] = []  # last: with evidence, each waits for its M-S-Equi run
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
                    budget_from = run_id.replace(f"/{method.name}", "/m-s-equi", 1)
                    wait = manifest.evidence and "m-s-equi" in manifest.methods
                    parallel.append(
                        SweepRun(
                            run_id,
                            "parallel",
                            task.name,
                            method.name,
                            seed,
                            budget_from if wait else None,
                            masks,
                        )
                    )
                    continue
                main_method = method.main_label.lower()
                steps = manifest.steps_of(task)
                group = _main_group(task)
                main_id = f"mains/{group}/{main_method}-{steps}/s{seed}"
                mains.setdefault(main_id, SweepRun(main_id, "main", group, main_method, seed))
                kind = "support" if method.support else "alone"
                others.append(SweepRun(run_id, kind, task.name, method.name, seed, main_id, masks))
    return list(mains.values()) + others + parallel


def is_done(root: Path, run: SweepRun, manifest: Manifest | None = None) -> bool:
    """Its directory is marked done, or its compact record is kept."""
    record = None if manifest is None else manifest.record_path(run)
    return (root / run.path / DONE).is_file() or (record is not None and record.is_file())


def read_record(path: Path) -> Any:
    """A compact record's JSON; a damaged one is one line that names it."""
    try:
        return json.loads(Path(path).read_text())
    except (json.JSONDecodeError, UnicodeDecodeError):
        raise SweepError(
            f"{path} is not a readable record (damaged?); remove it to run that run again"
        ) from None


def read_done(root: Path, run: SweepRun) -> dict[str, Any]:
    return json.loads((root / run.path / DONE).read_text())


# -- one run ------------------------------------------------------------------------------
