"""Sim throughput: primitive steps/s per task and heightmap render time. Prints one JSON object.

A "primitive step" is what the policy loop pays per action: one primitive plus the heightmap
that follows it. The "loop" figure adds Block-Pick's autonomous reset (re-place the block).
Run on one core: `taskset -c 0 python scripts/bench_sim.py`.
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
import time

import numpy as np

from app.domains.backends import make_cell
from app.domains.resets import blob_grasp, reset_block
from app.domains.tasks import get_task
from learning.replay import ReplayMemory, Transition
from robot.types import Pose
from robot.workspace import Workspace


def _median_rate(samples: list[float]) -> float:
    return 1.0 / statistics.median(samples)


def bench_block_pick(steps: int, seed: int) -> dict:
    task = get_task("block-pick")
    cell = make_cell("sim", Workspace(), task, seed)
    rng = np.random.default_rng(seed)
    prim, loop = [], []
    for _ in range(steps):
        hm = cell.heightmap()
        grasp = blob_grasp(hm, cell)
        # half aligned, half random yaw: both outcomes cost what they cost in training
        yaw = grasp.yaw_rad if rng.random() < 0.5 else float(rng.uniform(0, math.pi))
        t0 = time.perf_counter()
        result = cell.main_arm.pick(Pose(grasp.x_m, grasp.y_m, grasp.z_m, yaw))
        cell.heightmap()
        t1 = time.perf_counter()
        reset_block(task, cell, rng, grasp.z_m if result.object_detected else None)  # noqa
        t2 = time.perf_counter()
        prim.append(t1 - t0)
        loop.append(t2 - t0)
    cell.close()
    return {"primitive_steps_per_s": _median_rate(prim), "loop_steps_per_s": _median_rate(loop)}


def bench_block_push(steps: int, seed: int) -> dict:
    task = get_task("block-push")
    cell = make_cell("sim", Workspace(), task, seed)
    rng = np.random.default_rng(seed)
    ws = cell.workspace
    times = []
    for i in range(steps):
        grasp = blob_grasp(cell.heightmap(), cell)
        if i % 10 == 0 or grasp is None:  # fresh scene, or the block left the bin
            cell.request_scene("bench")
            grasp = blob_grasp(cell.heightmap(), cell)
        angle = rng.uniform(0, 2 * math.pi)
        start = (grasp.x_m - 0.07 * math.cos(angle), grasp.y_m - 0.07 * math.sin(angle))
        end = (grasp.x_m + 0.05 * math.cos(angle), grasp.y_m + 0.05 * math.sin(angle))
        clip = lambda v, lo: min(max(v, lo + 0.005), lo + ws.size_m - 0.005)  # noqa: E731
        t0 = time.perf_counter()
        cell.support_arm.pre_push(
            Pose(clip(start[0], ws.x_min_m), clip(start[1], ws.y_min_m), 0.01)
        )
        cell.heightmap()
        t1 = time.perf_counter()
        cell.support_arm.push(Pose(clip(end[0], ws.x_min_m), clip(end[1], ws.y_min_m), 0.01))
        cell.heightmap()
        t2 = time.perf_counter()
        times += [t1 - t0, t2 - t1]
    cell.close()
    return {"primitive_steps_per_s": _median_rate(times)}


def bench_targeted_pick(steps: int, seed: int) -> dict:
    """Clutter: picks at random object pixels and pushes through the pile, scene rebuilt
    every 6 episodes as the task's reset does; rebuild cost reported apart."""
    task = get_task("targeted-pick")
    cell = make_cell("sim", Workspace(), task, seed)
    rng = np.random.default_rng(seed)
    ws = cell.workspace
    times, rebuild = [], []
    for i in range(steps):
        if i % 6 == 0:
            t0 = time.perf_counter()
            cell.request_scene("bench")
            rebuild.append(time.perf_counter() - t0)
        hm = cell.heightmap()
        rows, cols = np.nonzero(hm > 0.01)
        k = int(rng.integers(len(rows)))
        x, y = ws.pixel_to_world(rows[k], cols[k])
        t0 = time.perf_counter()
        if i % 2 == 0:
            z = max(ws.grasp_height(hm, rows[k], cols[k]) - 0.015, 0.005)
            cell.main_arm.pick(Pose(x, y, z, float(rng.uniform(0, math.pi))))
            cell.heightmap()
            times.append(time.perf_counter() - t0)
            if cell.gripper.object_detected():
                cell.support_arm.place(Pose(ws.center_x_m, ws.center_y_m, z + 0.003))
        else:
            angle = rng.uniform(0, 2 * math.pi)
            start = Pose(
                min(max(x - 0.05 * math.cos(angle), 0.305), 0.695),
                min(max(y - 0.05 * math.sin(angle), -0.195), 0.195),
                0.01,
            )
            cell.support_arm.pre_push(start)
            cell.heightmap()
            t1 = time.perf_counter()
            end = Pose(
                min(max(x + 0.05 * math.cos(angle), 0.305), 0.695),
                min(max(y + 0.05 * math.sin(angle), -0.195), 0.195),
                0.01,
            )
            cell.support_arm.push(end)
            cell.heightmap()
            times += [t1 - t0, time.perf_counter() - t1]
    cell.close()
    return {
        "primitive_steps_per_s": _median_rate(times),
        "mean_primitive_steps_per_s": len(times) / sum(times),
        "scene_rebuild_ms_median": 1e3 * statistics.median(rebuild),
    }


def bench_drawer_pick(steps: int, seed: int) -> dict:
    """Each episode as the task runs it: a fresh scene (its reset asks every episode), on a
    closed drawer a Pre-Push into the handle's gap and a Push that pulls it open, then a
    suction Pick at a random pixel of what stands above the table. The gap is found from
    the cabinet's pose: a benchmark's shortcut, not what a policy knows."""
    import pybullet as pb

    from robot.suction import suction_z
    from robot.types import Primitive, Tool
    from sim_backend.drawer import drawer_opening_m

    task = get_task("drawer-pick")
    cell = make_cell("sim", Workspace(), task, seed)
    rng = np.random.default_rng(seed)
    ws = cell.workspace
    times, rebuild, picked = [], [], 0
    episodes = 0
    while len(times) < steps:
        t0 = time.perf_counter()
        cell.request_scene("bench")
        cell.heightmap()
        rebuild.append(time.perf_counter() - t0)
        episodes += 1
        cabinet = cell.objects[1]
        if drawer_opening_m(cell.client, cabinet) < 0.01:
            (cx, cy, _), orn = pb.getBasePositionAndOrientation(
                cabinet, physicsClientId=cell.client
            )
            yaw = pb.getEulerFromQuaternion(orn)[2]
            ax, ay = math.cos(yaw), math.sin(yaw)
            gx, gy = cx + 0.085 * ax, cy + 0.085 * ay
            t0 = time.perf_counter()
            cell.support_arm.execute(Primitive.PRE_PUSH, Pose(gx, gy, 0.01))
            cell.heightmap()
            t1 = time.perf_counter()
            cell.support_arm.execute(Primitive.PUSH, Pose(gx + 0.1 * ax, gy + 0.1 * ay, 0.01))
            cell.heightmap()
            times += [t1 - t0, time.perf_counter() - t1]
        hm = cell.heightmap()
        rows, cols = np.nonzero(hm > 0.01)
        k = int(rng.integers(len(rows)))
        x, y = ws.pixel_to_world(rows[k], cols[k])
        z = suction_z(ws.grasp_height(hm, rows[k], cols[k], radius_px=2))
        t0 = time.perf_counter()
        result = cell.main_arm.execute(Primitive.PICK, Pose(x, y, z), Tool.SUCTION)
        cell.heightmap()
        times.append(time.perf_counter() - t0)
        picked += bool(result.object_detected)
        if result.object_detected:
            cell.deliver_held()
    cell.close()
    per_episode = statistics.median(rebuild)
    return {
        "primitive_steps_per_s": _median_rate(times),
        "mean_primitive_steps_per_s": len(times) / sum(times),
        # with the scene rebuilt every episode, as the task's reset asks for one
        "loop_steps_per_s": len(times) / (sum(times) + sum(rebuild)),
        "scene_rebuild_ms_median": 1e3 * per_episode,
        "random_pick_success": picked / episodes,
    }


def bench_drag_pick(steps: int, seed: int) -> dict:
    """A full bin (9 objects), refilled every 15 episodes as the task's reset does: 6-DOF
    picks at random object pixels (random rotation and tilts, a random height bin at or
    below the top, posed by app.training.acting's rule) alternating with a suction Pre-Drag on a
    random object pixel and a Drag towards the centre; rebuild cost reported apart."""
    from app.training.acting import Observation, pose_for
    from learning.agent import Decision
    from robot.types import Primitive, Tool

    task = get_task("drag-pick")
    six = task.main.six_dof
    cell = make_cell("sim", Workspace(), task, seed)
    rng = np.random.default_rng(seed)
    ws = cell.workspace
    times, rebuild = [], []
    for i in range(steps):
        if i % task.scene_every == 0:
            t0 = time.perf_counter()
            cell.request_scene("bench")
            rebuild.append(time.perf_counter() - t0)
        hm = cell.heightmap()
        rows, cols = np.nonzero(hm > 0.01)
        if not len(rows):
            cell.request_scene("bench")
            continue
        k = int(rng.integers(len(rows)))
        x, y = ws.pixel_to_world(rows[k], cols[k])
        t0 = time.perf_counter()
        if i % 2 == 0:
            top = ws.grasp_height(hm, rows[k], cols[k])
            z_bins = np.nonzero(six.z_centres() <= top)[0]
            decision = Decision(
                (int(rows[k]), int(cols[k])),
                int(rng.integers(16)),
                hm,
                np.zeros(16, np.float32),
                0.0,
                True,
                z_bin=int(rng.choice(z_bins)) if len(z_bins) else 0,
                phi_bin=int(rng.integers(six.tilt_bins)),
                theta_bin=int(rng.integers(six.tilt_bins)),
            )
            obs = Observation(hm, 0, hm)
            pose = pose_for(Primitive.PICK, decision, obs, cell, cell.main_arm, 16, six_dof=six)
            result = cell.main_arm.execute(Primitive.PICK, pose)
            cell.heightmap()
            times.append(time.perf_counter() - t0)
            if result.object_detected:
                cell.deliver_held()
        else:
            cell.support_arm.execute(Primitive.PRE_DRAG, Pose(x, y, 0.01), Tool.SUCTION)
            cell.heightmap()
            t1 = time.perf_counter()
            end = Pose((x + ws.center_x_m) / 2, (y + ws.center_y_m) / 2, 0.01)
            cell.support_arm.execute(Primitive.DRAG, end, Tool.SUCTION)
            cell.heightmap()
            times += [t1 - t0, time.perf_counter() - t1]
    cell.close()
    return {
        "primitive_steps_per_s": _median_rate(times),
        "mean_primitive_steps_per_s": len(times) / sum(times),
        "scene_rebuild_ms_median": 1e3 * statistics.median(rebuild),
    }


def bench_heightmap(repeats: int, seed: int) -> dict:
    """Render + projection time, and what a replay transition (two heightmaps) costs."""
    out = {}
    for name in ("block-pick", "targeted-pick"):
        cell = make_cell("sim", Workspace(), get_task(name), seed)
        times, sizes = [], []
        for i in range(repeats):
            if i % 10 == 0:
                cell.request_scene("bench")
            t0 = time.perf_counter()
            hm = cell.heightmap()
            times.append(time.perf_counter() - t0)
            memory = ReplayMemory()
            memory.add(Transition(hm, 0, (0, 0), 0, 0.0, hm, 0, True))
            sizes.append(memory.bytes_per_transition())
        cell.close()
        out[name] = {
            "median_ms": 1e3 * statistics.median(times),
            "p95_ms": 1e3 * float(np.percentile(times, 95)),
            "replay_bytes_per_transition_median": statistics.median(sizes),
            "replay_bytes_per_transition_max": max(sizes),
        }
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--steps", type=int, default=200)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--only", nargs="+", choices=sorted(BENCHES), help="default: all")
    args = parser.parse_args()
    out = {
        name: BENCHES[name](args.steps, args.seed)
        for name in BENCHES
        if args.only is None or name in args.only
    }
    print(json.dumps(out | {"steps": args.steps}, indent=2))


BENCHES = {
    "block-pick": bench_block_pick,
    "block-push": lambda steps, seed: bench_block_push(steps // 2, seed),
    "targeted-pick": lambda steps, seed: bench_targeted_pick(steps // 2, seed),
    "drawer-pick": lambda steps, seed: bench_drawer_pick(steps // 2, seed),
    "drag-pick": lambda steps, seed: bench_drag_pick(steps // 2, seed),
    "heightmap_render": bench_heightmap,
}


if __name__ == "__main__":
    main()
