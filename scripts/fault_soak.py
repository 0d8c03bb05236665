"""The fault soak: `train block-push --backend ur5e` against the device fakes (tests/fakes:
ur_rtde, the Robotiq URCap socket, Zivid) over the PyBullet plant, with faults injected at
random — protective stops mid-move and mid-descent, unlock refusals, RTDE link drops,
gripper connection drops and slow replies, camera timeouts — and `kill -9` of the session
`--kills` times. Each session is a worker process that runs the CLI's own `train`; the driver
plays the operator: it resumes (`train --resume`) after a kill, and after a fault the
session escalated (its one line on stderr). Prints one JSON object: faults injected,
recovered and escalated per kind, transitions journalled against primitives executed, every
move's TCP and payload against the cell file's, and the tracebacks seen.

    python scripts/fault_soak.py --steps 300 --support-steps 200 --rate 0.25

The fakes' controller runs on a clock `--speedup` times faster than the wall (the protective
stop's 5.5 s wait, the reconnect's 2 s), so a soak of hundreds of faults takes minutes.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))  # the fakes live in tests/
KINDS = (
    "stop_mid_move",
    "stop_mid_descent",
    "unlock_refused",
    "rtde_drop",
    "gripper_drop",
    "gripper_slow",
    "camera_timeout",
)


class FastClock:
    """The controller's clock, `k` times the wall's: a wait of s costs s / k."""

    def __init__(self, k: float) -> None:
        self.k, self.m0 = k, time.monotonic()

    def __call__(self) -> float:
        return 1000.0 + (time.monotonic() - self.m0) * self.k

    def sleep(self, s: float) -> None:
        time.sleep(max(0.0, s) / self.k)


def worker(args) -> None:
    """One session: the fakes in place of the devices, faults injected, the CLI's train."""
    import functools

    import numpy as np

    import robot.ur5e.cell as ur5e_cell
    from app.cli import main
    from app.domains.backends import make_cell
    from app.domains.tasks import get_task
    from robot.ur5e.arm import UR5eArm
    from robot.workspace import Workspace
    from tests.fakes.plant import (
        FakeDashboard,
        Robot,
        fake_zivid_module,
        plant_cloud_mm,
        rtde_fakes,
    )
    from tests.fakes.robotiq import FakeRobotiqServer
    from tests.robot.test_ur5e_backend import HAND_EYE

    stats_path = Path(args.stats)
    stats = {k: 0 for k in KINDS} | {"moves": 0, "wrong_tool_moves": 0, "collisions": 0}
    rng = np.random.default_rng(args.seed + os.getpid())
    plant = make_cell("sim", Workspace(), get_task("block-push"), args.seed)
    clock = FastClock(args.speedup)
    # the fast clock turns the arm's few real milliseconds per force poll into `speedup` times
    # as much controller time: the contact may be pushed on that long before a guard sees it
    robot = Robot(plant=plant, clock=clock, time_scale=4.0, blocked_s=0.02 * args.speedup)
    server = FakeRobotiqServer(plant=plant, latency_s=0.01, stroke_s=0.03)
    zivid = fake_zivid_module(lambda: plant_cloud_mm(plant, HAND_EYE, 0.0))
    sys.modules["zivid"] = zivid
    ur5e_cell.CONNECT_RTDE = lambda ip: rtde_fakes(robot)
    ur5e_cell.UR5eCell.request_scene = lambda self, text: plant.request_scene(text)
    ur5e_cell.UR5eArm = functools.partial(UR5eArm, clock=clock, sleep=clock.sleep)
    tcp = np.array([0.0, 0.0, 0.232, 0.0, 0.0, 0.0])  # the cell file's (cell.example.toml)
    contact_mps = 0.02
    rate = args.rate / 8  # per move: about eight moves a primitive

    def save() -> None:
        stats["collisions"] = len(robot.collisions)  # unguarded moves that met something
        stats["collided"] = [[round(v, 3) for v in (sp, *a, *b)] for sp, a, b in robot.collisions]
        tmp = stats_path.with_suffix(".tmp")
        tmp.write_text(json.dumps(stats))
        tmp.replace(stats_path)

    def inject(kind: str, move: int, speed: float) -> bool:
        if kind == "drop":  # checked first at each move: the books for every move here
            stats["moves"] += 1
            if not np.allclose(robot.tcp_offset, tcp) or abs(robot.payload[0] - 1.025) > 1e-6:
                stats["wrong_tool_moves"] += 1
            for name, hit in (
                ("gripper_drop", lambda: setattr(server, "drop_after", len(server.commands))),
                ("gripper_slow", lambda: setattr(server, "delay_s", 0.4)),
                ("camera_timeout", lambda: zivid.state.update(failing=1)),
            ):
                if rng.random() < rate:
                    hit()
                    stats[name] += 1
            if server.delay_s and rng.random() < 0.5:
                server.delay_s = 0.0  # slow for a few replies, then answering again
            if rng.random() < rate:
                stats["rtde_drop"] += 1
                robot.link_down_s = 1e6 if rng.random() < args.stuck else 3.0
                save()
                return True
            save()
            return False
        descent = abs(speed - contact_mps) < 1e-9
        # about one descent in four moves: as often per primitive as the other kinds; a
        # stop between descents at twice the move rate (at 1x, 94 in 500 primitives at
        # --rate 0.4: the other kinds' 126-209 came from the same rate)
        if rng.random() < (4 * rate if descent else 2 * rate):
            stats["stop_mid_descent" if descent else "stop_mid_move"] += 1
            save()
            return True
        return False

    robot.inject = inject
    unlock = FakeDashboard.unlockProtectiveStop

    def refusing(self):
        if rng.random() < 0.3:  # refused: as within 5 s, or a dashboard that did not answer
            stats["unlock_refused"] += 1
            save()
            raise RuntimeError("Unlock protective stop failure: Cannot unlock protective stop")
        return unlock(self)

    FakeDashboard.unlockProtectiveStop = refusing
    cell = _write_cell(Path(args.cell), server.port)
    argv = [
        "train",
        "block-push",
        "--backend",
        "ur5e",
        "--cell",
        str(cell),
        "--no-console",
        "--no-record",
        "--operator",
        "auto",
        "--run-dir",
        args.run,
        "--exit-when-done",
    ]
    if (Path(args.run) / "config.toml").is_file():
        argv.append("--resume")
    else:
        argv += ["--steps", str(args.steps), "--support-steps", str(args.support_steps)]
        argv += ["--seed", str(args.seed), "--no-gate", "--fixed-steps"]
        if args.sigma is not None:
            argv += ["--sigma", str(args.sigma)]
    try:
        code = main(argv)
    finally:
        save()
        server.close()
        plant.close()
    sys.exit(code)


def _write_cell(folder: Path, gripper_port: int) -> Path:
    """cell.example.toml on loopback (never its 192.168 address), an inline hand-eye, the fake
    gripper's port and an image sequence as the side camera."""
    import cv2
    import numpy as np

    from tests.robot.test_ur5e_backend import write_cell

    folder.mkdir(parents=True, exist_ok=True)
    for i in range(20):
        cv2.imwrite(str(folder / f"side_{i}.png"), np.zeros((48, 64, 3), np.uint8))
    return write_cell(
        folder,
        **{
            "robot.ip": '"127.0.0.1"',
            "gripper.host": '"127.0.0.1"',
            "gripper.port": gripper_port,
            "side_camera.device": f'"{folder}/side_%d.png"',
        },
    )


def _executed(run: Path, stage: str) -> int:
    """The stage's primitives as its trainer counted them (the session state it saves after
    each one; a resume continues that count): each should have its transition journalled.
    Stage 2's main picks are the frozen policy's and store nothing."""
    try:
        return int(json.loads((run / f"session-{stage}.json").read_text())["step"])
    except FileNotFoundError:
        return 0


def _steps(run: Path) -> int:
    try:
        return sum(1 for _ in (run / "metrics.csv").open()) - 1
    except FileNotFoundError:
        return 0


def _kind_of(line: str) -> str:
    """Which fault an escalated session's line is about."""
    text = line.lower()
    for needle, kind in (
        ("rtde", "rtde_drop"),
        ("refused to unlock", "unlock_refused"),
        ("not released", "unlock_refused"),
        ("protective stops in", "stop_storm"),
        ("zivid", "camera_timeout"),
        ("robotiq", "gripper_drop"),
        ("gripper", "gripper_drop"),
        ("the controller ", "move_not_run"),
    ):
        if needle in text:
            return kind
    return "other"


def driver(args) -> dict:
    import tempfile

    from app.storage.journal import ReplayJournal
    from learning.replay import ReplayMemory

    tmp = Path(args.out or tempfile.mkdtemp(prefix="soak-"))
    tmp.mkdir(parents=True, exist_ok=True)
    run = tmp / "run"
    total = args.steps + args.support_steps
    kill_at = [int(total * (k + 1) / (args.kills + 1)) for k in range(args.kills)]
    sessions, kills, escalated, tracebacks = 0, 0, [], 0
    injected = {k: 0 for k in KINDS}
    moves = wrong = collisions = 0
    collided: list = []
    t0 = time.monotonic()
    while sessions < args.max_sessions:
        sessions += 1
        cell = tmp / "cell"  # one path: a resumed run keeps its cell file (the port rewritten)
        stats = tmp / f"stats{sessions}.json"
        cmd = [sys.executable, __file__, "--worker", "--run", str(run), "--cell", str(cell)]
        cmd += ["--stats", str(stats), "--steps", str(args.steps)]
        cmd += ["--support-steps", str(args.support_steps), "--seed", str(args.seed)]
        cmd += ["--rate", str(args.rate), "--stuck", str(args.stuck)]
        cmd += ["--speedup", str(args.speedup)]
        if args.sigma is not None:
            cmd += ["--sigma", str(args.sigma)]
        err = (tmp / f"stderr{sessions}.txt").open("w")
        proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=err, cwd=ROOT)
        killed = False
        while proc.poll() is None:
            if kill_at and _steps(run) >= kill_at[0]:
                os.kill(proc.pid, signal.SIGKILL)  # kill -9: no checkpoint, no goodbye
                kill_at.pop(0)
                kills += 1
                killed = True
            time.sleep(0.2)
        err.close()
        stderr = (tmp / f"stderr{sessions}.txt").read_text()
        tracebacks += stderr.count("Traceback")
        if stats.is_file():
            s = json.loads(stats.read_text())
            for k in KINDS:
                injected[k] += s[k]
            moves += s["moves"]
            wrong += s["wrong_tool_moves"]
            collisions += s.get("collisions", 0)
            collided += s.get("collided", [])
        if proc.returncode == 0 and not killed:
            break
        if not killed:  # the session escalated a fault: its last line is what the operator read
            lines = [x for x in stderr.strip().splitlines() if x.strip()]
            line = lines[-1] if lines else f"exit {proc.returncode}"
            escalated.append({"kind": _kind_of(line), "line": line[:240]})
            if escalated[-1]["kind"] == "other":
                break  # not a device's line: the soak itself is wrong; say it
    journalled = {}
    for stage in ("main", "support"):
        memory = ReplayMemory()
        loaded = ReplayJournal(run / "replay" / f"{stage}.bin", fsync=False).load_into(
            memory, repair=False
        )
        # a kill between a transition's journal record and the session state's save leaves
        # the state a step behind, and a resume at the stage's cap never saves it again: the
        # journal's own step counter proves that primitive ran
        executed = max(_executed(run, stage), loaded.counters.step)
        journalled[stage] = {"transitions": loaded.transitions, "executed": executed}
    kinds = (*KINDS, "stop_storm", "move_not_run", "other")
    by_kind = {k: sum(e["kind"] == k for e in escalated) for k in kinds}
    return {
        "steps": {"main": args.steps, "support": args.support_steps},
        "sessions": sessions,
        "kills": kills,
        "faults_injected": injected,
        "faults_injected_total": sum(injected.values()),
        "escalated_to_operator": by_kind,
        "escalations": escalated,
        "recovered_total": sum(injected.values()) - len(escalated),
        "transitions_journalled": journalled,
        "transitions_lost": sum(
            max(0, j["executed"] - j["transitions"]) for j in journalled.values()
        ),
        "moves": moves,
        "moves_with_a_wrong_tcp_or_payload": wrong,
        # not injected: protective stops of moves that met something without a force guard
        "collision_stops": collisions,
        "collided_moves": collided[:20],  # speed, from xyz, to xyz (the UR frame)
        "tracebacks": tracebacks,
        "wall_s": round(time.monotonic() - t0, 1),
        "run": str(run),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--steps", type=int, default=300, help="stage 1's picks")
    ap.add_argument("--support-steps", type=int, default=200)
    ap.add_argument("--rate", type=float, default=0.25, help="faults of each kind per primitive")
    ap.add_argument("--stuck", type=float, default=0.1, help="share of link drops that last")
    ap.add_argument("--kills", type=int, default=2)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument(
        "--sigma",
        type=float,
        default=None,
        help="stage 2's threshold (0.99: the supporting policy acts in every task episode, so "
        "its primitives meet the faults too; the task's sigma lets a confident main pick alone)",
    )
    ap.add_argument("--speedup", type=float, default=50.0)
    ap.add_argument("--max-sessions", type=int, default=200)
    ap.add_argument("--out", default=None, help="keep the run and the logs here")
    ap.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--run", help=argparse.SUPPRESS)
    ap.add_argument("--cell", help=argparse.SUPPRESS)
    ap.add_argument("--stats", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.worker:
        worker(args)
        return
    print(json.dumps(driver(args), indent=1))


if __name__ == "__main__":
    main()
