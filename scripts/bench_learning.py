"""Learning costs: action selection latency (batch 1, 128 x 128) and one training update of
the main agent; one update of Block-Push's supporting agent (batch 8) with bootstrapped and
with return targets, and its Push action mask; Targeted-Pick's jaw-clearance mask of the Pick
and its main policy's action selection with it. Prints one JSON object. Each figure is
measured with 1 and 2 torch threads (the mask, numpy only, once)."""

from __future__ import annotations

import argparse
import json
import statistics
import time

import numpy as np
import torch

from learning.agent import AgentConfig, ASRAgent, push_ends
from learning.replay import ReplayMemory, Transition


def _scene(rng: np.random.Generator) -> np.ndarray:
    hm = np.zeros((128, 128), np.float32)
    r, c = rng.integers(10, 90, size=2)
    hm[r : r + 32, c : c + 11] = 0.035
    return hm


def bench(threads: int, repeats: int, batch_size: int) -> dict:
    torch.set_num_threads(threads)
    rng = np.random.default_rng(0)
    agent = ASRAgent(AgentConfig(batch_size=batch_size), seed=0)
    memory = ReplayMemory()
    for i in range(64):
        hm = _scene(rng)
        memory.add(
            Transition(hm, 0, (int(rng.integers(128)), 5), i % 16, float(i % 2), hm, 0, True)
        )
    scenes = [_scene(rng) for _ in range(repeats)]
    agent.act(scenes[0], 0, 0.0)  # warm-up
    select = []
    for hm in scenes:
        t0 = time.perf_counter()
        agent.act(hm, 0, 0.0)
        select.append(time.perf_counter() - t0)
    update, sample = [], []
    for _ in range(max(3, repeats // 4)):
        t0 = time.perf_counter()
        batch = memory.sample(batch_size, rng)
        t1 = time.perf_counter()
        agent.update(batch)
        update.append(time.perf_counter() - t1)
        sample.append(t1 - t0)
    return {
        "select_ms_p50": 1e3 * float(np.percentile(select, 50)),
        "select_ms_p95": 1e3 * float(np.percentile(select, 95)),
        f"update_b{batch_size}_ms_median": 1e3 * statistics.median(update),
        "replay_sample_ms_median": 1e3 * statistics.median(sample),
    }


def bench_support(threads: int, repeats: int) -> dict:
    """Pre-Push -> Push episodes in replay; the same batches for both kinds of target."""
    from dataclasses import replace

    from app.tasks import SUPPORT_GAMMA, get_task, support_agent_config

    torch.set_num_threads(threads)
    rng = np.random.default_rng(0)
    memory = ReplayMemory()
    for _ in range(32):
        hm, drawn = _scene(rng), _scene(rng)
        memory.add(Transition(hm, 0, (64, 64), 0, 0.0, drawn, 1, False))
        memory.add(Transition(drawn, 1, (60, 60), 0, float(rng.random()), _scene(rng), 0, True))
    config = support_agent_config(get_task("block-push").support)
    out = {}
    for name, returns in (("bootstrap", False), ("return_target", True)):
        agent = ASRAgent(replace(config, return_target=returns), seed=0)
        batch_rng = np.random.default_rng(1)
        times = []
        for _ in range(max(3, repeats // 4)):
            batch = memory.sample(8, batch_rng, SUPPORT_GAMMA if returns else None)
            t0 = time.perf_counter()
            agent.update(batch)
            times.append(time.perf_counter() - t0)
        out[f"support_update_b8_{name}_ms_median"] = 1e3 * statistics.median(times)
    # the Push action mask (learning.agent.push_ends), with Block-Push's centre lines and 15 cm cap
    masks = []
    for _ in range(repeats):
        hm = _scene(rng)
        r, c = np.argwhere(hm > 0)[0]
        t0 = time.perf_counter()
        push_ends(config, hm, (max(r - 8, 0), c))
        masks.append(time.perf_counter() - t0)
    out["push_mask_ms_p50"] = 1e3 * statistics.median(masks)
    return out


def bench_jaws(repeats: int) -> dict:
    """Targeted-Pick's Pick mask (16 yaws, learning.jaw_clearance) on scenes of 8 objects, and
    its main policy's selection with it (1 thread): the mask is computed once per scene."""
    from app.tasks import agent_config, get_task

    torch.set_num_threads(1)
    rng = np.random.default_rng(0)
    agent = ASRAgent(agent_config(get_task("targeted-pick").main), seed=0).frozen()
    scenes = []
    for _ in range(repeats):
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
        agent.clear_grasps(hm + np.float32(0.001))
        masks.append(time.perf_counter() - t0)
    return {
        "jaw_mask_ms_p50": 1e3 * statistics.median(masks),
        "select_and_value_ms_p50": 1e3 * statistics.median(select),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--repeats", type=int, default=40)
    args = parser.parse_args()
    agent = ASRAgent()
    out = {"params": sum(p.numel() for p in agent.net.parameters()), "torch": torch.__version__}
    for threads in (1, 2):
        for batch in (8, 16):
            out[f"threads{threads}_batch{batch}"] = bench(threads, args.repeats, batch)
        out[f"threads{threads}_support"] = bench_support(threads, args.repeats)
    out["targeted_pick_jaws"] = bench_jaws(args.repeats)
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
