"""The operator console (viser): a thin layer fed by the session's events.

Subscribed to the EventBus, it only copies each event into its state (cheap, on the bus's
thread); a render thread pushes images and plots to the browsers at most `max_hz` times a
second, latest value wins. Buttons send Commands back through `send`. Served offline from
the viser wheel, bound to 127.0.0.1 unless told otherwise.
"""

from __future__ import annotations

import base64
import contextlib
import io
import math
import socket
import threading
import time
from collections import deque
from collections.abc import Callable

import numpy as np
import viser
import viser.uplot as uplot

from app.events import (
    LOSSES,
    Command,
    Event,
    SessionEvent,
    State,
    StepEvent,
    lower_thread_priority,
)
from console.access import ConsoleError, TokenGate, free_port, is_loopback, new_token
from console.layout import build_layout
from console.render import Point, beep_wav, finite_range, overlay, point_cloud

HISTORY = 2000  # steps kept for the time-series plots (their scalars only)


_BEEP = base64.b64encode(beep_wav()).decode()


class Console:
    def __init__(
        self,
        send: Callable[[Command], None],
        task: str,
        sigma: float,
        host: str = "127.0.0.1",
        port: int = 8080,
        max_hz: float = 10.0,
        pixels: int = 128,
        height_m: float = 0.2,
        cell_m: float = 0.4 / 128,
        speed_scale: float = 1.0,
        token: str | None = None,
        log: Callable[[str], None] = print,
    ) -> None:
        """Beyond loopback (or with a `token`), browsers need the token (console.access)."""
        self.send = send
        self.task = task
        self.speed_scale = speed_scale
        self.public = not is_loopback(host)
        self.token = token or (new_token() if self.public else None)
        self._gate: TokenGate | None = None
        try:
            self._serve(host, port, log)
        except OSError as exc:
            raise ConsoleError(
                f"the console cannot listen on {host}:{port} ({exc}); choose "
                "another --host / --port, or --no-console"
            ) from None
        self.max_hz = max_hz
        self.height_m = height_m
        self.cell_m = cell_m
        self._lock = threading.Lock()
        self._latest: StepEvent | None = None
        self._latest_support: StepEvent | None = None
        self._latest_main: StepEvent | None = None
        self._history: deque[Point] = deque(maxlen=HISTORY)
        self._dirty = threading.Event()
        self._closed = threading.Event()
        self.renders = 0
        # The 3D view is the browser's costliest update (WebGL; software-rendered on a
        # headless box it took a whole core at 3 Hz): it follows every 2 s (objects only).
        self.cloud_period_s = 2.0
        self._cloud_at = -1e9
        self.plot_period_s = 1.0  # time series: once a second is plenty
        self._plots_at = -1e9
        self._published = 0
        self.state = State.IDLE
        self._modal = None
        self._ranges: dict[int, tuple[float, float]] = {}
        self._build(sigma, pixels)
        self._thread = threading.Thread(
            target=self._render_loop, name="console-render", daemon=True
        )
        self._thread.start()

    def _serve(self, host: str, port: int, log: Callable[[str], None]) -> None:
        inner_host, inner_port = (
            (host, port)
            if self.token is None
            else ("127.0.0.1", free_port("127.0.0.1", 20000 + port % 10000))
        )
        with contextlib.redirect_stdout(io.StringIO()):  # viser prints its own banner anyway
            self.server = viser.ViserServer(
                host=inner_host, port=inner_port, label="symrl-robot", verbose=False
            )
        self.port = self.server.get_port()  # viser moves to the next port when this one is busy
        self.host = host
        if self.token is not None:
            try:
                self.port = free_port(host, port)
                self._gate = TokenGate(host, self.port, self.server.get_port(), self.token, log)
            except OSError:
                with contextlib.redirect_stdout(io.StringIO()):
                    self.server.stop()
                raise

    @property
    def url(self) -> str:
        shown = socket.gethostname() if self.host in ("0.0.0.0", "::") else self.host
        return f"http://{shown}:{self.port}" + (f"/?token={self.token}" if self.token else "")

    # -- layout (console/layout.py) ---------------------------------------------------------------
    def _build(self, sigma: float, pixels: int) -> None:
        self.ui = build_layout(
            self.server,
            sigma,
            pixels,
            self.cell_m,
            self._status_text(None),
            self.send,
            self._relabel,
        )
        self._refused = False  # the gate's banner stays up through the stop that follows
        self._enable_for(State.IDLE)

    # which command each state accepts (app/session/runner.py acts on the others only later)
    ENABLED = {
        State.IDLE: {"start", "stop"},
        State.RUNNING: {"pause", "stop", "relabel"},
        State.PAUSED: {"resume", "stop", "relabel"},
        State.AWAITING_OPERATOR: {"stop", "relabel"},
        State.FAULTED: {"resume", "stop"},
        State.STOPPING: set(),
        State.STOPPED: set(),
    }

    def _enable_for(self, state: State) -> None:
        allowed = self.ENABLED.get(state, set())
        for kind, button in self.ui.buttons.items():
            button.disabled = kind.split("-")[0] not in allowed

    def show_summary(self, text: str) -> None:
        """The session's end: what it did and where the run lives, until the process ends."""
        self.ui.summary.content = text
        self.ui.summary.visible = True

    def _relabel(self, reward: float) -> None:
        with self._lock:
            last = self._latest_main
        if last is not None:  # the pick the operator saw, even if the loop moved on
            self.send(Command("relabel", reward, step=last.step, episode=last.episode))

    # -- events (bus thread): copy and mark dirty ------------------------------------------------
    def __call__(self, event: Event) -> None:
        if isinstance(event, StepEvent):
            with self._lock:
                self._latest = event
                if event.policy == "support":
                    self._latest_support = event
                else:
                    self._latest_main = event
                self._published += 1
                self._history.append(Point.of(self._published, event))
            self._dirty.set()
        else:
            self._on_session_event(event)

    def _on_session_event(self, e: SessionEvent) -> None:
        if e.state is not None:
            self.state = e.state
            self._enable_for(e.state)
        if e.kind == "prompt" and e.state is State.AWAITING_OPERATOR:
            self._open_prompt(e.text, e.image)
        elif e.kind == "prompt-answered":
            self._close_prompt()
        if e.kind == "fault":
            self.ui.banner.content = (
                f"**Fault:** {e.text}  \nClear the cause at the cell, then "
                "press **Resume** to retry, or **Stop** to end the session."
            )
            self.ui.banner.visible = True
        elif e.kind == "refused":  # the gate: stage 2 did not start on this main policy
            self.ui.banner.content = f"**Stage 2 not started:** {e.text}"
            self.ui.banner.visible = self._refused = True
        elif e.kind == "stage":
            self.ui.stage_end.content = f"**Stage ended.** {e.text}"
            self.ui.stage_end.visible = True
        elif e.kind == "evidence":  # mid-stage: e.g. a main at chance exploring again
            self.ui.stage_end.content = f"**Evidence.** {e.text}"
            self.ui.stage_end.visible = True
        elif e.state is not None and e.state is not State.FAULTED and not self._refused:
            self.ui.banner.visible = False
        with self._lock:
            latest = self._latest
        self.ui.status.content = self._status_text(latest, e.text)

    def _open_prompt(self, instruction: str, image: np.ndarray | None = None) -> None:
        self._close_prompt()
        modal = self.server.gui.add_modal("Reset the scene")
        with modal:
            self.server.gui.add_markdown(
                f"**{instruction}**  \nThen press confirm. Unanswered, the session pauses."
            )
            if image is not None:
                self.server.gui.add_image(
                    np.ascontiguousarray(image[..., :3], np.uint8),
                    label="side camera, last frame",
                    format="jpeg",
                )
            self.server.gui.add_html(
                f'<audio autoplay src="data:audio/wav;base64,{_BEEP}"></audio>'
            )
            confirm = self.server.gui.add_button("Scene is ready: confirm", color="green")
            confirm.on_click(lambda _e: self.send(Command("reset-done")))
        self._modal = modal

    def _close_prompt(self) -> None:
        if self._modal is not None:
            self._modal.close()
            self._modal = None

    def _status_text(self, e: StepEvent | None, note: str = "") -> str:
        head = f"### symrl-robot · {self.task}\n**state: {self.state.value}**"
        if self.speed_scale != 1.0:
            head += f" · arm at **{self.speed_scale:.0%} speed**"
        if e is not None:
            head += (
                f" · stage {e.stage} · step {e.step} · episode {e.episode} · "
                f"{e.policy} acted ({e.primitive})"
            )
            if e.grasp_6dof is not None:
                head += f"  \n{e.grasp_text()}"
        return head + (f"  \n{note}" if note else "")

    # -- rendering (own thread, <= max_hz) ------------------------------------------------------
    def _render_loop(self) -> None:
        lower_thread_priority()
        period = 1.0 / self.max_hz
        while not self._closed.is_set():
            if not self._dirty.wait(timeout=0.5):
                continue
            t0 = time.monotonic()
            self._dirty.clear()
            try:
                self._render()
            except Exception:  # a browser that went away mid-update; the next render retries
                pass
            self.renders += 1
            time.sleep(max(0.0, period - (time.monotonic() - t0)))

    def _render(self) -> None:
        with self._lock:
            e, sup, hist = self._latest, self._latest_support, list(self._history)
        if e is None:
            return
        if e.heightmap is not None:
            image = overlay(
                e.heightmap, e.q1_map, e.pixel, height_m=self.height_m, yaw_rad=self._yaw(e)
            )
            self.ui.qmap.image = image
            self.ui.qmap.label = f"heightmap + Q1 ({e.policy} policy, {e.primitive})"
            if time.monotonic() - self._cloud_at >= self.cloud_period_s:
                # the 3D view's plane and points together, so they show the same scene
                self.ui.plane.image = image[::-1]  # the plane's first row lies at its -y edge
                self._point_cloud(e.heightmap)
                self._cloud_at = time.monotonic()
        if e.q2 is not None and e.q2.size > 1:
            self.ui.q2.data = (np.arange(e.q2.size, dtype=np.float64), e.q2.astype(np.float64))
        if sup is not None and sup.heightmap is not None:
            self.ui.support_map.image = overlay(
                sup.heightmap, sup.q1_map, sup.pixel, height_m=self.height_m, yaw_rad=self._yaw(sup)
            )
            self.ui.support_map.visible = True
        if time.monotonic() - self._plots_at >= self.plot_period_s:
            self._plots_at = time.monotonic()
            self._plots(hist)
        self.ui.status.content = self._status_text(e)

    @staticmethod
    def _yaw(e: StepEvent) -> float | None:
        """Grasping primitives carry a rotation: bin k of 16 over [0, pi)."""
        return e.rotation_bin * math.pi / 16 if e.primitive in ("pick", "place") else None

    def _set(self, plot, data: tuple) -> None:
        """uPlot finds no range in a series that is all NaN ("support acted" in stage 1, a
        planar policy's Q2 loss) and then draws nothing: the y range is set here, from the
        finite values, and only widened (each change of scales re-creates the chart)."""
        lo, hi = finite_range(*data[1:])
        old = self._ranges.get(id(plot))
        if old is None or lo < old[0] or hi > old[1]:
            span = hi - lo
            new = (
                (lo - 0.1 * span, hi + 0.3 * span)
                if old is None
                else (min(lo, old[0]) - 0.1 * span, max(hi, old[1]) + 0.3 * span)
            )
            self._ranges[id(plot)] = new
            plot.scales = {
                "x": uplot.Scale(time=False, auto=True),
                "y": uplot.Scale(auto=False, range=new),
            }
        plot.data = data

    def _plots(self, hist: list[Point]) -> None:
        steps = np.array([h.n for h in hist], dtype=np.float64)
        e = hist[-1]
        v = np.array([h.main_value for h in hist])
        acted = np.array([h.main_value if h.policy == "support" else np.nan for h in hist])
        self._set(self.ui.values, (steps, v, np.array([h.sigma for h in hist]), acted))
        self._set(
            self.ui.rates,
            (
                steps,
                np.array([h.rolling_success for h in hist]),
                np.array([h.epsilon for h in hist]),
            ),
        )
        self._set(
            self.ui.losses,
            (
                steps,
                *[np.array([h.losses.get(k, np.nan) for h in hist]) for k, _, _ in LOSSES],
            ),
        )
        recent = hist[-50:]
        self.ui.timings.content = (
            f"rolling success **{e.rolling_success:.2f}** · epsilon {e.epsilon:.2f} · "
            f"V^M {e.main_value:.2f} vs sigma {e.sigma:.2f}  \n"
            f"compute {np.median([h.compute_ms for h in recent]):.0f} ms · motion "
            f"{np.median([h.motion_ms for h in recent]):.0f} ms (medians of the last "
            f"{len(recent)} steps)"
        )

    def _point_cloud(self, heightmap: np.ndarray) -> None:
        pts, colours, size = point_cloud(heightmap, self.cell_m)
        self.server.scene.add_point_cloud("/workspace", pts, colours, point_size=size)

    def close(self) -> None:
        if self._gate is not None:
            self._gate.close()
        self._closed.set()
        self._dirty.set()
        self._thread.join(timeout=5)
        with contextlib.redirect_stdout(io.StringIO()):
            self.server.stop()
