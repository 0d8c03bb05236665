"""Learning curves, several seeds, CSV + PNG in --out, one JSON object on stdout.

--stage main (default): greedy success rate vs training steps of the main picking policy,
evaluated every --eval-every steps on fresh scenes whose block lies within the main arm's
reach (it cannot pick the others by construction).

--stage support: declutter rate vs supporting-policy steps of M-S-Equi (value reward) and
M-S-Equi-Scene (scene-change reward), against M-Equi (the frozen main policy alone), on
fresh scenes of the whole task. Each seed first pre-trains its main policy (--main-steps,
default the task's stage-1 length; cached in --out as main-SCENE-STEPS-sSEED and shared by
the tasks whose main policy is the same). The selector's sigma
is the task's (Table III) unless --sigma says otherwise: `calibrated` takes calibrate-sigma's
proposal for each seed's main policy (60 rollouts), as an engineer would before stage 2.

Every run is its own process with one torch thread, the simulator beside it; --device,
--net and the updates per transition are `symrl-robot train`'s (a setting other than the
default names the files it writes and the cached mains).
"""

from __future__ import annotations

import argparse
import csv
import json
import multiprocessing as mp
import time
from dataclasses import dataclass
from pathlib import Path


@dataclass(frozen=True)
class Training:
    """How each run learns: where its networks run, their size, updates per transition."""

    device: str = "cpu"
    net: str = "small"
    updates: int = 1  # main policy (RunConfig.updates_per_step)
    support_updates: int = 2  # supporting policy (RunConfig.support_updates_per_step)

    def tag(self, stage: str) -> str:
        """The file names' suffix: empty for the defaults (and the device, which changes
        only the speed)."""
        parts = [] if self.net == "small" else [self.net]
        if stage == "main" and self.updates != 1:
            parts.append(f"u{self.updates}")
        if stage == "support" and self.support_updates != 2:
            parts.append(f"su{self.support_updates}")
        return "".join(f"-{p}" for p in parts)

    def configure(self, config, **fields):
        """A RunConfig with these settings and its agents at this size."""
        from dataclasses import replace

        from learning.networks import sized

        config = replace(config, **fields)
        return replace(
            config,
            net=self.net,
            updates_per_step=self.updates,
            support_updates_per_step=self.support_updates,
            agent=replace(config.agent, net=sized(config.agent.net, self.net)),
            support_agent=replace(
                config.support_agent, net=sized(config.support_agent.net, self.net)
            ),
        )

    def torch_device(self):
        from learning.device import resolve_device

        return resolve_device(self.device)


def run_seed(
    task_name: str,
    seed: int,
    steps: int,
    eval_every: int,
    episodes: int,
    out: Path,
    training: Training = Training(),
) -> list[dict]:
    import torch

    torch.set_num_threads(1)
    from app.backends import make_cell
    from app.evaluate import evaluate_main
    from app.runs import RunConfig, RunDir
    from app.supervisor import MainPolicyTrainer
    from app.tasks import agent_config, get_task
    from learning.agent import ASRAgent
    from robot.workspace import Workspace

    task, ws = get_task(task_name), Workspace()
    config = training.configure(
        RunConfig(task=task.name, seed=seed, steps=steps, stages=("main",)),
        agent=agent_config(task.main),
    )
    # kept as a run directory: `--stage support --main-steps N` reuses it as its main policy
    run = RunDir.create(_main_run_dir(out, task_name, steps, seed, training), config)
    cell = make_cell("sim", ws, task, seed)
    eval_cell = make_cell("sim", ws, task, 10_000 + seed, {"placement": "reachable"})
    agent = ASRAgent(config.agent, seed=seed, device=training.torch_device())
    trainer = MainPolicyTrainer(config, task, cell, agent, run)
    rows: list[dict] = []
    t0 = time.perf_counter()
    train_s = 0.0

    def evaluate(step: int, rolling: float) -> None:
        trainer.learner.drain()  # the policy of this step: its owed updates done, none in flight
        result = evaluate_main(trainer.agent, eval_cell, task, episodes)
        lo, hi = result.wilson()
        rows.append(
            {
                "seed": seed,
                "step": step,
                "success_rate": result.rate,
                "ci_lo": lo,
                "ci_hi": hi,
                "rolling_train_success": rolling,
                "train_wall_s": round(train_s, 1),
                "wall_s": round(time.perf_counter() - t0, 1),
            }
        )

    evaluate(0, float("nan"))
    while trainer.step_count < steps:
        t = time.perf_counter()
        record = trainer.step()
        train_s += time.perf_counter() - t
        if record.step % eval_every == 0 or record.step == steps:
            evaluate(record.step, record.rolling_success)
    cell.close()
    eval_cell.close()
    return rows


def write_csv(rows: list[dict], path: Path) -> None:
    with path.open("w", newline="") as f:
        writer = csv.DictWriter(f, list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)


def _main_run_dir(out: Path, task_name: str, steps: int, seed: int, training: Training) -> Path:
    from app.tasks import get_task

    task = get_task(task_name)  # block-pick and block-push share one
    return out / f"main-{task.scene}-{steps}{training.tag('main')}-s{seed}"


def pretrain_main(task_name: str, seed: int, steps: int, out: Path, training: Training) -> str:
    import torch

    torch.set_num_threads(1)
    from app.backends import make_cell
    from app.runs import RunConfig, RunDir
    from app.supervisor import MainPolicyTrainer
    from app.tasks import agent_config, get_task
    from learning.agent import ASRAgent
    from robot.workspace import Workspace

    path = _main_run_dir(out, task_name, steps, seed, training)
    if (path / "config.toml").exists():
        run = RunDir.open(path)
        if run.checkpoint_files("main") and run.config().steps == steps:
            return str(path)
        raise SystemExit(f"{path} exists from another setting; remove it")
    task = get_task(task_name)
    config = training.configure(
        RunConfig(task=task.name, seed=seed, steps=steps, stages=("main",)),
        agent=agent_config(task.main),
    )
    run = RunDir.create(path, config)
    cell = make_cell("sim", Workspace(), task, seed)
    agent = ASRAgent(config.agent, seed=seed, device=training.torch_device())
    MainPolicyTrainer(config, task, cell, agent, run).train()
    cell.close()
    return str(path)


def _load_main(task, main_dir: str, seed: int, training: Training):
    """The frozen main policy of a cached pre-training run, chosen as stage 2 chooses it
    (app.handover); a warning on stderr where that is not its last checkpoint."""
    import sys

    from app.handover import choose_main
    from app.runs import RunDir
    from learning.agent import ASRAgent

    run = RunDir.open(Path(main_dir))
    config, device = run.config().agent, training.torch_device()  # as it was trained
    handover = choose_main(run, config, seed, device)
    for warning in handover.warnings:
        print(f"{main_dir}: {warning}", file=sys.stderr)
    main = ASRAgent(config, seed=seed, device=device)
    main.load_state_dict(handover.state["agent"])
    return main


def calibrated_sigma(
    task_name: str, seed: int, main_dir: str, training: Training, episodes: int = 60
) -> float:
    """What `symrl-robot calibrate-sigma` proposes for this seed's main policy (its scenes:
    seed + 20000, as the command's default)."""
    import torch

    torch.set_num_threads(1)
    from app.backends import make_cell
    from app.calibration import propose_sigma, rollout_values
    from app.tasks import get_task
    from robot.workspace import Workspace

    task = get_task(task_name)
    main = _load_main(task, main_dir, seed, training)
    cell = make_cell("sim", Workspace(), task, 20_000 + seed)
    values, successes = rollout_values(task, cell, main, episodes, 20_000 + seed)
    cell.close()
    return propose_sigma(values, successes).sigma


def run_support(
    task_name: str,
    seed: int,
    reward: str,
    steps: int,
    eval_every: int,
    episodes: int,
    main_dir: str,
    sigma: float | None = None,
    placement: str = "any",
    training: Training = Training(),
) -> list[dict]:
    import torch

    torch.set_num_threads(1)
    from app.backends import make_cell
    from app.curves import support_point
    from app.runs import RunConfig
    from app.supervisor import SupportTrainer
    from app.tasks import get_task, support_agent_config
    from learning.agent import ASRAgent
    from robot.workspace import Workspace

    task, ws = get_task(task_name), Workspace()
    main = _load_main(task, main_dir, seed, training)
    config = training.configure(
        RunConfig(
            task=task.name, seed=seed, support_steps=steps, support_reward=reward, sigma=sigma
        ),
        support_agent=support_agent_config(task.support),
    )
    cell = make_cell("sim", ws, task, seed)
    support = ASRAgent(config.support_agent, seed=seed + 1, device=training.torch_device())
    trainer = SupportTrainer(config, task, cell, main, support)
    method = "M-S-Equi" if reward == "value" else "M-S-Equi-Scene"
    rows: list[dict] = []
    t0 = time.perf_counter()

    def measure(agent, name: str, step: int) -> None:
        # the policy of this step, as its checkpoint would hold it: without the drain the last
        # act's updates ran on the learner thread while evaluation read the weights
        # (docs/experiments.md, "An evaluation fix")
        trainer.learner.drain()
        cap = config.support_episode_cap(task.max_support_episodes)
        result, by_kind = support_point(task, main, agent, episodes, seed, sigma, cap, placement)
        lo, hi = result.wilson()
        rows.append(
            {
                "task": task.name,
                "seed": seed,
                "method": name,
                "support_step": step,
                "declutter_rate": result.rate,
                "ci_lo": lo,
                "ci_hi": hi,
                "support_actions_per_episode": result.support_actions / episodes,
                "sigma": config.selector_sigma(task.sigma),
                "placement": placement,
                **by_kind,
                "wall_s": round(time.perf_counter() - t0, 1),
            }
        )

    if reward == "value":  # the main policy alone, once per seed (it does not change)
        measure(None, "M-Equi", 0)
    measure(support, method, 0)
    next_eval = eval_every
    while trainer.step_count < steps:
        trainer.episode()  # whole episodes: evaluation never interrupts one
        if trainer.step_count >= min(next_eval, steps):
            measure(support, method, trainer.step_count)
            next_eval += eval_every
    cell.close()
    return rows


def plot_support(rows: list[dict], path: Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    fig, ax = plt.subplots(figsize=(6, 4))
    base = [r["declutter_rate"] for r in rows if r["method"] == "M-Equi"]
    ax.axhline(np.mean(base), color="grey", ls="--", label=f"M-Equi ({np.mean(base):.2f})")
    for method, colour in (("M-S-Equi", "tab:blue"), ("M-S-Equi-Scene", "tab:orange")):
        sel = [r for r in rows if r["method"] == method]
        if not sel:
            continue
        seeds = sorted({r["seed"] for r in sel})
        curves = [
            sorted((r["support_step"], r["declutter_rate"]) for r in sel if r["seed"] == s)
            for s in seeds
        ]
        n = min(len(c) for c in curves)
        steps = [c[0] for c in curves[0][:n]]
        table = np.array([[v for _, v in c[:n]] for c in curves])
        ax.plot(steps, table.mean(0), color=colour, label=f"{method} ({len(seeds)} seeds)")
        ax.fill_between(
            steps,
            table.mean(0) - table.std(0),
            table.mean(0) + table.std(0),
            color=colour,
            alpha=0.2,
        )
    ax.set(
        xlabel="supporting-policy steps", ylabel="declutter rate", ylim=(-0.02, 1.02), title=title
    )
    ax.legend(loc="lower right")
    fig.tight_layout()
    fig.savefig(path, dpi=120)


def support_main(args) -> None:
    t0 = time.perf_counter()
    ctx = mp.get_context("spawn")
    with ctx.Pool(args.processes) as pool:
        mains = dict(
            zip(
                args.seeds,
                pool.starmap(
                    pretrain_main,
                    [(args.task, s, args.main_steps, args.out, args.training) for s in args.seeds],
                ),
            )
        )
        if args.sigma == "calibrated":
            sigmas = dict(
                zip(
                    args.seeds,
                    pool.starmap(
                        calibrated_sigma,
                        [(args.task, s, mains[s], args.training) for s in args.seeds],
                    ),
                )
            )
        else:
            sigmas = {s: None if args.sigma == "task" else float(args.sigma) for s in args.seeds}
        jobs = [
            (
                args.task,
                s,
                reward,
                args.support_steps,
                args.eval_every,
                args.episodes,
                mains[s],
                sigmas[s],
                args.placement,
                args.training,
            )
            for s in args.seeds
            for reward in ("value", "scene")
        ]
        per_job = pool.starmap(run_support, jobs)
    rows = [r for job in per_job for r in job]
    name = (
        args.task
        + ("" if args.sigma == "task" else f"-sigma-{args.sigma}")
        + ("" if args.placement == "any" else f"-{args.placement}")
        + args.training.tag("support")
    )
    csv_path, png_path = args.out / f"{name}-support.csv", args.out / f"{name}-support.png"
    write_csv(rows, csv_path)
    plot_support(rows, png_path, f"{args.task}: supporting policy (main frozen)")
    final = {}
    for method in ("M-Equi", "M-S-Equi", "M-S-Equi-Scene"):
        sel = [r for r in rows if r["method"] == method]
        last = max(r["support_step"] for r in sel)
        final[method] = [r["declutter_rate"] for r in sel if r["support_step"] == last]
    mean = {k: sum(v) / len(v) for k, v in final.items()}
    print(
        json.dumps(
            {
                "task": args.task,
                "stage": "support",
                "seeds": args.seeds,
                "main_steps": args.main_steps,
                "support_steps": args.support_steps,
                "sigma": {str(s): v for s, v in sigmas.items()},
                "eval_episodes": args.episodes,
                "placement": args.placement,
                "training": vars(args.training),
                "wall_s": round(time.perf_counter() - t0, 1),
                "final_declutter": final,
                "mean_final_declutter": mean,
                "ratio_M-S-Equi_over_M-Equi": mean["M-S-Equi"] / mean["M-Equi"]
                if mean["M-Equi"]
                else None,
                "csv": str(csv_path),
                "png": str(png_path),
            },
            indent=2,
        )
    )


def plot(rows: list[dict], path: Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    steps = sorted({r["step"] for r in rows})
    seeds = sorted({r["seed"] for r in rows})
    table = np.array(
        [
            [
                next(r["success_rate"] for r in rows if r["seed"] == s and r["step"] == st)
                for st in steps
            ]
            for s in seeds
        ]
    )
    mean, std = table.mean(0), table.std(0)
    fig, ax = plt.subplots(figsize=(6, 4))
    ax.plot(steps, mean, label=f"M-Equi (mean of {len(seeds)} seeds)")
    ax.fill_between(steps, mean - std, mean + std, alpha=0.25)
    ax.axhline(0.9, color="grey", ls="--", lw=0.8, label="0.9 target")
    ax.set(
        xlabel="training steps (picks)",
        ylabel="greedy success, reachable placements",
        ylim=(-0.02, 1.02),
        title=title,
    )
    ax.legend(loc="lower right")
    fig.tight_layout()
    fig.savefig(path, dpi=120)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--task", default="block-pick")
    parser.add_argument("--stage", choices=("main", "support"), default="main")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument(
        "--steps",
        type=int,
        default=None,
        help="main stage: training steps (default: the task's stage-1 length)",
    )
    parser.add_argument(
        "--main-steps",
        type=int,
        default=None,
        help="support stage: the main policy's pre-training (default: the "
        "task's, see `symrl-robot tasks`)",
    )
    parser.add_argument("--support-steps", type=int, default=300)
    parser.add_argument(
        "--eval-every", type=int, default=None, help="default: 250 main steps, 100 supporting steps"
    )
    parser.add_argument("--episodes", type=int, default=None, help="default: 50 main, 30 support")
    parser.add_argument("--processes", type=int, default=2)
    parser.add_argument(
        "--placement",
        choices=("any", "split"),
        default="any",
        help="support stage: evaluation scenes drawn as the task draws them "
        "(any) or half hard, half easy (split; app.evaluate.SplitResult)",
    )
    parser.add_argument(
        "--sigma",
        default="task",
        help="support stage: task (Table III) | "
        "calibrated (calibrate-sigma's proposal per seed's main policy) | a value",
    )
    parser.add_argument("--out", type=Path, default=Path("runs/learning_curve"))
    parser.add_argument("--device", default="cpu", help="cpu | cuda | cuda:N | auto")
    parser.add_argument("--net", choices=("small", "paper"), default="small")
    parser.add_argument("--updates-per-step", type=int, default=1, help="main policy")
    parser.add_argument("--support-updates-per-step", type=int, default=2)
    args = parser.parse_args()
    args.training = Training(
        args.device, args.net, args.updates_per_step, args.support_updates_per_step
    )
    from learning.device import DeviceError

    try:
        args.training.torch_device()
    except DeviceError as err:
        parser.error(str(err))
    from app.tasks import TaskError, get_task

    try:
        task = get_task(args.task)
    except TaskError as err:
        parser.error(str(err))
    args.out.mkdir(parents=True, exist_ok=True)
    if args.stage == "support":
        if args.sigma not in ("task", "calibrated"):
            from app.runs import valid_sigma

            try:
                ok = valid_sigma(float(args.sigma))
            except ValueError:
                ok = False
            if not ok:
                parser.error(f"--sigma: task, calibrated or a value in (0, 1), not {args.sigma!r}")
        args.eval_every = args.eval_every or 100
        args.episodes = args.episodes or 30
        args.main_steps = args.main_steps or task.main_steps
        support_main(args)
        return
    args.steps = args.steps or task.main_steps
    args.eval_every = args.eval_every or 250
    args.episodes = args.episodes or 50
    t0 = time.perf_counter()
    with mp.get_context("spawn").Pool(len(args.seeds)) as pool:  # equal progress per seed
        per_seed = pool.starmap(
            run_seed,
            [
                (args.task, s, args.steps, args.eval_every, args.episodes, args.out, args.training)
                for s in args.seeds
            ],
        )
    wall = time.perf_counter() - t0
    rows = [r for seed_rows in per_seed for r in seed_rows]
    name = f"{args.task}-main{args.training.tag('main')}"
    csv_path, png_path = args.out / f"{name}.csv", args.out / f"{name}.png"
    write_csv(rows, csv_path)
    plot(rows, png_path, f"{args.task}: main policy (C4-equivariant ASR)")
    first = {}
    for seed_rows in per_seed:
        hit = [r["step"] for r in seed_rows if r["step"] > 0 and r["success_rate"] >= 0.9]
        first[str(seed_rows[0]["seed"])] = hit[0] if hit else None
    final = [seed_rows[-1]["success_rate"] for seed_rows in per_seed]
    print(
        json.dumps(
            {
                "task": args.task,
                "steps": args.steps,
                "seeds": args.seeds,
                "eval_episodes": args.episodes,
                "training": vars(args.training),
                "wall_s": round(wall, 1),
                "first_step_at_or_above_0.9": first,
                "final_success": final,
                "csv": str(csv_path),
                "png": str(png_path),
            },
            indent=2,
        )
    )


if __name__ == "__main__":
    main()
