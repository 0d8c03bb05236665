"""What the console draws, as pure functions of the session's events: the heightmap with
the Q1 map and the chosen action (`overlay`), the objects as points over it
(`point_cloud`), the charts' scalars of a step (`Point`, no maps), a finite y range for
uPlot, and the prompt's beep. console/server.py pushes them to the browsers.
"""

from __future__ import annotations

import io
import math
import wave
from typing import NamedTuple

import numpy as np

from app.colours import colour_map
from app.events import StepEvent


class Point(NamedTuple):
    """What the charts draw of one step: a StepEvent without its maps (about 130 KB of
    heightmap and Q-maps each, 260 MB over the history)."""

    n: int
    policy: str
    main_value: float
    sigma: float
    rolling_success: float
    epsilon: float
    losses: dict
    compute_ms: float
    motion_ms: float

    @classmethod
    def of(cls, n: int, e: StepEvent) -> Point:
        return cls(
            n,
            e.policy,
            e.main_value,
            e.sigma,
            e.rolling_success,
            e.epsilon,
            dict(e.losses),
            e.compute_ms,
            e.motion_ms,
        )


def overlay(
    heightmap: np.ndarray,
    q1_map: np.ndarray | None,
    pixel: tuple[int, int] | None,
    scale: int = 2,
    height_m: float = 0.2,
    yaw_rad: float | None = None,
) -> np.ndarray:
    """The heightmap in grey with the Q1 map blended over it and the chosen pixel marked (a
    cross; with `yaw_rad`, the jaws' closing line through it): an [H*scale, W*scale, 3]
    uint8 image (row = image row, as in the heightmap)."""
    grey = np.clip(heightmap / height_m, 0, 1)[..., None] * 255 * np.ones(3)
    q = None if q1_map is None else np.asarray(q1_map, dtype=np.float64)
    if q is not None and np.isfinite(q).any():  # its own range, so a flat early map shows
        lo, hi = np.nanmin(q), np.nanmax(q)
        q = (q - lo) / (hi - lo) if hi > lo else np.zeros_like(q)
    img = grey if q is None else 0.45 * grey + 0.55 * colour_map(q)
    img = np.repeat(np.repeat(img.astype(np.uint8), scale, 0), scale, 1)
    if pixel is None:
        return img
    r, c = pixel[0] * scale + scale // 2, pixel[1] * scale + scale // 2
    if yaw_rad is not None:  # closing axis: (dx, dy) = (-sin, cos), rows along x
        dr, dc = -math.sin(yaw_rad), math.cos(yaw_rad)
        _line(img, r, c, dr, dc, 11 * scale, (0, 0, 0), 2)
        _line(img, r, c, dr, dc, 11 * scale, (255, 255, 255), 1)
    for dr, dc in ((0, 1), (1, 0)):  # a white cross with a black outline
        _line(img, r, c, dr, dc, 7, (0, 0, 0), 1)
    for dr, dc in ((0, 1), (1, 0)):
        _line(img, r, c, dr, dc, 6, (255, 255, 255), 0)
    return img


def _line(
    img: np.ndarray,
    r: int,
    c: int,
    dr: float,
    dc: float,
    half: int,
    colour: tuple[int, int, int],
    width: int,
) -> None:
    for k in range(-half, half + 1):
        rr, cc = int(round(r + dr * k)), int(round(c + dc * k))
        if 0 <= rr < img.shape[0] and 0 <= cc < img.shape[1]:
            img[max(rr - width, 0) : rr + width + 1, max(cc - width, 0) : cc + width + 1] = colour


def finite_range(*series: np.ndarray, pad: float = 0.05) -> tuple[float, float]:
    """A y range over the finite values of all series (uPlot finds none in all-NaN data,
    and then draws nothing)."""
    values = np.concatenate([np.asarray(v, dtype=np.float64).ravel() for v in series])
    values = values[np.isfinite(values)]
    if not len(values):
        return (0.0, 1.0)
    lo, hi = float(values.min()), float(values.max())
    span = hi - lo if hi > lo else max(abs(hi), 1.0) * 0.5
    return (lo - pad * span, hi + pad * span)


def beep_wav(freq_hz: float = 880.0, seconds: float = 0.35, rate: int = 16000) -> bytes:
    t = np.arange(int(seconds * rate)) / rate
    samples = (0.4 * np.sin(2 * math.pi * freq_hz * t) * 32767).astype("<i2")
    buf = io.BytesIO()
    with wave.open(buf, "wb") as w:
        w.setnchannels(1)
        w.setsampwidth(2)
        w.setframerate(rate)
        w.writeframes(samples.tobytes())
    return buf.getvalue()


def point_cloud(
    heightmap: np.ndarray, cell_m: float, stride: int = 2, floor_m: float = 0.005
) -> tuple[np.ndarray, np.ndarray, float]:
    """The objects (what stands above the table) as points over the Q-map plane: [N, 3]
    float32 positions (at least one), their uint8 colours, and the points' size."""
    hm = heightmap[::stride, ::stride]
    rows, cols = np.nonzero(hm > floor_m)
    half = heightmap.shape[0] * cell_m / 2
    step = stride * cell_m
    pts = np.stack(
        [rows * step - half + step / 2, cols * step - half + step / 2, hm[rows, cols]], 1
    )
    if not len(pts):
        pts = np.zeros((1, 3))
    colours = colour_map(pts[:, 2][None, :], 0.0, 0.1)[0]
    return pts.astype(np.float32), colours, step * 0.8
