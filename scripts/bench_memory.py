"""Memory through one session: RSS at the start and every `--every` steps of a Block-Pick
main stage with the console and the recording on (as `train` runs them), and with
`--trace` what holds the growth (tracemalloc: the top allocation sites between the first
sample after `--from-step` and the end), and with `--memray FILE` what native code holds it
too (memray, not a dependency: `pip install memray` beside the project; the allocations made
from `--from-step` on and still live at the end, read with `memray table --leaks FILE`; run
with PYTHONMALLOC=malloc). Prints one JSON object.

    python scripts/bench_memory.py --steps 2000 --every 250 [--trace] [--glibc-default]
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
import tracemalloc
from pathlib import Path

import torch


def rss_mb() -> float:
    with open("/proc/self/statm") as f:
        pages = int(f.read().split()[1])
    return pages * os.sysconf("SC_PAGE_SIZE") / 1e6


def vm_hwm_mb() -> float:
    with open("/proc/self/status") as f:
        line = next(line for line in f if line.startswith("VmHWM:"))
    return int(line.split()[1]) * 1024 / 1e6  # kB (KiB) to MB, as rss_mb


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--steps", type=int, default=2000)
    ap.add_argument("--every", type=int, default=250)
    ap.add_argument("--from-step", type=int, default=500, help="growth measured from here")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--port", type=int, default=8795)
    ap.add_argument("--no-console", action="store_true")
    ap.add_argument("--no-record", action="store_true")
    ap.add_argument("--trace", action="store_true", help="tracemalloc (slower)")
    ap.add_argument("--memray", metavar="FILE", help="memray's native leaks from --from-step")
    ap.add_argument(
        "--glibc-default",
        action="store_true",
        help="without app.session.memory's allocator setting",
    )
    args = ap.parse_args()
    torch.set_num_threads(1)
    if not args.glibc_default:  # as `train` runs (app.commands.common.one_torch_thread)
        from app.session.memory import give_back_large_blocks

        give_back_large_blocks()

    from app.domains.backends import make_cell
    from app.domains.tasks import get_task
    from app.events import EventBus, StepEvent
    from app.session.recording import Recorder
    from app.session.runner import Session
    from app.storage.plots import plot_writer
    from app.storage.runs import RunConfig, RunDir
    from app.training.supervisor import MainPolicyTrainer
    from learning.agent import ASRAgent
    from robot.workspace import Workspace

    spec = get_task("block-pick")
    config = RunConfig(
        task=spec.name, seed=args.seed, steps=args.steps, stages=("main",), stop_on_evidence=False
    )
    samples: dict[int, float] = {0: rss_mb()}
    backlog: dict[int, dict[str, int]] = {}  # events queued per subscriber at each sample
    subs = []
    snapshots: dict[str, tracemalloc.Snapshot] = {}
    if args.trace:
        tracemalloc.start(8)
    trackers: list = []
    if args.memray:
        try:
            import memray
        except ImportError:
            raise SystemExit("--memray needs memray (pip install memray)") from None
    with tempfile.TemporaryDirectory() as tmp:
        run = RunDir.create(Path(tmp) / "run", config)
        cell = make_cell("sim", Workspace(), spec, args.seed)
        agent = ASRAgent(config.agent, seed=args.seed)
        trainer = MainPolicyTrainer(config, spec, cell, agent, run)
        bus = EventBus()
        session = Session(cell, [trainer], bus)

        def sample(event) -> None:
            if not isinstance(event, StepEvent):
                return
            if event.step % args.every == 0 or event.step == args.steps:
                samples[event.step] = rss_mb()
                backlog[event.step] = {s.name[len("events-") :]: s.queue.qsize() for s in subs}
            if args.trace and event.step == args.from_step:
                snapshots["from"] = tracemalloc.take_snapshot()
            if args.memray and event.step == args.from_step:
                tracker = memray.Tracker(
                    args.memray,
                    native_traces=True,
                    file_format=memray.FileFormat.AGGREGATED_ALLOCATIONS,
                )
                tracker.__enter__()  # ended after the session, below
                trackers.append(tracker)

        bus.subscribe(sample, "memory")
        recorder = console = None
        if not args.no_record:
            recorder = Recorder(run.recording_path, run.path.name, spec.name)
            subs.append(bus.subscribe(recorder, "recorder"))
        if not args.no_console:
            from console.server import Console

            console = Console(session.send, spec.name, spec.sigma, port=args.port)
            subs.append(bus.subscribe(console, "console", maxsize=256))
        t0 = time.monotonic()
        session.run()
        wall = time.monotonic() - t0
        for tracker in trackers:
            tracker.__exit__(None, None, None)
        bus.close()  # every subscriber has seen every event
        plot_writer().flush()  # its thread writes into the run directory
        if args.trace:
            snapshots["end"] = tracemalloc.take_snapshot()
        if recorder is not None:
            recorder.close()
        if console is not None:
            console.close()
        cell.close()
    out = {
        "steps": args.steps,
        "console": not args.no_console,
        "recording": not args.no_record,
        "glibc_default": args.glibc_default,
        "wall_s": round(wall, 1),
        "rss_mb": {str(k): round(v, 1) for k, v in sorted(samples.items())},
        "peak_rss_mb": round(max(samples.values()), 1),
        "vm_hwm_mb": round(vm_hwm_mb(), 1),  # the kernel's peak, between samples too
        "backlog": {str(k): v for k, v in sorted(backlog.items())},
        "dropped": {s.name[len("events-") :]: s.dropped for s in subs},
    }
    start = min((k for k in samples if k >= args.from_step), default=None)
    if start is not None:
        out[f"growth_mb_from_step_{start}"] = round(samples[max(samples)] - samples[start], 1)
    if args.trace and "from" in snapshots:
        stats = snapshots["end"].compare_to(snapshots["from"], "traceback")
        grown = [s for s in stats if s.size_diff > 0][:10]
        out["growth_sites"] = [  # the innermost frames first
            {
                "kib": round(s.size_diff / 1024, 1),
                "where": [f"{f.filename.split('/')[-1]}:{f.lineno}" for f in s.traceback][::-1][:4],
            }
            for s in grown
        ]
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
