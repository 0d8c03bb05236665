"""Replay journal cost: milliseconds per appended transition (flush + fsync) and the time to
load a journal back on resume. Prints one JSON object."""

from __future__ import annotations

import argparse
import json
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np

from app.storage.journal import Counters, ReplayJournal
from learning.replay import ReplayMemory, Transition


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--transitions", type=int, default=500)
    args = ap.parse_args()
    rng = np.random.default_rng(0)
    hm = np.zeros((128, 128), np.float32)
    with tempfile.TemporaryDirectory() as tmp:
        journal = ReplayJournal(Path(tmp) / "main.bin")
        times = []
        for i in range(args.transitions):
            hm[:] = 0
            r, c = rng.integers(10, 110, 2)
            hm[r : r + 12, c : c + 30] = 0.035
            item = ReplayMemory.encode(Transition(hm, 0, (int(r), int(c)), 3, 1.0, hm, 0, True))
            t0 = time.perf_counter()
            journal.append(item, Counters(i + 1, i + 1))
            times.append(time.perf_counter() - t0)
        journal.close()
        size = (Path(tmp) / "main.bin").stat().st_size
        t0 = time.perf_counter()
        loaded = ReplayJournal(Path(tmp) / "main.bin").load_into(ReplayMemory())
        load_s = time.perf_counter() - t0
    print(
        json.dumps(
            {
                "transitions": loaded.transitions,
                "append_ms_p50": round(statistics.median(times) * 1e3, 3),
                "append_ms_p95": round(float(np.percentile(times, 95)) * 1e3, 3),
                "bytes_per_transition": round(size / args.transitions, 1),
                "load_ms_per_1000": round(load_s / args.transitions * 1e6, 1),
            }
        )
    )


if __name__ == "__main__":
    main()
