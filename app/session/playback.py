"""Reading a session back from its recordings (RUN_DIR/session*.rrd) for `symrl-robot review`."""

from __future__ import annotations

import warnings
from collections import Counter
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path


@dataclass
class SessionSummary:
    recordings: list[Path]
    steps: int = 0
    by_policy: Counter = field(default_factory=Counter)
    main_picks: int = 0
    main_successes: int = 0
    last_step: dict[str, int] = field(default_factory=dict)  # stage -> its last step counter
    events: Counter = field(default_factory=Counter)  # kind -> count
    faults: list[str] = field(default_factory=list)

    @property
    def pick_success_rate(self) -> float:
        return self.main_successes / self.main_picks if self.main_picks else 0.0


def recordings_of(run_path: Path) -> list[Path]:
    files = sorted(
        Path(run_path).glob("session*.rrd"), key=lambda p: (len(p.name), p.name)
    )  # session.rrd, session-2.rrd, ...
    return files


def read_chunks(path: Path) -> Iterator:
    """Every chunk of one recording, in file order.

    The recorder writes no footer (app.session.recording) and a killed session never
    writes one, so the file is read whole: `RrdReader.store()` refuses footerless files.
    """
    from rerun.chunk import RrdReader

    with warnings.catch_warnings():  # "no footer/manifest: a legacy format": expected here
        warnings.filterwarnings("ignore", message="RRD file has no footer")
        reader = RrdReader(path)
    yield from reader.stream()


def _column(batch, name):
    return batch.column(name).to_pylist() if name in batch.schema.names else []


def _flat(values):
    return [v[0] if isinstance(v, list) and v else v for v in values]


def summarise(run_path: Path) -> SessionSummary:
    """Counts from the recordings alone (they are what the operator reviews)."""
    summary = SessionSummary(recordings_of(run_path))
    for path in summary.recordings:
        for chunk in read_chunks(path):
            batch = chunk.to_record_batch()
            if chunk.entity_path == "/step":
                policies = _flat(_column(batch, "policy"))
                successes = _flat(_column(batch, "success"))
                stages = _flat(_column(batch, "stage"))
                steps = _flat(_column(batch, "stage_step"))
                summary.steps += len(policies)
                summary.by_policy.update(policies)
                for policy, ok, stage, step in zip(policies, successes, stages, steps):
                    summary.last_step[stage] = max(summary.last_step.get(stage, 0), int(step))
                    if policy == "main":
                        summary.main_picks += 1
                        summary.main_successes += bool(ok)
            elif chunk.entity_path == "/events":
                for text in _flat(_column(batch, "TextLog:text")):
                    kind = text.split(":", 1)[0].split(" [", 1)[0]
                    summary.events[kind] += 1
                    if kind == "fault":
                        summary.faults.append(text)
    return summary
