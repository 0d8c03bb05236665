"""What made a run: `run.json` in the run directory (version, git commit, argv, Python and
package versions, machine, each session's start and stop), and the lock that keeps a run
directory to one process at a time."""

from __future__ import annotations

import fcntl
import json
import os
import platform
import subprocess
import sys
import time
from importlib import metadata
from pathlib import Path

from app.storage.runs import RunError

PACKAGES = (
    "torch",
    "numpy",
    "pybullet",
    "viser",
    "rerun-sdk",
    "pydantic",
    "opencv-python-headless",
    "typer",
    "rich",
    "ur-rtde",
)


def _git_commit() -> str | None:
    here = Path(__file__).resolve().parent
    try:
        done = subprocess.run(
            ["git", "-C", str(here), "rev-parse", "HEAD"], capture_output=True, text=True, timeout=5
        )
    except (OSError, subprocess.TimeoutExpired):
        return None
    if done.returncode != 0:
        return None
    return done.stdout.strip() or None


def _packages() -> dict[str, str]:
    out = {}
    for name in PACKAGES:
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            pass
    return out


def _machine() -> dict:
    info = {
        "platform": platform.platform(),
        "cpu": platform.processor() or platform.machine(),
        "cores": os.cpu_count(),
    }
    try:
        import torch

        info["gpu"] = torch.cuda.get_device_name(0) if torch.cuda.is_available() else None
    except Exception:  # a broken CUDA install is not a reason to refuse a run
        info["gpu"] = None
    return info


def start_session(run_path: Path, command: str, device: str | None = None) -> dict:
    """Append this session to run.json (written atomically); returns the entry to stop.
    `device`: where its networks run (learning.device.describe)."""
    path = Path(run_path) / "run.json"
    record = json.loads(path.read_text()) if path.is_file() else {}
    record.setdefault("version", metadata.version("symrl-robot"))
    record.setdefault("sessions", [])
    entry = {
        "command": command,
        "argv": sys.argv,
        "commit": _git_commit(),
        "python": platform.python_version(),
        "packages": _packages(),
        "machine": _machine(),
        "device": device,
        "started": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        "stopped": None,
    }
    record["sessions"].append(entry)
    _write(path, record)
    return entry


def stop_session(run_path: Path, final_state: str) -> None:
    path = Path(run_path) / "run.json"
    try:
        record = json.loads(path.read_text())
    except (OSError, ValueError):
        return
    if record.get("sessions"):
        record["sessions"][-1]["stopped"] = time.strftime("%Y-%m-%dT%H:%M:%S%z")
        record["sessions"][-1]["final_state"] = final_state
        _write(path, record)


def record_stage(run_path: Path, stage: str, end: dict) -> None:
    """Why a stage ended, at which step, on what evidence: run.json's `stages` (and the
    session that ended it)."""

    def add(record: dict) -> None:
        record.setdefault("stages", {})[stage] = end
        if record.get("sessions"):
            record["sessions"][-1].setdefault("stages_ended", []).append(stage)

    _update(run_path, add)


def record_handover(run_path: Path, handover: dict) -> None:
    """What stage 2 started with (its sigma, and why): run.json's `handover`."""
    _update(run_path, lambda record: record.__setitem__("handover", handover))


def _update(run_path: Path, change) -> None:
    path = Path(run_path) / "run.json"
    try:
        record = json.loads(path.read_text())
    except (OSError, ValueError):
        record = {}
    change(record)
    _write(path, record)


def _write(path: Path, record: dict) -> None:
    tmp = path.with_name(".run.json.tmp")
    tmp.write_text(json.dumps(record, indent=1) + "\n")
    os.replace(tmp, path)


class RunLock:
    """An exclusive lock on RUN_DIR/.lock, held for the process's life (the kernel drops it
    when the process ends, kill -9 included); a second process is refused in one line."""

    def __init__(self, run_path: Path) -> None:
        self.path = Path(run_path) / ".lock"
        self._fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(self._fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.pread(self._fd, 64, 0).decode(errors="replace").strip() or "unknown"
            os.close(self._fd)
            raise RunError(
                f"{run_path} is in use by another symrl-robot process (pid "
                f"{holder}); stop it first, or choose another --run-dir"
            ) from None
        os.ftruncate(self._fd, 0)
        os.pwrite(self._fd, str(os.getpid()).encode(), 0)

    def release(self) -> None:
        if self._fd is not None:
            fcntl.flock(self._fd, fcntl.LOCK_UN)
            os.close(self._fd)
            self._fd = None
