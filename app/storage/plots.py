"""RUN_DIR/plots/<stage>.png from metrics.csv: rolling success, V^M against sigma, the losses
and supporting actions per episode, rewritten at each checkpoint and at the stop."""

from __future__ import annotations

import csv
import gc
import math
import threading
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path

from app.events import LOSSES


def _floats(rows: list[dict], key: str) -> list[float]:
    out = []
    for r in rows:
        try:
            out.append(float(r.get(key, "nan") or "nan"))
        except ValueError:
            out.append(math.nan)
    return out


class PlotWriter:
    """Rewrites plots/<stage>.png off the control loop (a plot takes most of a second of
    matplotlib): one worker thread, so pyplot is only ever used from it; a request for a plot
    already waiting is dropped, as the waiting one reads the newer metrics anyway."""

    def __init__(self) -> None:
        self._pool = ThreadPoolExecutor(1, thread_name_prefix="plots")
        self._lock = threading.Lock()
        self._waiting: dict[tuple[Path, str], Future] = {}
        self.errors: list[str] = []

    def request(self, run_path: Path, stage: str) -> Future:
        key = (Path(run_path), stage)
        with self._lock:
            if key not in self._waiting:
                self._waiting[key] = self._pool.submit(self._write, key)
            return self._waiting[key]

    def _write(self, key: tuple[Path, str]) -> Path | None:
        with self._lock:
            self._waiting.pop(key, None)  # from here on a new request queues a new plot
        try:
            return write_stage_plot(*key)
        except Exception as exc:  # a plot is not worth a training session
            self.errors.append(f"plots/{key[1]}.png not written: {exc}")
            return None
        finally:
            # a matplotlib figure is a web of reference cycles: collected now, not at the
            # next full collection, which a long session makes rare (its figures, about
            # 3 MB each, held most of a session's growth: scripts/bench_memory.py)
            gc.collect()

    def flush(self) -> None:
        """Wait for every requested plot."""
        self._pool.submit(lambda: None).result()


_writer: PlotWriter | None = None


def plot_writer() -> PlotWriter:
    """The process's one plot writer (every stage's plots, on the same thread)."""
    global _writer
    if _writer is None:
        _writer = PlotWriter()
    return _writer


def write_stage_plot(run_path: Path, stage: str) -> Path | None:
    metrics = Path(run_path) / "metrics.csv"
    try:
        with metrics.open() as f:
            rows = [r for r in csv.DictReader(f) if r.get("stage") == stage]
    except OSError:
        return None
    if not rows:
        return None
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    steps = _floats(rows, "step")
    fig, axes = plt.subplots(2, 2, figsize=(10, 6.5), constrained_layout=True)
    ax = axes[0][0]
    ax.plot(steps, _floats(rows, "rolling_success"), color="#2ca02c", label="rolling success")
    ax.plot(steps, _floats(rows, "epsilon"), color="#7f7f7f", label="epsilon")
    ax.set_ylim(-0.02, 1.02)
    ax.set_title("success rate, epsilon")
    ax = axes[0][1]
    ax.plot(steps, _floats(rows, "main_value"), color="#1f77b4", label="V^M")
    ax.plot(steps, _floats(rows, "sigma"), color="#d62728", ls="--", label="sigma")
    support = [
        (s, v)
        for s, v, r in zip(steps, _floats(rows, "main_value"), rows)
        if r.get("policy") == "support"
    ]
    if support:
        ax.scatter(*zip(*support), s=8, color="#ff7f0e", label="support acted", zorder=3)
    ax.set_title("V^M against sigma")
    ax = axes[1][0]
    for key, _, colour in LOSSES:
        values = _floats(rows, key)
        pts = [(s, v) for s, v in zip(steps, values) if math.isfinite(v) and v > 0]
        if pts:
            ax.plot(*zip(*pts), color=colour, label=key)
    ax.set_yscale("log") if ax.lines else None
    ax.set_title("losses")
    ax = axes[1][1]
    per_episode: dict[str, int] = {}
    for r in rows:
        per_episode.setdefault(r["episode"], 0)
        per_episode[r["episode"]] += r.get("policy") == "support"
    episodes = sorted(per_episode, key=lambda e: int(e))
    ax.plot([int(e) for e in episodes], [per_episode[e] for e in episodes], color="#ff7f0e")
    ax.set_title("supporting actions per episode")
    ax.set_xlabel("episode")
    for a in (axes[0][0], axes[0][1], axes[1][0]):
        a.set_xlabel(f"{stage} step")
        if a.lines:
            a.legend(loc="best", fontsize=8)
    out = Path(run_path) / "plots" / f"{stage}.png"
    out.parent.mkdir(exist_ok=True)
    tmp = out.with_name(f".{out.name}.tmp.png")
    fig.savefig(tmp, dpi=90)
    plt.close(fig)
    tmp.replace(out)
    return out


def session_summary(run_path: Path, stages: tuple[str, ...]) -> str:
    """What the run's metrics say, per stage, as markdown for the console's end screen."""
    try:
        with (Path(run_path) / "metrics.csv").open() as f:
            rows = list(csv.DictReader(f))
    except OSError:
        return f"run directory: `{run_path}`"
    lines = []
    for stage in stages:
        mine = [r for r in rows if r.get("stage") == stage]
        picks = [r for r in mine if r.get("policy") == "main"]
        support = sum(r.get("policy") == "support" for r in mine)
        wins = sum(r.get("success") == "1" for r in picks)
        step_ms = sorted(float(r["compute_ms"]) + float(r["motion_ms"]) for r in mine)
        median = step_ms[len(step_ms) // 2] if step_ms else math.nan
        lines.append(
            f"**{stage}**: {len(mine)} primitives, main picks {wins}/{len(picks)}"
            + (
                f", {support / max(len(picks), 1):.1f} supporting actions per pick"
                if stage == "support"
                else ""
            )
            + f", {median:.0f} ms per step (median)"
        )
    return "  \n".join(lines + [f"run directory: `{run_path}`"])
