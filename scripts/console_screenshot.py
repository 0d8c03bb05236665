"""A screenshot of the operator console during a real `symrl-robot train` session, taken in
Debian's headless chromium once metrics.csv has `--at` rows; prints one JSON object.

    python scripts/console_screenshot.py block-push --at 100 --out docs/console-block-push.png
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from playwright.sync_api import sync_playwright

REPO = Path(__file__).resolve().parents[1]


def rows(run: Path) -> int:
    try:
        with (run / "metrics.csv").open() as f:
            return sum(1 for _ in csv.DictReader(f))
    except OSError:
        return 0


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("task")
    ap.add_argument("--at", type=int, default=100, help="primitives before the screenshot")
    ap.add_argument("--port", type=int, default=8796)
    ap.add_argument("--out", type=Path, required=True)
    args = ap.parse_args()
    run = Path(tempfile.mkdtemp()) / "run"
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    train = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "app.cli",
            "train",
            args.task,
            "--port",
            str(args.port),
            "--no-record",
            "--exit-when-done",
            "--run-dir",
            str(run),
        ],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.STDOUT,
        env=env,
    )
    t0 = time.monotonic()
    try:
        while rows(run) < args.at:
            if train.poll() is not None:
                raise SystemExit(f"train ended early ({train.returncode})")
            time.sleep(1.0)
        with sync_playwright() as p:
            browser = p.chromium.launch(
                executable_path="/usr/bin/chromium",
                args=["--headless=new", "--no-sandbox", "--disable-gpu", "--no-first-run"],
            )
            page = browser.new_page(viewport={"width": 1600, "height": 1900})
            page.goto(f"http://127.0.0.1:{args.port}")
            page.get_by_text("state:").first.wait_for(timeout=60_000)
            page.wait_for_timeout(6000)  # a few renders: images, plots, the 3D view
            args.out.parent.mkdir(parents=True, exist_ok=True)
            page.screenshot(path=str(args.out))
            browser.close()
        print(
            json.dumps(
                {
                    "task": args.task,
                    "rows_at_screenshot": rows(run),
                    "wall_s": round(time.monotonic() - t0, 1),
                    "screenshot": str(args.out),
                }
            )
        )
    finally:
        train.send_signal(signal.SIGINT)
        try:
            train.wait(120)
        except subprocess.TimeoutExpired:
            train.kill()


if __name__ == "__main__":
    main()
