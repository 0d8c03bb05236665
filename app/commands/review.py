"""`symrl-robot review`: a session's summary from its recordings, then the Rerun viewer."""

from __future__ import annotations

import sys
from pathlib import Path

import typer
from rich.markup import escape
from rich.table import Table

from app.commands.common import out
from app.storage.runs import RunDir, RunError


def review(
    run_dir: Path = typer.Argument(..., help="a run directory made by `train`"),
    web: bool = typer.Option(False, "--web", help="serve the Rerun web viewer (headless box)"),
    no_open: bool = typer.Option(False, "--no-open", help="print the summary only"),
    bind: str = typer.Option("127.0.0.1", help="--web: address to serve on"),
    port: int = typer.Option(9090, help="--web: the web viewer's HTTP port"),
    grpc_port: int = typer.Option(9876, help="--web: the port the viewer streams data from"),
) -> None:
    """Summarise a session from its recording, then open it in the Rerun viewer."""
    import os
    import subprocess

    from app.session.playback import summarise

    run = RunDir.open(run_dir)
    summary = summarise(run.path)
    if not summary.recordings:
        raise RunError(f"{run_dir} has no session.rrd (was it trained with --no-record?)")
    table = Table("recorded", "value")
    table.add_row("recordings", ", ".join(p.name for p in summary.recordings))
    table.add_row("steps", str(summary.steps))
    for policy, n in sorted(summary.by_policy.items()):
        table.add_row(f"{policy}-policy primitives", str(n))
    table.add_row(
        "main picks: success",
        f"{summary.main_successes}/{summary.main_picks} = {summary.pick_success_rate:.2f}",
    )
    for stage, step in summary.last_step.items():
        table.add_row(f"last {stage}-stage step", str(step))
    for kind, n in sorted(summary.events.items()):
        table.add_row(f"events: {kind}", str(n))
    out.print(table)
    for fault in summary.faults:
        out.print(f"[red]{escape(fault)}[/]", highlight=False)
    if no_open:
        return
    files = [str(p) for p in summary.recordings]
    rerun = [sys.executable, "-m", "rerun"]
    if web:
        from urllib.parse import quote

        proxy = quote(f"rerun+http://{bind}:{grpc_port}/proxy", safe="")
        out.print(
            f"serving the Rerun web viewer: open http://{bind}:{port}?url={proxy} (Ctrl-C to end)",
            highlight=False,
            markup=False,
        )
        cmd = rerun + [
            "--serve-web",
            "--bind",
            bind,
            "--web-viewer-port",
            str(port),
            "--port",
            str(grpc_port),
            *files,
        ]
    else:
        if not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
            raise RunError(
                "no display here to open the Rerun viewer; use --web (and open "
                "the printed address) or --no-open"
            )
        cmd = rerun + files
    import signal

    # the viewer (python -m rerun, which starts the rerun binary) runs in its own process
    # group: whatever ends this command (Ctrl-C, SIGTERM) ends the whole group
    viewer = subprocess.Popen(cmd, start_new_session=True)
    previous = signal.signal(signal.SIGTERM, lambda *_: (_ for _ in ()).throw(KeyboardInterrupt))
    try:
        viewer.wait()
    except KeyboardInterrupt:
        pass
    finally:
        signal.signal(signal.SIGTERM, previous)
        for sig in (signal.SIGTERM, signal.SIGKILL):
            try:
                os.killpg(viewer.pid, sig)
                viewer.wait(10)
                break
            except (ProcessLookupError, subprocess.TimeoutExpired):
                continue
