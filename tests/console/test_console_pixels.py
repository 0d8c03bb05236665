"""The console's pixels in a real headless browser during a main-policy session: every chart
draws its lines from its first points (V^M against sigma among them, though "support acted"
is all NaN in stage 1), every image shows drawn content, and the buttons follow the state."""

import threading

import cv2
import numpy as np

from app.domains.backends import make_cell
from app.domains.tasks import get_task
from app.events import EventBus, State, StepEvent
from app.session.runner import Session, SessionOptions
from app.storage.runs import RunConfig, RunDir
from app.training.supervisor import MainPolicyTrainer
from learning.agent import ASRAgent
from tests.console.test_console_browser import ARGS, CHROMIUM, _wait, end_session, pytestmark  # noqa: F401

try:
    from playwright.sync_api import sync_playwright
except ImportError:  # pragma: no cover
    sync_playwright = None

PLANE_LOW_RGB = (24, 45, 78)  # the plane's empty table in the 3D view (headless chromium)
SERIES = {
    "V^M against sigma": ["#1f77b4", "#d62728"],
    "success rate, epsilon": ["#2ca02c"],
    "losses": ["#9467bd"],
    "Q2 over the 16 rotations": ["#1f77b4"],
}


def _rgb(hex_colour: str) -> np.ndarray:
    return np.array([int(hex_colour[i : i + 2], 16) for i in (1, 3, 5)])


def _pixels_of(png: bytes, hex_colour: str, tol: int = 40) -> int:
    bgr = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR)
    rgb = bgr[..., ::-1].astype(int)
    return int((np.abs(rgb - _rgb(hex_colour)).max(axis=-1) < tol).sum())


def _shot(page, locator) -> bytes:
    """The element's pixels, from a page screenshot (the element itself may be re-rendered
    while it is being shot)."""
    for _ in range(20):
        box = locator.bounding_box()
        if box and box["width"] > 0:
            return page.screenshot(clip=box)
        page.wait_for_timeout(100)
    raise AssertionError("element not laid out")


def _plane_extent(png: bytes) -> float:
    """The share of the image's height that the Q-map plane spans: rows holding its empty
    table's colour (the colour map's low end, as lit), left of the GUI panel."""
    rgb = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR)[..., ::-1].astype(int)
    left = rgb[:, : int(rgb.shape[1] * 0.6)]
    table = np.abs(left - np.array(PLANE_LOW_RGB)).max(axis=-1) < 20
    rows = np.flatnonzero(table.any(axis=1))
    return 0.0 if rows.size == 0 else (rows[-1] - rows[0] + 1) / rgb.shape[0]


def _std(png: bytes) -> float:
    return float(cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_GRAYSCALE).std())


def test_every_chart_and_image_draws(workspace, tmp_path):
    from console.server import Console

    spec = get_task("block-push")
    config = RunConfig(task=spec.name, seed=4, steps=400, stages=("main",), train_start=4)
    run = RunDir.create(tmp_path / "run", config)
    cell = make_cell("sim", workspace, spec, 4)
    trainer = MainPolicyTrainer(config, spec, cell, ASRAgent(config.agent, seed=4), run)
    bus = EventBus()
    session = Session(
        cell, [trainer], bus, SessionOptions(operator="auto", interactive=True, wait_for_start=True)
    )
    console = Console(session.send, spec.name, spec.sigma, port=8766)
    console.plot_period_s = 0.2
    bus.subscribe(console, "console", maxsize=256)
    steps = []
    bus.subscribe(lambda e: steps.append(e) if isinstance(e, StepEvent) else None, "count")
    thread = threading.Thread(target=session.run, daemon=True)
    try:
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=CHROMIUM, args=ARGS)
            page = browser.new_page(viewport={"width": 1400, "height": 2600})
            page.goto(console.url)
            page.get_by_text("state: idle").first.wait_for(timeout=30_000)
            thread.start()
            start = page.get_by_role("button", name="Start")
            pause = page.get_by_role("button", name="Pause")
            _wait(lambda: start.is_enabled() and pause.is_disabled())  # idle: Start only
            start.click()
            _wait(lambda: len(steps) >= 14, 120)
            _wait(lambda: pause.is_enabled() and start.is_disabled())
            page.wait_for_timeout(1500)  # the plots follow at most every plot_period_s
            page.screenshot(path=str(tmp_path / "console.png"))
            for title, colours in SERIES.items():
                png = _shot(page, page.locator(".uplot", has_text=title).first)
                for colour in colours:
                    assert _pixels_of(png, colour) > 30, (title, colour, tmp_path)
            images = page.locator("img").filter(visible=True)  # the heightmap + Q1 panel; the
            panels = [
                images.nth(i)
                for i in range(images.count())  # support's once it acted
                if (images.nth(i).bounding_box() or {"width": 0})["width"] > 150
            ]
            assert panels  # (the title bar's small logo is an image too)
            for panel in panels:
                assert _std(_shot(page, panel)) > 3  # a blank one is a flat colour (std 0)
            # the 3D view (the page's largest canvas): the Q-map plane under the objects
            canvases = page.locator("canvas").filter(visible=True)
            sizes = [
                (b["width"] * b["height"], i)
                for i in range(canvases.count())
                if (b := canvases.nth(i).bounding_box())
            ]
            assert _std(_shot(page, canvases.nth(max(sizes)[1]))) > 10
            # read from across the cell: at 1600 x 1000 the plane spans most of the height
            page.set_viewport_size({"width": 1600, "height": 1000})
            extent = 0.0
            for _ in range(40):  # the canvas re-renders at the new size when the page can
                page.wait_for_timeout(500)
                extent = _plane_extent(_shot(page, canvases.nth(max(sizes)[1])))
                if extent > 0.6:
                    break
            assert extent > 0.6
            page.get_by_role("button", name="Stop").click()
            thread.join(60)
            assert session.state is State.STOPPED
            browser.close()
    finally:
        end_session(thread, session, bus, console, cell)
