"""The console's layout: every panel, chart and button, built once on a viser server. The
handles come back as one `Layout` that console/server.py updates; the buttons send
Commands through `send`."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import viser
import viser.uplot as uplot

from app.events import LOSSES, Command


@dataclass(frozen=True)
class Layout:
    status: Any  # markdown: the state, the stage, the last primitive
    banner: Any  # markdown: a fault or the gate's refusal
    stage_end: Any  # markdown: why the last stage ended
    summary: Any  # markdown: the session's end
    buttons: dict[str, Any]  # start, pause, resume, stop, relabel-ok, relabel-bad
    sigma: Any  # the slider
    qmap: Any  # image: heightmap + the acting policy's Q1
    q2: Any  # chart: Q2 over the rotations
    support_map: Any  # image: the supporting policy's Q1
    values: Any  # chart: V^M against sigma
    rates: Any  # chart: rolling success, epsilon
    losses: Any  # chart
    timings: Any  # markdown: compute against motion
    plane: Any  # the 3D view's Q-map plane


def build_layout(
    server: viser.ViserServer,
    sigma_value: float,
    pixels: int,
    cell_m: float,
    status_text: str,
    send: Callable[[Command], None],
    relabel: Callable[[float], None],
) -> Layout:
    gui = server.gui
    gui.configure_theme(control_width="large", dark_mode=False)
    status = gui.add_markdown(status_text)
    banner = gui.add_markdown("", visible=False)
    stage_end = gui.add_markdown("", visible=False)  # why the last stage ended
    summary = gui.add_markdown("", visible=False)
    with gui.add_folder("Session"):
        buttons = {}
        for kind, label, colour in (
            ("start", "Start", "green"),
            ("pause", "Pause", "yellow"),
            ("resume", "Resume", "green"),
            ("stop", "Stop", "red"),
        ):
            button = gui.add_button(label, color=colour)
            button.on_click(lambda _e, k=kind: send(Command(k)))
            buttons[kind] = button
        ok = gui.add_button("Last pick: success", hint="relabel it in the replay memory")
        ok.on_click(lambda _e: relabel(1.0))
        bad = gui.add_button("Last pick: failure", hint="relabel it in the replay memory")
        bad.on_click(lambda _e: relabel(0.0))
        buttons["relabel-ok"], buttons["relabel-bad"] = ok, bad
        sigma = gui.add_slider(
            "sigma", 0.0, 1.0, 0.05, sigma_value, hint="the main policy acts while V^M >= sigma"
        )
        apply = gui.add_button("Apply sigma")
        apply.on_click(lambda _e: send(Command("sigma", float(sigma.value))))
    blank = np.zeros((pixels * 2, pixels * 2, 3), np.uint8)
    with gui.add_folder("Policy"):
        qmap = gui.add_image(blank, label="heightmap + Q1 (acting policy)", format="png")
        q2 = gui.add_uplot(
            (np.arange(16, dtype=np.float64), np.zeros(16)),
            (
                uplot.Series(label="rotation bin"),
                uplot.Series(label="Q2", stroke="#1f77b4", width=2),
            ),
            title="Q2 over the 16 rotations",
            scales={"x": uplot.Scale(time=False)},
            aspect=2.0,
        )
        support_map = gui.add_image(
            blank, label="supporting policy Q1 (when it acts)", format="png", visible=False
        )  # until it acts
    with gui.add_folder("Progress"):
        empty = (np.zeros(1), np.zeros(1), np.zeros(1), np.full(1, np.nan))
        values = gui.add_uplot(
            empty,
            (
                uplot.Series(label="step"),
                uplot.Series(label="V^M", stroke="#1f77b4", width=2),
                uplot.Series(label="sigma", stroke="#d62728", dash=(6, 4)),
                uplot.Series(
                    label="support acted",
                    stroke="#ff7f0e",
                    width=0,
                    points={"show": True, "size": 6},
                ),
            ),
            title="V^M against sigma",
            scales={"x": uplot.Scale(time=False)},
            aspect=2.0,
        )
        rates = gui.add_uplot(
            (np.zeros(1), np.zeros(1), np.zeros(1)),
            (
                uplot.Series(label="step"),
                uplot.Series(label="rolling success", stroke="#2ca02c", width=2),
                uplot.Series(label="epsilon", stroke="#7f7f7f"),
            ),
            title="success rate, epsilon",
            scales={"x": uplot.Scale(time=False)},
            aspect=2.0,
        )
        losses = gui.add_uplot(
            (np.zeros(1), *[np.full(1, np.nan)] * len(LOSSES)),
            (
                uplot.Series(label="step"),
                *[uplot.Series(label=name, stroke=c) for _, name, c in LOSSES],
            ),
            title="losses",
            scales={"x": uplot.Scale(time=False)},
            aspect=2.0,
        )
        timings = gui.add_markdown("")
    scene = server.scene
    scene.set_up_direction("+z")
    half = pixels * cell_m / 2
    # The main view: the heightmap with the acting policy's Q1 map as a plane under the
    # point cloud (image rows run along x, as the heightmap's), seen from above.
    plane = scene.add_image(
        "/qmap",
        blank,
        render_width=2 * half,
        render_height=2 * half,
        format="png",
        wxyz=(math.cos(math.pi / 4), 0.0, 0.0, math.sin(math.pi / 4)),
        position=(0.0, 0.0, -0.001),
    )
    # near enough that the plane spans ~3/4 of the view's height (viser's 75-degree
    # field of view), tilted 20 degrees so the objects' points show their height
    server.initial_camera.position = (-0.6 * half, 0.0, 1.6 * half)
    server.initial_camera.look_at = (0.0, 0.0, 0.0)
    server.initial_camera.up = (0.0, 0.0, 1.0)
    return Layout(
        status,
        banner,
        stage_end,
        summary,
        buttons,
        sigma,
        qmap,
        q2,
        support_map,
        values,
        rates,
        losses,
        timings,
        plane,
    )
