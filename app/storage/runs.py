"""Run directories: config.toml, checkpoints/ (atomic, last N), replay/ (append-only
journals), session-<stage>.json (counters and RNG state), metrics.csv, session.rrd."""

from __future__ import annotations

import csv
import dataclasses
import io
import json
import os
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import tomli_w
import torch

from app.domains.methods import METHODS, Method
from learning.agent import AgentConfig
from learning.masks.action_masks import MaskConfig
from learning.networks import NET_SIZES
from strict_toml import build, strict_model, validate


class RunError(Exception):
    """A run directory that cannot be used as asked; the message says what to do."""


def valid_sigma(sigma: float) -> bool:
    """A selector threshold lies in (0, 1) (NaN does not)."""
    return 0.0 < sigma < 1.0


def sigma_error(sigma: float) -> str:
    """What is wrong with a threshold that `valid_sigma` refuses, in one line."""
    return f"sigma must lie in (0, 1), got {sigma}"


@dataclass(frozen=True)
class RunConfig:
    """Everything needed to rebuild a run: written to config.toml."""

    task: str
    backend: str = "sim"
    seed: int = 0
    stages: tuple[str, ...] = ("main", "support")
    steps: int = 1500  # stage 1: main-policy picks
    support_steps: int = 300  # stage 2: supporting-policy primitives
    main_from: str | None = None  # stage 2 only: take the frozen main policy from this run
    support_reward: str = "value"  # "value" (eq. 1-3) or "scene" (M-S-Equi-Scene)
    # Table V's method (app.domains.methods); None in runs made before methods were named: then
    # M-S-Equi, or M-S-Equi-Scene with the scene reward
    method: str | None = None
    # "engineered" (app.domains.tasks.PRIMITIVE_MASKS and the push and jaw rules) or "paper" (the
    # flags' sequencing and grasps above the table only: app.domains.tasks.PAPER_MASKS)
    action_masks: str = "engineered"
    # The selector's threshold (the main policy acts while V^M >= sigma); None: the task's
    # Table III value. `symrl-robot calibrate-sigma` proposes one from the main policy.
    sigma: float | None = None
    epsilon_start: float = 0.5
    epsilon_end: float = 0.05
    epsilon_decay_steps: int = 500
    support_epsilon_start: float = 0.5
    support_epsilon_end: float = 0.05
    support_epsilon_decay_steps: int = 150
    # Supporting episodes in one task episode, then the main policy acts regardless (the
    # paper has none: the supporting policy acts until V^M recovers); None: the task's.
    max_support_episodes: int | None = None
    max_pre_attempts: int = 3  # a failed pre-primitive is retried this often in an episode
    train_start: int = 8  # transitions in replay before the first update
    updates_per_step: int = 1  # gradient steps per stored transition, main policy
    support_updates_per_step: int = 2  # the same for the supporting policy
    checkpoint_every: int = 50  # a resume re-runs the updates since the last one
    keep_checkpoints: int = 3
    rolling_window: int = 50
    # `steps` and `support_steps` are caps: a stage ends once its evidence says it stopped
    # improving (app.training.evidence); False: at its cap only (fixed budgets, the old curves)
    stop_on_evidence: bool = True
    # Stage 2 refuses a main policy that has not learnt by stage 1's evidence (the CLI's
    # default; `train --no-gate` for demos and tests of tiny runs)
    gate: bool = False
    # With no --sigma, stage 2 takes the task's sigma unless stage 1's own greedy picks show
    # it separating their outcomes clearly worse than the run's best threshold
    # (app.training.calibration.choose_sigma; the CLI's default, off for configs built by hand)
    sigma_from_evidence: bool = False
    background_training: bool = True  # updates run while the arm moves (app/training/learner.py)
    # The networks' size (learning.networks.NET_SIZES; `train --net`): the agents' widths
    # below were drawn from it when the run started. The device is not part of a run: a
    # run trained on a GPU evaluates, or resumes, on a CPU.
    net: str = "small"
    backend_options: dict[str, Any] = field(default_factory=dict)
    agent: AgentConfig = field(default_factory=AgentConfig)
    support_agent: AgentConfig = field(default_factory=AgentConfig)

    def __post_init__(self) -> None:
        if self.sigma is not None and not valid_sigma(self.sigma):
            raise ValueError(sigma_error(self.sigma))
        if self.support_reward not in SUPPORT_REWARDS:
            raise ValueError(
                f"support_reward must be one of: {', '.join(SUPPORT_REWARDS)}; "
                f"got {self.support_reward!r}"
            )
        if self.method is not None and self.method not in METHODS:
            raise ValueError(f"method must be one of: {', '.join(METHODS)}; got {self.method!r}")
        if self.action_masks not in ("engineered", "paper"):
            raise ValueError(f"action_masks must be engineered or paper, got {self.action_masks!r}")
        if self.net not in NET_SIZES:
            raise ValueError(f"net must be one of: {', '.join(NET_SIZES)}; got {self.net!r}")
        if self.max_support_episodes is not None and self.max_support_episodes < 0:
            raise ValueError(f"max_support_episodes must be >= 0, got {self.max_support_episodes}")

    def the_method(self) -> Method:
        if self.method is not None:
            return METHODS[self.method]
        return METHODS["m-s-equi-scene" if self.support_reward == "scene" else "m-s-equi"]

    def selector_sigma(self, task_sigma: float) -> float:
        return task_sigma if self.sigma is None else self.sigma

    def support_episode_cap(self, task_cap: int) -> int:
        return task_cap if self.max_support_episodes is None else self.max_support_episodes

    def epsilon(self, step: int) -> float:
        return _linear(step, self.epsilon_start, self.epsilon_end, self.epsilon_decay_steps)

    def support_epsilon(self, step: int) -> float:
        return _linear(
            step,
            self.support_epsilon_start,
            self.support_epsilon_end,
            self.support_epsilon_decay_steps,
        )

    # `train --resume` options that must repeat what the run started with
    RESUME_KEPT = (
        "backend",
        "seed",
        "method",
        "action_masks",
        "stage",
        "main_from",
        "cell",
        "object_dir",
        "net",
        "updates_per_step",
        "support_updates_per_step",
    )

    def check_resumed_with(self, given: dict[str, Any]) -> None:
        """A resumed run keeps what it started with (config.toml): an option given again
        must say the same, or the command would silently not do what it says."""
        kept = {
            "backend": self.backend,
            "seed": self.seed,
            "method": self.the_method().name,
            "action_masks": self.action_masks,
            "stage": self.stages,
            "main_from": self.main_from,
            "cell": self.backend_options.get("cell_file"),
            "object_dir": self.backend_options.get("object_dir"),
            "net": self.net,
            "updates_per_step": self.updates_per_step,
            "support_updates_per_step": self.support_updates_per_step,
        }
        for name, value in given.items():
            if value != kept[name]:
                shown = "+".join(value) if isinstance(value, tuple) else value
                ours = "+".join(kept[name]) if name == "stage" else kept[name]
                raise RunError(
                    f"--{name.replace('_', '-')} {shown} differs from the run's "
                    f"{ours}: a resumed run keeps what it started with "
                    "(config.toml)"
                )


def _linear(step: int, start: float, end: float, steps: int) -> float:
    return start + min(step / max(steps, 1), 1.0) * (end - start)


STAGES = ("main", "support")
STAGE_CHOICES = {"all": STAGES, "main": ("main",), "support": ("support",)}  # train --stage
SUPPORT_REWARDS = ("value", "scene")


def _plain(value: Any) -> Any:
    if dataclasses.is_dataclass(value):
        return {
            f.name: _plain(getattr(value, f.name))
            for f in dataclasses.fields(value)
            if getattr(value, f.name) is not None
        }
    if isinstance(value, tuple):
        return list(value)
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    return value


def config_to_toml(config: RunConfig) -> str:
    return tomli_w.dumps(_plain(config))


# A run made before the action masks had their own config (learning.masks) kept its mask
# settings among its agent's: read there, they move to [agent.masks] (old name -> new)
_FLAT_MASK_KEYS = {f.name: f.name for f in dataclasses.fields(MaskConfig)} | {
    "mask_min_height_m": "min_height_m"
}


def _masks_nested(raw: dict) -> dict:
    for agent in ("agent", "support_agent"):
        table = raw.get(agent)
        if isinstance(table, dict) and "masks" not in table:
            old = {k: table.pop(k) for k in list(table) if k in _FLAT_MASK_KEYS}
            if old:
                table["masks"] = {_FLAT_MASK_KEYS[k]: v for k, v in old.items()}
    return raw


def config_from_toml(text: str, source: str = "config.toml") -> RunConfig:
    """Strictly: an unknown key or a wrong type is one line naming it (strict_toml)."""
    try:
        raw = _masks_nested(tomllib.loads(text))
        return build(RunConfig, validate(_RUN_FILE, raw, source))
    except (tomllib.TOMLDecodeError, ValueError) as exc:
        raise RunError(f"{source} is malformed: {str(exc).removeprefix(source + ': ')}") from None


_RUN_FILE = strict_model(RunConfig)


CSV_FIELDS = (
    "stage",
    "step",
    "episode",
    "wall_time_s",
    "policy",
    "primitive",
    "row",
    "col",
    "rotation_bin",
    "reward",
    "success",
    "explored",
    "epsilon",
    "value",
    "main_value",
    "sigma",
    "loss_q1",
    "loss_q2",
    "compute_ms",
    "motion_ms",
    "rolling_success",
    "fault",
    "level",  # from here on appended: a resumed run's older metrics.csv keeps its columns
    "tip_z_m",  # a 6-DOF grasp's (app.events.StepEvent.grasp_6dof); empty for the others
    "phi_deg",
    "theta_deg",
    "loss_q3",  # a 6-DOF main's z, phi and theta heads (learning.six_dof); empty otherwise
    "loss_q4",
    "loss_q5",
)


class RunDir:
    def __init__(self, path: Path) -> None:
        self.path = Path(path)
        self.config_path = self.path / "config.toml"
        self.checkpoints = self.path / "checkpoints"
        self.metrics_path = self.path / "metrics.csv"
        self.recording_path = self.path / "session.rrd"

    @staticmethod
    def check_new(path: Path) -> None:
        path = Path(path)
        if path.exists() and (not path.is_dir() or any(path.iterdir())):
            raise RunError(
                f"run directory {path} already exists; choose another --run-dir "
                "(an existing run is never overwritten)"
            )

    @classmethod
    def create(cls, path: Path, config: RunConfig) -> RunDir:
        path = Path(path)
        cls.check_new(path)
        run = cls(path)
        run.checkpoints.mkdir(parents=True, exist_ok=True)
        atomic_write(run.config_path, config_to_toml(config).encode())
        with run.metrics_path.open("w", newline="") as f:
            csv.writer(f).writerow(CSV_FIELDS)
        return run

    @classmethod
    def open(cls, path: Path) -> RunDir:
        run = cls(Path(path))
        if not run.config_path.is_file():
            raise RunError(f"{path} is not a run directory (no config.toml)")
        return run

    def config(self) -> RunConfig:
        return config_from_toml(self.config_path.read_text(), str(self.config_path))

    def main_policy_run(self, config: RunConfig | None = None) -> RunDir:
        """Where this run's main policy lives: the `--main-from` run of a supporting-only
        stage, else this run."""
        config = config or self.config()
        return RunDir.open(Path(config.main_from)) if config.main_from else self

    def replay_path(self, stage: str) -> Path:
        return self.path / "replay" / f"{stage}.bin"

    def save_session_state(self, stage: str, state: dict[str, Any]) -> None:
        atomic_write(self.path / f"session-{stage}.json", json.dumps(state).encode(), fsync=False)

    def trained_sigma(self, task_sigma: float) -> float:
        """The threshold the supporting policy trained under (`eval` and `run` use it): the
        supporting stage's live one (the hand-over's choice, or an operator's change),
        else the config's."""
        saved = self.load_session_state("support")
        live = None if saved is None else saved.get("sigma")
        if isinstance(live, (int, float)) and not isinstance(live, bool) and valid_sigma(live):
            return float(live)
        return self.config().selector_sigma(task_sigma)

    def load_session_state(self, stage: str) -> dict[str, Any] | None:
        path = self.path / f"session-{stage}.json"
        try:
            return json.loads(path.read_text())
        except FileNotFoundError:
            return None
        except (json.JSONDecodeError, UnicodeDecodeError):
            return None  # the counters come from the journal; only the RNG state is lost

    # -- metrics -------------------------------------------------------------------------------
    def append_metrics(self, row: dict[str, Any]) -> None:
        with self.metrics_path.open("a", newline="") as f:
            csv.DictWriter(f, CSV_FIELDS, extrasaction="ignore").writerow(row)

    # -- checkpoints ---------------------------------------------------------------------------
    def save_checkpoint(self, step: int, state: dict[str, Any], stage: str = "main") -> Path:
        buf = io.BytesIO()
        torch.save({"step": step, "stage": stage, **state}, buf)
        path = self.checkpoints / f"{stage}_{step:07d}.pt"
        atomic_write(path, buf.getvalue())
        for old in self.checkpoint_files(stage)[: -self._keep()]:
            old.unlink()
        return path

    def _keep(self) -> int:
        try:
            return max(1, self.config().keep_checkpoints)
        except RunError:
            return 3

    def best_path(self, stage: str) -> Path:
        """The stage's best weights by its evidence (app.training.evidence), beside the last N."""
        return self.checkpoints / f"best-{stage}.pt"

    def save_best(self, stage: str, step: int, state: dict[str, Any], evidence: str) -> Path:
        buf = io.BytesIO()
        torch.save({"step": step, "stage": stage, "evidence": evidence, **state}, buf)
        atomic_write(self.best_path(stage), buf.getvalue())
        return self.best_path(stage)

    def load_best(self, stage: str) -> tuple[dict[str, Any] | None, list[str]]:
        """The stage's best checkpoint, or None (none kept, or unreadable: then a warning)."""
        path = self.best_path(stage)
        if not path.is_file():
            return None, []
        try:
            return read_checkpoint(path), []
        except Exception as exc:  # any unreadable file: say which, use the newest instead
            return None, [unreadable(path, exc) + "; using the newest checkpoint"]

    def checkpoint_files(self, stage: str = "main") -> list[Path]:
        return sorted(self.checkpoints.glob(f"{stage}_*.pt"))

    def load_latest_checkpoint(self, stage: str = "main") -> tuple[dict[str, Any], list[str]]:
        """The newest readable checkpoint of a stage, and a warning for each newer one that
        was not readable."""
        files = self.checkpoint_files(stage)
        if not files:
            raise RunError(f"{self.path} has no {stage}-policy checkpoint yet; train it first")
        warnings = []
        for path in reversed(files):
            try:
                return read_checkpoint(path), warnings
            except Exception as exc:  # any unreadable file: say which, try the previous one
                warnings.append(unreadable(path, exc))
        raise RunError("; ".join(warnings) + "; no usable checkpoint left")


def read_checkpoint(path: Path) -> dict[str, Any]:
    # on the CPU whatever device wrote it (no pickled code runs); the agent moves it on
    state = torch.load(path, map_location="cpu", weights_only=True)
    if not isinstance(state, dict) or "agent" not in state:
        raise ValueError("not a symrl-robot checkpoint")
    return state


def unreadable(path: Path, exc: Exception) -> str:
    return f"checkpoint {path} is corrupt or truncated ({type(exc).__name__})"


def atomic_write(path: Path, data: bytes, fsync: bool = True) -> None:
    """Write to a temporary file, fsync, rename: a crash leaves the old file or the new one."""
    tmp = path.with_name(f".{path.name}.tmp")
    with open(tmp, "wb") as f:
        f.write(data)
        f.flush()
        if fsync:
            os.fsync(f.fileno())
    os.replace(tmp, path)
