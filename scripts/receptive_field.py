"""How far a fresh supporting (push) network sees: feature scale per UNet level and where
the gradient of one Q-map pixel with respect to the heightmap lies, for the network as the
project builds it (PyTorch's default initialisation) and with He initialisation redrawn.

    .venv/bin/python scripts/receptive_field.py [--seeds 3]

Prints JSON, medians over the seeds. The input is a push state: a block out of reach with
the closed fingers drawn in on its wall side, as after a Pre-Push; the pixel is 3 cm from
the workspace centre, where a push from there should end.
"""

from __future__ import annotations

import argparse
import json
import math

import numpy as np
import torch

from app.domains.tasks import get_task, support_agent_config
from learning.c4 import GroupConv, LiftConv
from learning.networks import QNetwork
from robot.fingers import draw_fingers
from robot.types import Pose
from robot.workspace import Workspace


def push_state(ws: Workspace) -> np.ndarray:
    hm = np.zeros((ws.pixels, ws.pixels), np.float32)
    r, c = ws.world_to_pixel(ws.center_x_m + 0.13, ws.center_y_m)
    hm[r - 5 : r + 6, c - 16 : c + 16] = 0.035  # the 10 x 3.5 cm block, 13 cm out
    return draw_fingers(hm, ws, Pose(ws.center_x_m + 0.165, ws.center_y_m, 0.01), 0.0)


def he_init(net: torch.nn.Module) -> None:
    for m in net.modules():
        if isinstance(m, (LiftConv, GroupConv)):
            w = m.weight.view(m.weight.shape[0], -1)
            with torch.no_grad():
                w.normal_(0.0, math.sqrt(2.0 / w.shape[1]))
                m.bias.zero_()


def measure(init: str, seed: int, hm: np.ndarray, pixel: tuple[int, int]) -> dict:
    torch.manual_seed(seed)
    net = QNetwork(support_agent_config(get_task("block-push").support).net)
    if init == "he":
        he_init(net)
    stds: dict[str, float] = {}
    unet = net.q1
    layers = {
        "lift": unet.lift,
        **{f"stride{2 ** (i + 1)}": m for i, m in enumerate(unet.down)},
        "mid": unet.mid,
    }
    hooks = [
        m.register_forward_hook(
            lambda _m, _i, out, name=name: stds.__setitem__(name, float(out.detach().std()))
        )
        for name, m in layers.items()
    ]
    x = torch.from_numpy(hm)[None].requires_grad_(True)
    q = net.q1_map(x, torch.ones(1))
    for h in hooks:
        h.remove()
    q[0, pixel[0], pixel[1]].backward()
    g = x.grad[0].abs().numpy()
    g /= g.sum()
    rows, cols = np.mgrid[: hm.shape[0], : hm.shape[1]]
    dist = np.hypot(rows - pixel[0], cols - pixel[1])
    return {
        "feature_std": stds,
        "q_map_spatial_std": float(q[0].std()),
        **{f"grad_beyond_{d}px": float(g[dist > d].sum()) for d in (20, 40, 55)},
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seeds", type=int, default=3)
    args = parser.parse_args()
    torch.set_num_threads(1)
    ws = Workspace()
    hm = push_state(ws)
    pixel = ws.world_to_pixel(ws.center_x_m + 0.03, ws.center_y_m)
    out = {"pixel": list(pixel), "resolution_m": ws.resolution_m}
    for init in ("torch", "he"):
        runs = [measure(init, s, hm, pixel) for s in range(args.seeds)]
        out[init] = {
            "feature_std": {
                k: round(float(np.median([r["feature_std"][k] for r in runs])), 5)
                for k in runs[0]["feature_std"]
            },
            **{
                k: round(float(np.median([r[k] for r in runs])), 5)
                for k in runs[0]
                if k != "feature_std"
            },
        }
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
