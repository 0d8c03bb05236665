"""Session overhead: loop step time with the console and the recorder on vs off, the
recording's size per 1,000 steps, and the console's image update rate. Prints one JSON object.

Each repeat trains Block-Pick's main policy for `--steps` picks in a fresh run directory,
alternating off / on so drift hits both alike; the step time is the median wall time
between consecutive step events after `--warmup` steps. With `--browser`, a headless
chromium (Debian's) keeps the console page open during the "on" runs, so images are sent.
"""

from __future__ import annotations

import argparse
import json
import statistics
import tempfile
import threading
import time
from pathlib import Path

import torch


def one_session(steps: int, seed: int, on: bool, root: Path, port: int, browser: bool) -> dict:
    from app.domains.backends import make_cell
    from app.domains.tasks import get_task
    from app.events import EventBus, StepEvent
    from app.session.recording import Recorder
    from app.session.runner import Session
    from app.storage.runs import RunConfig, RunDir
    from app.training.supervisor import MainPolicyTrainer
    from learning.agent import ASRAgent
    from robot.workspace import Workspace

    spec = get_task("block-pick")
    config = RunConfig(task=spec.name, seed=seed, steps=steps, stages=("main",))
    run = RunDir.create(root / f"{'on' if on else 'off'}-{time.monotonic_ns()}", config)
    cell = make_cell("sim", Workspace(), spec, seed)
    trainer = MainPolicyTrainer(config, spec, cell, ASRAgent(config.agent, seed=seed), run)
    bus = EventBus()
    session = Session(cell, [trainer], bus)
    stamps: list[float] = []
    bus.subscribe(
        lambda e: stamps.append(e.wall_time) if isinstance(e, StepEvent) else None, "stamps"
    )
    recorder = console = page = None
    if on:
        from console.server import Console

        recorder = Recorder(run.recording_path, run.path.name, spec.name)
        bus.subscribe(recorder, "recorder")
        console = Console(session.send, spec.name, spec.sigma, port=port)
        bus.subscribe(console, "console", maxsize=256)
        if browser:
            page = _open_page(console.url)
    t0 = time.monotonic()
    session.run()
    wall = time.monotonic() - t0
    bus.close()
    out = {"steps": len(stamps), "wall_s": wall}
    if recorder is not None:
        recorder.close()
        out["recording_bytes"] = run.recording_path.stat().st_size
    if console is not None:
        out["console_renders"] = console.renders
        out["console_hz"] = console.renders / wall
        if page is not None:
            page["close"]()
        console.close()
    cell.close()
    out["intervals"] = [b - a for a, b in zip(stamps, stamps[1:])]
    return out


def _open_page(url: str) -> dict:
    """A headless chromium on the console page, in its own thread (playwright is sync)."""
    from playwright.sync_api import sync_playwright

    ready, done = threading.Event(), threading.Event()

    def run():
        with sync_playwright() as p:
            b = p.chromium.launch(
                executable_path="/usr/bin/chromium",
                args=["--headless=new", "--no-sandbox", "--disable-gpu"],
            )
            page = b.new_page()
            page.goto(url)
            page.get_by_text("state:").first.wait_for(timeout=30_000)
            ready.set()
            done.wait()
            b.close()

    t = threading.Thread(target=run, daemon=True)
    t.start()
    ready.wait(60)
    return {"close": lambda: (done.set(), t.join(30))}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--steps", type=int, default=80)
    ap.add_argument("--warmup", type=int, default=10)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--port", type=int, default=8790)
    ap.add_argument("--browser", action="store_true")
    args = ap.parse_args()
    torch.set_num_threads(1)
    results = {"off": [], "on": []}
    with tempfile.TemporaryDirectory() as tmp:
        for _ in range(args.repeats):
            for mode in ("off", "on"):
                results[mode].append(
                    one_session(
                        args.steps, args.seed, mode == "on", Path(tmp), args.port, args.browser
                    )
                )
    med = {
        m: statistics.median(statistics.median(r["intervals"][args.warmup :]) for r in runs)
        for m, runs in results.items()
    }
    on = results["on"]
    print(
        json.dumps(
            {
                "steps_per_session": args.steps,
                "repeats": args.repeats,
                "browser": args.browser,
                "step_ms_off": round(med["off"] * 1e3, 2),
                "step_ms_on": round(med["on"] * 1e3, 2),
                "ratio_on_off": round(med["on"] / med["off"], 3),
                "recording_mb_per_1000_steps": round(
                    statistics.median(r["recording_bytes"] / r["steps"] for r in on) * 1000 / 1e6, 2
                ),
                "console_hz_max": round(max(r["console_hz"] for r in on), 2),
                "session_wall_s": {
                    m: [round(r["wall_s"], 2) for r in runs] for m, runs in results.items()
                },
            }
        )
    )


if __name__ == "__main__":
    main()
