"""The session recording: RUN_DIR/session.rrd (Rerun), written by one subscriber thread.

Per step: the heightmap the policy saw (PNG, millimetres), the acting policy's Q1 map (PNG,
colour-mapped) with the chosen pixel, Q2, the scalars (V^M, sigma, reward, losses, epsilon,
timings) and the step's fields as one `step` entity; events (resets, prompts, faults,
operator actions, state changes) as a text log. Rerun's time cursor is per thread, hence
one thread logs everything. A resumed session writes session-2.rrd, -3, ... beside it.
"""

from __future__ import annotations

import math
import os
from pathlib import Path

import cv2
import numpy as np

from app.colours import colour_map
from app.events import Event, SessionEvent, StepEvent

APP_ID = "symrl-robot"


def heightmap_png(heightmap: np.ndarray) -> bytes:
    mm = np.clip(np.rint(heightmap * 1000.0), 0, 65535).astype(np.uint16)
    return cv2.imencode(".png", mm)[1].tobytes()


def q_map_png(q1_map: np.ndarray, lo: float = 0.0, hi: float = 1.0) -> bytes:
    """A Q-map as a PNG in the console's colours (app.colours), clipped to [lo, hi]."""
    rgb = colour_map(q1_map, lo, hi)
    return cv2.imencode(".png", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))[1].tobytes()


def next_recording_path(run_path: Path) -> Path:
    path, n = run_path / "session.rrd", 1
    while path.exists():
        n += 1
        path = run_path / f"session-{n}.rrd"
    return path


class Recorder:
    """An EventBus handler. Call `close()` from the same subscriber's thread's owner."""

    def __init__(self, path: Path, recording_id: str, task: str) -> None:
        # rerun warns once that a footerless file is slower to seek; the user's RUST_LOG wins
        os.environ.setdefault("RUST_LOG", "warn,re_log_encoding::rrd::file_sink=error")
        import rerun as rr
        import rerun.blueprint as rrb

        self.rr = rr
        self.path = Path(path)
        self.rec = rr.RecordingStream(APP_ID, recording_id=recording_id)
        # No footer: its manifest holds an entry for every chunk written until the file
        # closes, and a session writes a chunk per entity per step (about 45 kB a step,
        # scripts/bench_recording_memory.py). The viewer reads a footerless file whole, as
        # it reads the file a kill -9 leaves.
        self.rec.save(str(self.path), write_footer=False)
        self.rec.send_blueprint(
            rrb.Blueprint(
                rrb.Horizontal(
                    rrb.Vertical(
                        rrb.Spatial2DView(origin="/scene", name=f"{task}: heightmap, Q1"),
                        rrb.BarChartView(origin="/q2", name="Q2 over rotations"),
                    ),
                    rrb.Vertical(
                        rrb.TimeSeriesView(origin="/confidence", name="V^M vs sigma"),
                        rrb.TimeSeriesView(origin="/training", name="reward, losses"),
                        rrb.TimeSeriesView(origin="/timing", name="compute vs motion (ms)"),
                        rrb.TextLogView(origin="/events", name="events"),
                    ),
                    column_shares=[3, 2],
                ),
                collapse_panels=True,
            )
        )
        self.steps = 0
        self._step = 0

    def __call__(self, event: Event) -> None:
        if isinstance(event, StepEvent):
            self._log_step(event)
        else:
            self._log_event(event)

    def _log_step(self, e: StepEvent) -> None:
        rr, rec = self.rr, self.rec
        self._step += 1  # one entry per published step, across both stages
        rec.set_time("step", sequence=self._step)
        if e.heightmap is not None:
            rec.log(
                "scene/heightmap",
                rr.EncodedDepthImage(
                    heightmap_png(e.heightmap), media_type="image/png", meter=1000.0
                ),
            )
        if e.q1_map is not None:
            rec.log(
                "scene/q1",
                rr.EncodedImage(
                    contents=q_map_png(e.q1_map),
                    media_type="image/png",
                    opacity=0.5,
                    draw_order=1.0,
                ),
            )
        rec.log(
            "scene/action",
            rr.Points2D(
                [[e.pixel[1], e.pixel[0]]], radii=2.0, labels=[f"{e.policy}: {e.primitive}"]
            ),
        )
        if e.q2 is not None and e.q2.size > 1:
            rec.log("q2", rr.BarChart(np.asarray(e.q2, dtype=np.float32)))
        if e.grasp_6dof is not None:  # Drag-Pick's z and tilts, as executed
            z, phi, theta = e.grasp_6dof
            rec.log("grasp/tip_z_m", rr.Scalars(z))
            rec.log("grasp/phi_deg", rr.Scalars(math.degrees(phi)))
            rec.log("grasp/theta_deg", rr.Scalars(math.degrees(theta)))
        rec.log("confidence/V_main", rr.Scalars(e.main_value))
        rec.log("confidence/sigma", rr.Scalars(e.sigma))
        rec.log(f"confidence/acted_{e.policy}", rr.Scalars(e.main_value))
        rec.log("training/reward", rr.Scalars(e.reward))
        rec.log("training/rolling_success", rr.Scalars(e.rolling_success))
        rec.log("training/epsilon", rr.Scalars(e.epsilon))
        for name, value in e.losses.items():
            if math.isfinite(value):
                rec.log(f"training/{name}", rr.Scalars(value))
        rec.log("timing/compute_ms", rr.Scalars(e.compute_ms))
        rec.log("timing/motion_ms", rr.Scalars(e.motion_ms))
        rec.log(
            "step",
            rr.AnyValues(
                stage_step=e.step,
                episode=e.episode,
                stage=e.stage,
                policy=e.policy,
                primitive=e.primitive,
                row=e.pixel[0],
                col=e.pixel[1],
                rotation_bin=e.rotation_bin,
                level=e.level,
                reward=e.reward,
                success=e.success,
                explored=e.explored,
                value=e.value,
                main_value=e.main_value,
                sigma=e.sigma,
                fault=e.fault or "",
            ),
        )
        self.steps += 1

    def _log_event(self, e: SessionEvent) -> None:
        level = {"fault": "ERROR", "prompt": "WARN"}.get(e.kind, "INFO")
        self.rec.set_time("step", sequence=self._step)
        state = f" [{e.state.value}]" if e.state is not None else ""
        self.rec.log("events", self.rr.TextLog(f"{e.kind}{state}: {e.text}", level=level))

    def close(self) -> None:
        self.rec.flush()
        self.rec.disconnect()
