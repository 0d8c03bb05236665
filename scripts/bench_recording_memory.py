"""The recording's own memory: `Recorder` fed synthetic steps on one thread, no session.

A session logs a step every second or more, so rerun's batcher (a 200 ms tick) writes each
step's rows as their own chunks; `--rows-per-chunk 1` (RERUN_FLUSH_NUM_ROWS) makes this fast
loop do the same. `--footer` saves with rerun's footer, whose manifest keeps an entry for
every chunk until the file closes (the Recorder writes none). RSS at the start, every
`--every` steps, and after `close()`. Prints one JSON object.

    python scripts/bench_recording_memory.py --steps 3000 [--footer] [--rows-per-chunk 0]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def rss_mb() -> float:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 1e6


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--steps", type=int, default=3000)
    ap.add_argument("--every", type=int, default=500)
    ap.add_argument("--footer", action="store_true", help="rerun's footer, as before ccc9245")
    ap.add_argument(
        "--rows-per-chunk", type=int, default=1, help="0: rerun's default batching (no limit)"
    )
    args = ap.parse_args()
    if args.rows_per_chunk > 0:  # read when rerun starts its batcher
        os.environ["RERUN_FLUSH_NUM_ROWS"] = str(args.rows_per_chunk)
    from app.events import StepEvent
    from app.session import recording
    from app.session.memory import give_back_large_blocks

    give_back_large_blocks()  # as `train` runs
    if args.footer:
        import rerun as rr

        save = rr.RecordingStream.save
        rr.RecordingStream.save = lambda self, path, **kw: save(self, path)  # the default: footer
    rng = np.random.default_rng(0)
    samples = {0: rss_mb()}
    t0 = time.monotonic()
    with tempfile.TemporaryDirectory() as tmp:
        rec = recording.Recorder(Path(tmp) / "session.rrd", "bench", "block-pick")
        for i in range(1, args.steps + 1):
            rec(
                StepEvent(
                    step=i,
                    episode=i,
                    stage="main",
                    policy="main",
                    primitive="pick",
                    pixel=(5, 6),
                    rotation_bin=1,
                    reward=1.0,
                    success=True,
                    explored=False,
                    epsilon=0.1,
                    value=0.5,
                    main_value=0.5,
                    sigma=0.5,
                    losses={"q1": 0.1, "q2": 0.2},
                    compute_ms=1.0,
                    motion_ms=2.0,
                    rolling_success=0.5,
                    fault=None,
                    heightmap=(rng.random((128, 128)) * 0.05).astype(np.float32),
                    q1_map=rng.random((128, 128)).astype(np.float32),
                    q2=rng.random(16).astype(np.float32),
                )
            )
            if i % args.every == 0:
                samples[i] = rss_mb()
        rec.close()
        size_mb = (Path(tmp) / "session.rrd").stat().st_size / 1e6
    first = min(k for k in samples if k > 0)
    out = {
        "steps": args.steps,
        "footer": args.footer,
        "rows_per_chunk": args.rows_per_chunk,
        "rss_mb": {str(k): round(v, 1) for k, v in samples.items()},
        "rss_after_close_mb": round(rss_mb(), 1),
        f"growth_mb_from_step_{first}": round(samples[args.steps] - samples[first], 1),
        "file_mb": round(size_mb, 1),
        "wall_s": round(time.monotonic() - t0, 1),
    }
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
