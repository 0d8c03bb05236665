"""Where a bin task's stage-1 picks went and how they held, from runs' metrics.csv: per block
of picks, the greedy picks near the bin's corners and in the middle with their successes, and
the tilts (6-DOF heads) the greedy middle picks used; explored picks the same way. Prints JSON.

    python scripts/main_picks.py RUN/train/metrics.csv [...] [--block 100] [--corner-px 22]

Read to see why a Drag-Pick main stays weak: whether its greedy picks sit on one tilt.
"""

from __future__ import annotations

import argparse
import csv
import json
from collections import Counter
from pathlib import Path

from robot.workspace import Workspace

MAP_PX = Workspace().pixels  # the heightmap's side


def _yes(value: str | None) -> bool:
    return value in ("1", "True")


def _corner(row: dict[str, str], corner_px: int) -> bool:
    r, c = int(row["row"]), int(row["col"])
    return min(r, MAP_PX - 1 - r) < corner_px and min(c, MAP_PX - 1 - c) < corner_px


def _held(rows: list[dict[str, str]]) -> str:
    return f"{sum(_yes(r['success']) for r in rows)}/{len(rows)}"


def _tilt(row: dict[str, str]) -> str:
    return f"phi {float(row['phi_deg']):+.1f} theta {float(row['theta_deg']):+.1f}"


def summarise(path: Path, block: int, corner_px: int) -> dict:
    with path.open(newline="") as f:
        picks = [r for r in csv.DictReader(f) if r["stage"] == "main" and r["policy"] == "main"]
    blocks = []
    for start in range(0, len(picks), block):
        rows = picks[start : start + block]
        greedy = [r for r in rows if not _yes(r["explored"])]
        explored = [r for r in rows if _yes(r["explored"])]
        middle = [r for r in greedy if not _corner(r, corner_px)]
        entry = {
            "picks": f"{start + 1}-{start + len(rows)}",
            "epsilon_at_end": round(float(rows[-1]["epsilon"]), 3),
            "greedy_corner": _held([r for r in greedy if _corner(r, corner_px)]),
            "greedy_middle": _held(middle),
            "explored_corner": _held([r for r in explored if _corner(r, corner_px)]),
            "explored_middle": _held([r for r in explored if not _corner(r, corner_px)]),
        }
        if middle and middle[0].get("phi_deg"):
            tilts = Counter(_tilt(r) for r in middle)
            entry["greedy_middle_tilts"] = {
                t: _held([r for r in middle if _tilt(r) == t]) for t, _ in tilts.most_common(3)
            }
        blocks.append(entry)
    return {"metrics": str(path), "picks": len(picks), "blocks": blocks}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("metrics", nargs="+", type=Path)
    parser.add_argument("--block", type=int, default=100, help="picks per block")
    parser.add_argument("--corner-px", type=int, default=22, help="a corner's side in pixels")
    args = parser.parse_args()
    print(json.dumps([summarise(p, args.block, args.corner_px) for p in args.metrics], indent=1))


if __name__ == "__main__":
    main()
