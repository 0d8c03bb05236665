"""How a grasping supporting policy (Block-Pick's Pick -> Place) learnt, read from runs'
`metrics.csv`: per block of supporting steps, how many of its greedy Picks held the block;
per 20 supported episodes, how many ended in a successful main pick; what its Picks that held
nothing and its Places were paid. A task episode's main success is its last main pick (one
pick an episode outside Drag-Pick's bins).

    .venv/bin/python scripts/support_picks.py RUN/metrics.csv [...] [--every 50]

Prints one JSON object, one entry per file.
"""

from __future__ import annotations

import argparse
import csv
import json
import statistics


def summary(path: str, every: int) -> dict:
    with open(path, newline="") as f:
        rows = [r for r in csv.DictReader(f) if r["stage"] == "support"]
    support = [r for r in rows if r["policy"] == "support"]
    last = max((int(r["step"]) for r in support), default=0)
    held = []
    for lo in range(0, last, every):
        picks = [
            r for r in support if lo < int(r["step"]) <= lo + every and r["primitive"] == "pick"
        ]
        greedy = [r for r in picks if r["explored"] == "0"]
        held.append([min(lo + every, last), sum(r["success"] == "1" for r in greedy), len(greedy)])
    episodes: dict[str, dict] = {}
    for r in rows:  # a task episode: its supporting primitives, then the main policy's pick
        e = episodes.setdefault(r["episode"], {"support": 0, "main": None, "step": 0})
        e["step"] = int(r["step"])
        if r["policy"] == "support":
            e["support"] += 1
        else:
            e["main"] = r["success"] == "1"
    supported = [
        (e["step"], e["main"]) for e in episodes.values() if e["support"] and e["main"] is not None
    ]
    joint = [
        [chunk[-1][0], sum(m for _, m in chunk), len(chunk)]
        for chunk in (supported[i : i + 20] for i in range(0, len(supported), 20))
    ]
    missed = [
        float(r["reward"]) for r in support if r["primitive"] == "pick" and r["success"] == "0"
    ]
    places = [float(r["reward"]) for r in support if r["primitive"] == "place"]
    return {
        "supporting_steps": last,
        "greedy_picks_held": held,  # [up to step (the last block may be short), held, greedy]
        "supported_episodes_main_success": joint,  # [at step, successes, of 20]
        "picks_holding_nothing": {
            "count": len(missed),
            "mean_reward": round(statistics.fmean(missed), 4) if missed else None,
            "paid_over_0.05": sum(x > 0.05 for x in missed),  # nudged the block towards reach
            "paid_under_-0.05": sum(x < -0.05 for x in missed),
        },
        "places": {
            "count": len(places),
            "mean_reward": round(statistics.fmean(places), 4) if places else None,
            "paid_over_0.3": sum(x > 0.3 for x in places),
        },
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("metrics", nargs="+", help="runs' metrics.csv")
    parser.add_argument("--every", type=int, default=50, help="supporting steps per block")
    args = parser.parse_args()
    print(json.dumps({p: summary(p, args.every) for p in args.metrics}, indent=1))


if __name__ == "__main__":
    main()
