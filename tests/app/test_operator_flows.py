"""What an operator meets around a session: an 80-column terminal, help that keeps its
brackets, a console that stays up with the summary, one process per run directory, a run
directory that records what made it, checkpoints that run no pickled code."""

import csv
import json
import os
import signal
import subprocess
import sys
import urllib.request
from pathlib import Path

import pytest
import torch

from app.cli import main
from tests.app.test_cli import REPO

COMMANDS = [
    "train",
    "eval",
    "run",
    "calibrate-sigma",
    "review",
    "check",
    "tasks",
    "calibrate hand-eye",
    "calibrate colour",
]


@pytest.mark.slow
def test_80_columns_show_a_training_run_whole(tmp_path):
    env = {**os.environ, "COLUMNS": "80", "PYTHONPATH": str(REPO)}
    done = subprocess.run(
        [
            sys.executable,
            "-m",
            "app.cli",
            "train",
            "block-push",
            "--no-gate",
            "--steps",
            "3",
            "--support-steps",
            "2",
            "--no-console",
            "--no-record",
            "--run-dir",
            str(tmp_path / "run"),
        ],
        capture_output=True,
        text=True,
        env=env,
        timeout=300,
    )
    assert done.returncode == 0, done.stderr
    out = done.stdout
    bars = [line for line in out.splitlines() if "steps" in line and "━" in line]
    assert len(bars) == 2 and all(len(line) <= 80 for line in bars), out
    assert "…" not in out, out  # nothing cut
    assert "[running] session running" in out  # the state prefix is not eaten as markup
    assert f"symrl-robot eval {tmp_path / 'run'}" in out.replace("\n", "")


@pytest.mark.slow
@pytest.mark.parametrize("command", COMMANDS)
def test_80_column_help_keeps_every_word(command):
    env = {**os.environ, "COLUMNS": "80", "PYTHONPATH": str(REPO)}
    done = subprocess.run(
        [sys.executable, "-m", "app.cli", *command.split(), "--help"],
        capture_output=True,
        text=True,
        env=env,
        timeout=60,
    )
    assert done.returncode == 0 and "…" not in done.stdout
    if command == "calibrate hand-eye":
        assert "[[x, y, z, rx, ry, rz], ...]" in done.stdout
    if command == "calibrate colour":
        assert "[colour] thresholds" in done.stdout


def test_version_and_a_bad_port_are_one_line(capsys):
    assert main(["--version"]) == 0
    assert capsys.readouterr().out.startswith("symrl-robot 0.")
    assert main(["train", "block-pick", "--no-gate", "--port", "99999"]) == 2
    err = capsys.readouterr().err.strip()
    assert "--port" in err and len(err.splitlines()) == 1


def test_the_run_directory_holds_what_made_it(tmp_path):
    run = tmp_path / "run"
    assert (
        main(
            [
                "train",
                "block-push",
                "--no-gate",
                "--steps",
                "3",
                "--support-steps",
                "2",
                "--no-console",
                "--no-record",
                "--run-dir",
                str(run),
            ]
        )
        == 0
    )
    with (run / "metrics.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert [r["stage"] for r in rows].count("main") == 3 and rows[-1]["stage"] == "support"
    stamps = [float(r["wall_time_s"]) for r in rows]
    assert stamps == sorted(stamps) and stamps[0] > 1.7e9
    assert (run / "plots" / "main.png").stat().st_size > 1000
    assert (run / "plots" / "support.png").stat().st_size > 1000
    record = json.loads((run / "run.json").read_text())
    session = record["sessions"][0]
    assert record["version"] and session["packages"]["torch"].startswith("2.")
    assert session["python"] and session["machine"]["cores"] >= 1 and session["argv"]
    assert session["started"] and session["stopped"] and session["final_state"] == "stopped"


@pytest.mark.slow
def test_a_second_process_on_a_run_directory_is_refused(tmp_path, capsys):
    from app.storage.provenance import RunLock

    run = tmp_path / "run"
    assert (
        main(
            [
                "train",
                "block-pick",
                "--stage",
                "main",
                "--steps",
                "4",
                "--no-console",
                "--no-record",
                "--run-dir",
                str(run),
            ]
        )
        == 0
    )
    holder = subprocess.Popen(
        [
            sys.executable,
            "-c",
            "import sys, time; sys.path.insert(0, "
            f"{str(REPO)!r}); from app.storage.provenance import RunLock; "
            f"RunLock({str(run)!r}); print('held', flush=True); "
            "time.sleep(60)",
        ],
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        assert holder.stdout.readline().strip() == "held"
        capsys.readouterr()
        assert main(["train", "block-pick", "--resume", "--run-dir", str(run), "--no-console"]) == 1
        err = capsys.readouterr().err.strip()
        assert f"in use by another symrl-robot process (pid {holder.pid})" in err
        assert len(err.splitlines()) == 1
    finally:
        holder.kill()
        holder.wait()
    lock = RunLock(run)  # the holder is gone: the kernel dropped its lock
    lock.release()


def test_a_checkpoint_that_would_run_code_is_not_loaded(tmp_path):
    from app.storage.runs import RunConfig, RunDir

    run = RunDir.create(tmp_path / "run", RunConfig(task="block-pick"))
    marker = tmp_path / "ran"

    class Payload:
        def __reduce__(self):
            return (Path.touch, (marker,))

    torch.save({"step": 1, "agent": Payload()}, run.checkpoints / "main_0000001.pt")
    with pytest.raises(Exception, match="no main-policy checkpoint|corrupt or truncated"):
        run.load_latest_checkpoint("main")
    assert not marker.exists()


@pytest.mark.slow
def test_the_console_stays_up_with_the_summary_until_ctrl_c(tmp_path):
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    terminal, _ = os.openpty()  # from a terminal: a person is there to read the summary
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "app.cli",
            "train",
            "block-pick",
            "--no-gate",
            "--steps",
            "2",
            "--support-steps",
            "1",
            "--no-record",
            "--port",
            "8792",
            "--run-dir",
            str(tmp_path / "run"),
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        stdin=terminal,
        text=True,
        env=env,
        # a Ctrl-C from a terminal: a shell that runs this suite in the background leaves
        # SIGINT ignored, and a child inherits that (its KeyboardInterrupt never comes)
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )
    try:
        lines = []
        for line in proc.stdout:
            lines.append(line)
            if "stays up" in line:
                break
        assert any("stays up" in line for line in lines), "".join(lines)
        url = next(line.split()[1] for line in lines if line.startswith("console: "))
        with urllib.request.urlopen(url, timeout=10) as page:  # closed: nothing left open
            assert page.status == 200  # still serving
        assert proc.poll() is None
        proc.send_signal(signal.SIGINT)
        assert proc.wait(60) == 0, proc.stdout.read()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def test_a_resumed_stage_s_bar_starts_where_it_stopped():
    from app.commands.common import TerminalView as _TerminalView

    view = _TerminalView({"main": 10, "support": 5}, "block-pick", {"main": (7, 0.18)})
    try:
        main_bar = view.progress.tasks[view.bars["main"]]
        support_bar = view.progress.tasks[view.bars["support"]]
        assert main_bar.completed == 7 and main_bar.fields["eps"] == 0.18
        assert support_bar.completed == 0
    finally:
        view.close()


def test_a_console_that_cannot_start_ends_the_command_in_one_line(tmp_path, capsys):
    # 203.0.113.5 (TEST-NET-3) is no address of this machine: nothing can bind there
    assert (
        main(
            [
                "train",
                "block-pick",
                "--no-gate",
                "--host",
                "203.0.113.5",
                "--steps",
                "1",
                "--no-record",
                "--run-dir",
                str(tmp_path / "run"),
            ]
        )
        == 1
    )
    err = capsys.readouterr().err.strip()
    assert "the console cannot listen on 203.0.113.5:8080" in err and len(err.splitlines()) == 1
    assert not (tmp_path / "run").exists()


def test_text_from_the_program_is_not_eaten_as_markup(tmp_path, capsys):
    run = tmp_path / "[lab] runs" / "r1"
    assert (
        main(
            [
                "train",
                "block-pick",
                "--stage",
                "main",
                "--steps",
                "1",
                "--no-console",
                "--no-record",
                "--run-dir",
                str(run),
            ]
        )
        == 0
    )
    out = capsys.readouterr().out
    assert f"run directory: {run}" in out and "[idle] session ready" in out
