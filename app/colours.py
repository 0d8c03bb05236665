"""The one colour map of Q-maps and heights: the console's and the Rerun recording's (numpy
only, as the console may import nothing more)."""

from __future__ import annotations

import numpy as np

# anchors of a blue -> cyan -> green -> yellow -> red ramp (low to high value)
_ANCHORS = np.array(
    [(48, 18, 59), (40, 150, 230), (60, 220, 120), (240, 220, 40), (200, 30, 20)], dtype=np.float64
)
_LUT = np.stack(
    [
        np.interp(np.linspace(0, 1, 256), np.linspace(0, 1, len(_ANCHORS)), _ANCHORS[:, c])
        for c in range(3)
    ],
    1,
).astype(np.uint8)


def colour_map(values: np.ndarray, lo: float = 0.0, hi: float = 1.0) -> np.ndarray:
    """[...] floats -> [..., 3] uint8 RGB, clipped to [lo, hi]; NaN maps to the low end."""
    v = np.nan_to_num((np.asarray(values, dtype=np.float64) - lo) / max(hi - lo, 1e-9), nan=0.0)
    return _LUT[(np.clip(v, 0, 1) * 255).astype(np.uint8)]
