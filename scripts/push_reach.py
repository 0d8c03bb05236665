"""Whether the supporting policy's Q1 can learn where a paper-space Push should end, apart
from exploration and reward: a supervised fit on synthetic Push states.

Each state is a Block-Push heightmap after a Pre-Push: the 10 x 3.5 cm block at a random
place and yaw, the closed fingers drawn in `--near`-`--far` px from its centre at a random
bearing. A Push ending at pixel E goes through the block when the line from the fingers to
E passes within `--hit-px` of the block's centre and ends at least `--beyond-px` past it
(pure geometry; no simulator, no main policy). Q1 (the product's network for Block-Push's
paper-space support, `support_agent_config`) is fitted by Huber regression to that label,
either on every pixel of each training state ("dense") or on one pixel per state drawn
uniformly, as an exploring Push would ("sparse"; "sparse-null" adds 0 wherever the fingers
would sweep only empty table). `--finger-plane` replaces the radial input plane by each
pixel's distance from the fingers; `--polar` makes a Push one of 64 ends from the fingers
(16 directions x 4 lengths); `--target block` is a local control; `--width-scale` widens
Q1 (4: the paper's widths). On held-out states: how often the greedy end is a push through
the block (beside the fraction of ends that are), and the map's AUC, near and far fingers
apart.

    .venv/bin/python scripts/push_reach.py [--scenes 300] [--labels dense|sparse|sparse-null]
        [--finger-plane] [--polar] [--target push|block] [--width-scale 1] [--updates 1500]
        [--lr 1e-3]

Prints one JSON object.
"""

from __future__ import annotations

import argparse
import json
import math
import time
from dataclasses import dataclass, replace

import numpy as np
import torch
import torch.nn.functional as F

from app.domains.tasks import PRE_PRIMITIVE_Z_M, get_task, support_agent_config
from learning.networks import QNetwork
from robot.fingers import draw_fingers
from robot.types import Pose
from robot.workspace import Workspace

BLOCK_HALF_PX = (16.0, 5.5)  # sim_backend.scenes.BLOCK_SIZE_M at 3.125 mm/px
BLOCK_HEIGHT_M = 0.035
POLAR_LENGTHS_PX = (16, 32, 48, 64)
FINGER_RADIUS_PX = 4.0  # the closed pads' half-width (robot.fingers.FingerGeometry), rounded up


@dataclass(frozen=True)
class PushState:
    heightmap: np.ndarray  # [H, W] with the fingers drawn in
    label: np.ndarray  # [H, W] bool: a push ending there goes through the block
    dist_px: float  # the fingers' distance from the block's centre
    fingers: np.ndarray  # (row, col)
    untouched: np.ndarray  # [H, W] bool: a push ending there sweeps only empty table


def push_state(
    rng: np.random.Generator,
    ws: Workspace,
    near: float,
    far: float,
    hit: float,
    beyond: float,
    target: str = "push",
) -> PushState:
    n = ws.pixels
    rows, cols = np.mgrid[:n, :n].astype(np.float32)
    while True:
        b = rng.uniform(20, n - 20, size=2)
        yaw = rng.uniform(0, math.pi)
        dist = rng.uniform(near, far)
        bearing = rng.uniform(0, 2 * math.pi)
        f = b + dist * np.array([math.cos(bearing), math.sin(bearing)])
        du, dv = f - b
        u = du * math.cos(yaw) + dv * math.sin(yaw)
        v = -du * math.sin(yaw) + dv * math.cos(yaw)
        clear = abs(u) > BLOCK_HALF_PX[0] + 4 or abs(v) > BLOCK_HALF_PX[1] + 4
        if clear and 4 <= f[0] < n - 4 and 4 <= f[1] < n - 4:
            break
    dr, dc = rows - b[0], cols - b[1]
    bu = dr * math.cos(yaw) + dc * math.sin(yaw)
    bv = -dr * math.sin(yaw) + dc * math.cos(yaw)
    on_block = (np.abs(bu) <= BLOCK_HALF_PX[0]) & (np.abs(bv) <= BLOCK_HALF_PX[1])
    hm = np.where(on_block, BLOCK_HEIGHT_M, 0.0).astype(np.float32)
    x, y = ws.pixel_to_world(float(f[0]), float(f[1]))
    hm = draw_fingers(hm, ws, Pose(x, y, ws.table_z_m + PRE_PRIMITIVE_Z_M, yaw), 0.0)
    # a push from f to each pixel e: how far along it the block's centre lies, and how close
    er, ec = rows - f[0], cols - f[1]
    length = np.hypot(er, ec) + 1e-6
    along = ((b[0] - f[0]) * er + (b[1] - f[1]) * ec) / length
    perp = np.sqrt(np.maximum(dist**2 - along**2, 0.0))
    label = (along > 0) & (perp <= hit) & (length >= along + beyond)
    if target == "block":  # the control: a local label, the block's own footprint
        label = on_block
    # pushes whose fingers sweep only empty table: they move nothing, so what they earn is
    # known exactly (V^M's change is 0) without trying them
    block = np.argwhere(on_block).astype(np.float32) - f  # [P, 2] from f
    unit = np.stack([er, ec], -1).reshape(-1, 2) / length.reshape(-1, 1)
    p_along = unit @ block.T  # [H*W, P]
    p_perp = np.abs(unit[:, :1] * block[None, :, 1] - unit[:, 1:] * block[None, :, 0])
    reach = length.reshape(-1, 1) + FINGER_RADIUS_PX
    touched = (
        (p_along >= -FINGER_RADIUS_PX) & (p_along <= reach) & (p_perp <= FINGER_RADIUS_PX)
    ).any(1)
    return PushState(hm, label, dist, f, ~touched.reshape(n, n))


def scenes(rng, ws, count, args) -> tuple[torch.Tensor, ...]:
    made = [
        push_state(rng, ws, args.near, args.far, args.hit_px, args.beyond_px, args.target)
        for _ in range(count)
    ]
    hms = torch.from_numpy(np.stack([m.heightmap for m in made]))
    labels = torch.from_numpy(np.stack([m.label for m in made]).astype(np.float32))
    fingers = torch.from_numpy(np.stack([m.fingers for m in made]).astype(np.float32))
    untouched = torch.from_numpy(np.stack([m.untouched for m in made]))
    return hms, labels, np.array([m.dist_px for m in made]), fingers, untouched


def q1_map(net: QNetwork, hms: torch.Tensor, fingers: torch.Tensor | None) -> torch.Tensor:
    """The Push's Q-map, its third plane the radial one (the product's) or, with `fingers`,
    each pixel's distance from the fingers (on the same scale, 1 at half the map's side)."""
    if fingers is None:
        return net.q1_map(hms, torch.ones(len(hms)))
    cfg, (h, w) = net.config, hms.shape[1:]
    p = cfg.border_px
    walled = F.pad(hms, (p, p, p, p), value=cfg.border_height_m)
    rows = torch.arange(h + 2 * p, dtype=hms.dtype) - p
    cols = torch.arange(w + 2 * p, dtype=hms.dtype) - p
    dist = torch.hypot(
        rows[None, :, None] - fingers[:, 0, None, None],
        cols[None, None, :] - fingers[:, 1, None, None],
    ) / (h / 2)
    planes = [walled[:, None] * cfg.height_scale, torch.ones_like(walled)[:, None], dist[:, None]]
    return net.q1(torch.cat(planes, 1))[:, 0, p : p + h, p : p + w]


def polar_pixels(fingers: torch.Tensor, n: int, directions: int, lengths: tuple[int, ...]):
    """[N, 2] fingers -> [N, directions * len(lengths)] flat pixels: the ends of a Push
    parameterised from its start (a direction and a length), clipped to the map."""
    angles = torch.arange(directions) * (2 * math.pi / directions)
    steps = torch.tensor(lengths, dtype=torch.float32)
    dr = (torch.cos(angles)[:, None] * steps[None]).reshape(-1)
    dc = (torch.sin(angles)[:, None] * steps[None]).reshape(-1)
    rows = (fingers[:, :1] + dr[None]).round().clamp(0, n - 1).long()
    cols = (fingers[:, 1:] + dc[None]).round().clamp(0, n - 1).long()
    return rows * n + cols


def map_auc(q: torch.Tensor, label: torch.Tensor) -> float:
    """The probability that a pixel of a push through the block outranks one that is not."""
    pos, neg = q[label > 0.5], q[label < 0.5]
    if not len(pos) or not len(neg):
        return float("nan")
    ranks = torch.argsort(torch.argsort(torch.cat([pos, neg]))).double() + 1
    return float((ranks[: len(pos)].sum() - len(pos) * (len(pos) + 1) / 2) / (len(pos) * len(neg)))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--scenes", type=int, default=300, help="training states")
    parser.add_argument("--labels", choices=("dense", "sparse", "sparse-null"), default="dense")
    parser.add_argument(
        "--target",
        choices=("push", "block"),
        default="push",
        help="push: ends of a push through the block; block: its footprint (a local control)",
    )
    parser.add_argument(
        "--finger-plane",
        action="store_true",
        help="the third input plane is each pixel's distance from the fingers, not the centre",
    )
    parser.add_argument(
        "--polar",
        action="store_true",
        help="a Push is a direction (16) and a length (16-64 px) from the fingers: "
        "64 ends per state, not every pixel",
    )
    parser.add_argument(
        "--width-scale",
        type=int,
        default=1,
        help="Q1's widths times this (the product's small net is 1; the paper's is 4)",
    )
    parser.add_argument("--updates", type=int, default=1500)
    parser.add_argument("--batch", type=int, default=8)
    parser.add_argument("--lr", type=float, default=1e-3)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--near", type=float, default=12.0)
    parser.add_argument("--far", type=float, default=40.0)
    parser.add_argument("--hit-px", type=float, default=6.0)
    parser.add_argument("--beyond-px", type=float, default=6.0)
    parser.add_argument("--test-scenes", type=int, default=100)
    args = parser.parse_args()
    torch.set_num_threads(1)
    torch.manual_seed(args.seed)
    rng = np.random.default_rng(args.seed)
    ws = Workspace()
    hms, labels, _, fingers, untouched = scenes(rng, ws, args.scenes, args)
    test_hms, test_labels, test_dist, test_fingers, _ = scenes(
        np.random.default_rng(10_000 + args.seed), ws, args.test_scenes, args
    )
    net_config = support_agent_config(get_task("block-push").support, "paper").net
    widths = tuple(w * args.width_scale for w in net_config.widths)
    net = QNetwork(replace(net_config, widths=widths))
    opt = torch.optim.Adam(net.parameters(), lr=args.lr)
    n = ws.pixels
    # sparse: each training state keeps one label, at a pixel drawn uniformly (an explored Push)
    pick = torch.from_numpy(rng.integers(0, n * n, size=args.scenes))
    if args.polar:  # ... or one of its 64 ends from the fingers
        ends = polar_pixels(fingers, n, 16, POLAR_LENGTHS_PX)
        pick = ends.gather(1, torch.from_numpy(rng.integers(0, ends.shape[1], (args.scenes, 1))))[
            :, 0
        ]
    started = time.perf_counter()
    for _ in range(args.updates):
        idx = torch.from_numpy(rng.integers(0, args.scenes, size=args.batch))
        q = q1_map(net, hms[idx], fingers[idx] if args.finger_plane else None)
        q = q.reshape(args.batch, -1)
        target = labels[idx].reshape(args.batch, -1)
        if args.labels == "dense" and args.polar:
            loss = F.huber_loss(q.gather(1, ends[idx]), target.gather(1, ends[idx]))
        elif args.labels == "dense":
            loss = F.huber_loss(q, target)
        else:
            loss = F.huber_loss(q.gather(1, pick[idx, None]), target.gather(1, pick[idx, None]))
        if args.labels == "sparse-null":  # ... and 0 wherever the push would touch nothing
            null = untouched[idx].reshape(args.batch, -1)
            loss = loss + F.huber_loss(q[null], torch.zeros(int(null.sum())))
        opt.zero_grad()
        loss.backward()
        opt.step()
    seconds = time.perf_counter() - started
    with torch.no_grad():
        q = torch.cat(
            [
                q1_map(
                    net,
                    test_hms[i : i + 10],
                    test_fingers[i : i + 10] if args.finger_plane else None,
                )
                for i in range(0, args.test_scenes, 10)
            ]
        )
    flat_q, flat_l = q.reshape(args.test_scenes, -1), test_labels.reshape(args.test_scenes, -1)
    if args.polar:  # the greedy choice, the odds and the AUC over the 64 ends only
        test_ends = polar_pixels(test_fingers, n, 16, POLAR_LENGTHS_PX)
        flat_q, flat_l = flat_q.gather(1, test_ends), flat_l.gather(1, test_ends)
    greedy = flat_l.gather(1, flat_q.argmax(1, keepdim=True))[:, 0].numpy()
    aucs = np.array([map_auc(flat_q[i], flat_l[i]) for i in range(args.test_scenes)])
    chance = flat_l.mean(1).numpy()
    mid = (args.near + args.far) / 2
    out = {
        "args": vars(args),
        "positive_pixels_train": round(float(labels.mean()), 4),
        "untouched_pixels_train": round(float(untouched.float().mean()), 4),
        "sparse_positive_labels": int(
            labels.reshape(args.scenes, -1).gather(1, pick[:, None]).sum()
        ),
        "seconds_per_update": round(seconds / args.updates, 3),
        "final_loss": round(float(loss.detach()), 5),
    }
    for name, keep in (
        ("all", np.ones(args.test_scenes, bool)),
        (f"fingers_{args.near:.0f}-{mid:.0f}px", test_dist < mid),
        (f"fingers_{mid:.0f}-{args.far:.0f}px", test_dist >= mid),
    ):
        out[name] = {
            "scenes": int(keep.sum()),
            "greedy_through_block": round(float(greedy[keep].mean()), 3),
            "chance": round(float(chance[keep].mean()), 3),
            "auc_median": round(float(np.nanmedian(aucs[keep])), 3),
        }
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
