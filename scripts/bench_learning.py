"""Learning costs on one device (`--device cpu|cuda[:N]`), for each network size (`--nets`):
action selection latency (batch 1, 128 x 128) and one training update of the main agent per
batch size; one update of Block-Push's supporting agent (batch 8) with bootstrapped and with
return targets, and its Push action mask; Targeted-Pick's jaw-clearance mask of the Pick and
its main policy's action selection with it; Drag-Pick's 6-DOF main agent (Q1-Q5): its
selection and update. Prints one JSON object with the device's name.
On the CPU each figure is measured with 1 and 2 torch threads (the masks, numpy, once).
Each update figure is a median of at least 3 and at most --update-repeats runs, stopped
after --budget-s seconds (a paper-sized update on the CPU takes seconds)."""

from __future__ import annotations

import argparse
import json
import statistics
import time
from dataclasses import replace

import numpy as np
import torch

from learning.agent import AgentConfig, ASRAgent
from learning.device import describe, resolve_device
from learning.masks.action_masks import push_ends
from learning.networks import NetConfig, sized
from learning.replay import ReplayMemory, Transition


def timed(fn, inputs: list, budget_s: float = float("inf"), least: int = 3) -> list[float]:
    """Seconds of `fn(x)` for each input, stopping once `budget_s` is spent (after `least`).
    Every call ends in a value read back to the CPU, so a GPU has finished its work."""
    times: list[float] = []
    start = time.perf_counter()
    for x in inputs:
        if len(times) >= least and time.perf_counter() - start >= budget_s:
            break
        t0 = time.perf_counter()
        fn(x)
        times.append(time.perf_counter() - t0)
    return times


def _scene(rng: np.random.Generator) -> np.ndarray:
    hm = np.zeros((128, 128), np.float32)
    r, c = rng.integers(10, 90, size=2)
    hm[r : r + 32, c : c + 11] = 0.035
    return hm


def bench(net: str, device, threads: int, args, config: AgentConfig | None = None) -> dict:
    """The main agent (or `config`'s): selection, replay sampling and one update per batch
    size."""
    torch.set_num_threads(threads)
    rng = np.random.default_rng(0)
    config = config or AgentConfig()
    agent = ASRAgent(replace(config, net=sized(config.net, net)), seed=0, device=device)
    memory = ReplayMemory()
    for i in range(64):
        hm = _scene(rng)
        bins = tuple(int(b) for b in rng.integers(0, (6, 16, 16)))
        memory.add(
            Transition(
                hm,
                0,
                (int(rng.integers(128)), 5),
                i % 16,
                float(i % 2),
                hm,
                0,
                True,
                pose_bins=bins,
            )
        )
    agent.act(_scene(rng), 0, 0.0)  # warm-up (on a GPU: its kernels chosen and loaded)
    scenes = [_scene(rng) for _ in range(args.repeats)]
    select = timed(lambda hm: agent.act(hm, 0, 0.0), scenes)
    out = {
        "select_ms_p50": 1e3 * float(np.percentile(select, 50)),
        "select_ms_p95": 1e3 * float(np.percentile(select, 95)),
    }
    for batch_size in args.batches:
        agent.update(memory.sample(batch_size, rng))  # warm-up
        batches = [memory.sample(batch_size, rng) for _ in range(args.update_repeats)]
        update = timed(agent.update, batches, args.budget_s)
        out[f"update_b{batch_size}_ms_median"] = 1e3 * statistics.median(update)
        out[f"update_b{batch_size}_runs"] = len(update)
    sample = timed(lambda _: memory.sample(8, rng), range(args.repeats))
    out["replay_sample_b8_ms_median"] = 1e3 * statistics.median(sample)
    return out


def bench_support(net: str, device, threads: int, args) -> dict:
    """Pre-Push -> Push episodes in replay; the same batches for both kinds of target."""
    from app.domains.tasks import SUPPORT_GAMMA, get_task, support_agent_config

    torch.set_num_threads(threads)
    rng = np.random.default_rng(0)
    memory = ReplayMemory()
    for _ in range(32):
        hm, drawn = _scene(rng), _scene(rng)
        memory.add(Transition(hm, 0, (64, 64), 0, 0.0, drawn, 1, False))
        memory.add(Transition(drawn, 1, (60, 60), 0, float(rng.random()), _scene(rng), 0, True))
    config = support_agent_config(get_task("block-push").support)
    config = replace(config, net=sized(config.net, net))
    out = {}
    for name, returns in (("bootstrap", False), ("return_target", True)):
        agent = ASRAgent(replace(config, return_target=returns), seed=0, device=device)
        batch_rng = np.random.default_rng(1)
        gamma = SUPPORT_GAMMA if returns else None
        batches = [memory.sample(8, batch_rng, gamma) for _ in range(args.update_repeats)]
        times = timed(agent.update, batches, args.budget_s)
        out[f"support_update_b8_{name}_ms_median"] = 1e3 * statistics.median(times)
    # the Push action mask (learning.masks.action_masks.push_ends), with Block-Push's centre
    # lines and 15 cm cap
    masks = []
    for _ in range(args.repeats):
        hm = _scene(rng)
        r, c = np.argwhere(hm > 0)[0]
        t0 = time.perf_counter()
        push_ends(config.masks, hm, (max(r - 8, 0), c))
        masks.append(time.perf_counter() - t0)
    out["push_mask_ms_p50"] = 1e3 * statistics.median(masks)
    return out


def bench_jaws(net: str, device, args) -> dict:
    """Targeted-Pick's Pick mask (16 yaws, learning.masks.jaw_clearance) on scenes of 8 objects, and
    its main policy's selection with it (1 thread): the mask is computed once per scene."""
    from app.domains.tasks import agent_config, get_task

    torch.set_num_threads(1)
    rng = np.random.default_rng(0)
    config = agent_config(get_task("targeted-pick").main)
    config = replace(config, net=sized(config.net, net))
    agent = ASRAgent(config, seed=0, device=device).frozen()
    scenes = []
    for _ in range(args.repeats):
        hm = np.zeros((128, 128), np.float32)
        for _ in range(8):
            r, c = rng.integers(10, 100, size=2)
            hm[r : r + rng.integers(12, 32), c : c + rng.integers(12, 24)] = rng.uniform(0.02, 0.07)
        scenes.append(hm)
    agent.act(scenes[0], 0, 0.0)  # warm-up
    masks, select = [], []
    for hm in scenes:  # each scene new to the agent: its mask is not the cached one
        t0 = time.perf_counter()
        agent.act(hm, 0, 0.0)
        agent.value(hm, 0)  # the selector's question on the same scene reuses the mask
        select.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        agent.masks.clear_grasps(hm + np.float32(0.001))
        masks.append(time.perf_counter() - t0)
    return {
        "jaw_mask_ms_p50": 1e3 * statistics.median(masks),
        "select_and_value_ms_p50": 1e3 * statistics.median(select),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--device", default="cpu", help="cpu | cuda | cuda:N | auto")
    parser.add_argument("--nets", nargs="+", default=["small", "paper"])
    parser.add_argument(
        "--batches", type=int, nargs="+", default=None, help="default: 8 16 (CPU), 8 16 32 (GPU)"
    )
    parser.add_argument("--repeats", type=int, default=40, help="selections, masks")
    parser.add_argument("--update-repeats", type=int, default=10)
    parser.add_argument("--budget-s", type=float, default=20.0, help="per update figure")
    args = parser.parse_args()
    device = resolve_device(args.device)
    gpu = device.type == "cuda"
    args.batches = args.batches or ([8, 16, 32] if gpu else [8, 16])
    out: dict = {"torch": torch.__version__, "device": describe(device)}
    from app.domains.tasks import agent_config, get_task

    six = agent_config(get_task("drag-pick").main)  # Q1-Q5 of Drag-Pick's main policy
    for net in args.nets:
        config = AgentConfig(net=sized(NetConfig(), net))
        figures: dict = {"params": sum(p.numel() for p in ASRAgent(config).net.parameters())}
        for threads in (1,) if gpu else (1, 2):  # on a GPU the CPU's threads hardly matter
            figures[f"threads{threads}"] = bench(net, device, threads, args)
            figures[f"threads{threads}_support"] = bench_support(net, device, threads, args)
            figures[f"threads{threads}_drag_pick_6dof"] = bench(net, device, threads, args, six)
        figures["targeted_pick_jaws"] = bench_jaws(net, device, args)
        out[net] = figures
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
