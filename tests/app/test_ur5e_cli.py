"""The real-cell CLI flows against the fakes: a short training session on `--backend ur5e`
with the PyBullet cell as the plant behind them, `check`, `calibrate hand-eye`,
`calibrate colour`, and bad cell files refused before anything connects."""

import csv
import json
import sys

import cv2
import numpy as np
import pytest

from app.cli import main
from app.domains.backends import make_cell
from app.domains.tasks import get_task
from robot.types import RobotError
from robot.workspace import Workspace
from tests.fakes.plant import Robot, WallClock, fake_zivid_module, plant_cloud_mm, rtde_fakes
from tests.fakes.robotiq import FakeRobotiqServer
from tests.robot.test_ur5e_backend import HAND_EYE, REPO, write_cell


def _fakes_over_a_plant(monkeypatch, seed: int):
    """Fake ur_rtde, Robotiq and Zivid over one PyBullet plant, in place of the real ones."""
    plant = make_cell("sim", Workspace(), get_task("block-pick"), seed)
    robot = Robot(plant=plant, clock=WallClock(), time_scale=200.0)
    server = FakeRobotiqServer(plant=plant, latency_s=0.01, stroke_s=0.03)
    zivid = fake_zivid_module(lambda: plant_cloud_mm(plant, HAND_EYE, 0.0), color=True)
    monkeypatch.setitem(sys.modules, "zivid", zivid)
    monkeypatch.setattr("robot.ur5e.cell.CONNECT_RTDE", lambda ip: rtde_fakes(robot))
    monkeypatch.setattr(
        "robot.ur5e.cell.UR5eCell.request_scene",
        lambda self, instruction: plant.request_scene(instruction),
    )
    return plant, robot, server, zivid


@pytest.fixture
def plant_cell(tmp_path, monkeypatch):
    """A cell file whose devices are fakes over one PyBullet plant."""
    plant, robot, server, zivid = _fakes_over_a_plant(monkeypatch, 2)
    frame = np.zeros((48, 64, 3), np.uint8)
    for i in range(200):
        cv2.imwrite(str(tmp_path / f"side_{i}.png"), frame)
    path = write_cell(
        tmp_path,
        **{
            "gripper.host": '"127.0.0.1"',
            "gripper.port": server.port,
            "side_camera.device": f'"{tmp_path}/side_%d.png"',
        },
    )
    yield path, plant, robot, server, zivid
    server.close()
    plant.close()


@pytest.mark.slow
def test_train_block_pick_on_the_ur5e_backend_against_fakes(plant_cell, tmp_path, capsys):
    cell, plant, robot, server, zivid = plant_cell
    run = tmp_path / "run"
    before = plant.object_poses()
    assert (
        main(
            [
                "train",
                "block-pick",
                "--no-gate",
                "--backend",
                "ur5e",
                "--cell",
                str(cell),
                "--steps",
                "4",
                "--support-steps",
                "3",
                "--seed",
                "2",
                "--no-console",
                "--operator",
                "auto",
                "--run-dir",
                str(run),
            ]
        )
        == 0
    ), capsys.readouterr().err
    with (run / "metrics.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert [r["step"] for r in rows if r["policy"] == "main"][:4] == ["1", "2", "3", "4"]
    assert robot.moves > 20 and robot.safety_checks > 20  # every move was checked first
    assert any(c.startswith("SET POS") for c in server.commands)
    assert "config.toml" in {p.name for p in run.iterdir()}
    assert (run / "checkpoints" / "main_0000004.pt").is_file()
    assert (run / "checkpoints" / "support_0000003.pt").is_file()
    assert robot.tcp[:3] == pytest.approx([0.18, 0.0, 0.35], abs=2e-3)  # home at the end
    # the motions had consequences in the plant: the block was moved (picked and re-placed
    # by the resets, or pushed)
    moved = np.hypot(*np.subtract(before[0][0][:2], plant.object_poses()[0][0][:2]))
    assert moved > 0.01


def test_check_prints_what_answered(plant_cell, capsys):
    cell, *_ = plant_cell
    assert main(["check", "--cell", str(cell)]) == 0
    text = capsys.readouterr().out
    for device in ("robot (ur_rtde)", "gripper (Robotiq", "depth camera (Zivid)", "side camera"):
        assert device in text
    assert text.count("yes") == 5  # the four devices and the hand-eye transform


def test_check_with_nothing_there(tmp_path, monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "zivid", None)
    cell = write_cell(
        tmp_path, **{"robot.ip": '"127.0.0.1"', "gripper.port": 1, "gripper.timeout_s": 0.5}
    )
    assert main(["check", "--cell", str(cell)]) == 1
    text = capsys.readouterr().out
    rows = {
        line.split("│")[1].strip(): line.split("│")[2].strip()
        for line in text.splitlines()
        if line.count("│") >= 4
    }
    assert [
        rows[d]
        for d in (
            "robot (ur_rtde)",
            "gripper (Robotiq socket)",
            "depth camera (Zivid)",
            "side camera (OpenCV)",
        )
    ] == ["no"] * 4
    assert "no UR controller" in text and "Zivid" in text


def test_calibrate_hand_eye_and_colour(plant_cell, tmp_path, capsys):
    cell, plant, robot, server, zivid = plant_cell
    poses = [[0.45 + 0.02 * i, -0.05 + 0.02 * i, 0.30, 3.1, 0.1 * (i % 2), 0.0] for i in range(6)]
    (tmp_path / "poses.toml").write_text(f"poses = {poses}\n")
    assert (
        main(
            ["calibrate", "hand-eye", "--cell", str(cell), "--poses", str(tmp_path / "poses.toml")]
        )
        == 0
    )
    text = capsys.readouterr().out
    written = np.load(tmp_path / "hand_eye.npy")
    assert np.allclose(written, HAND_EYE)  # Zivid's millimetres back to metres
    inputs = zivid.calibration.inputs
    assert len(inputs) == 6
    assert inputs[0][0][:3, 3] == pytest.approx(np.array(poses[0][:3]) * 1000)  # poses in mm
    assert "translation residual" in text and "hand_eye.npy" in text
    (tmp_path / "few.toml").write_text("poses = [[0.4, 0, 0.3, 3.1, 0, 0]]\n")
    assert (
        main(["calibrate", "hand-eye", "--cell", str(cell), "--poses", str(tmp_path / "few.toml")])
        == 1
    )
    assert "at least 6 robot poses" in capsys.readouterr().err

    blue = np.zeros((48, 64, 3), np.uint8)
    blue[...] = (190, 40, 30)  # BGR: a blue target held in the middle of the frame
    for i in range(5):
        cv2.imwrite(str(tmp_path / f"blue_{i}.png"), blue)
    cell2 = write_cell(tmp_path, **{"side_camera.device": f'"{tmp_path}/blue_%d.png"'})
    assert main(["calibrate", "colour", "--cell", str(cell2)]) == 0
    text = capsys.readouterr().out
    assert "channel = 2" in text and "min_value = 133" in text and "blue" in text


@pytest.mark.parametrize(
    "argv,needle",
    [
        (["train", "block-pick", "--backend", "ur5e"], "--backend ur5e needs --cell cell.toml"),
        (["train", "block-pick", "--cell", "cell.toml"], "--cell is for a real cell"),
        (
            ["check", "--cell", "/nonexistent/cell.toml"],
            "cell file /nonexistent/cell.toml not found",
        ),
    ],
)
def test_real_cell_flags_refused_in_one_line(argv, needle, capsys):
    assert main(argv) == 1
    err = capsys.readouterr().err.strip()
    assert needle in err and len(err.splitlines()) == 1


def test_a_bad_cell_file_is_refused_before_anything_connects(tmp_path, monkeypatch, capsys):
    connected = []
    monkeypatch.setattr("robot.ur5e.cell.CONNECT_RTDE", lambda ip: connected.append(ip))
    cell = write_cell(tmp_path, **{"robot.speed_mps": 3.0, "robot.ip": None})
    assert (
        main(
            [
                "train",
                "block-pick",
                "--no-gate",
                "--backend",
                "ur5e",
                "--cell",
                str(cell),
                "--no-console",
                "--operator",
                "auto",
                "--run-dir",
                str(tmp_path / "r"),
            ]
        )
        == 1
    )
    err = capsys.readouterr().err
    assert "[robot] ip is missing" in err and "[robot] speed_mps must be a number within" in err
    assert not connected and not (tmp_path / "r").exists()


def test_a_resumed_real_cell_run_keeps_the_console_operator(plant_cell, tmp_path, capsys):
    cell, *_ = plant_cell
    run = tmp_path / "run"
    assert (
        main(
            [
                "train",
                "block-pick",
                "--no-gate",
                "--backend",
                "ur5e",
                "--cell",
                str(cell),
                "--stage",
                "main",
                "--steps",
                "1",
                "--no-console",
                "--operator",
                "auto",
                "--no-record",
                "--run-dir",
                str(run),
            ]
        )
        == 0
    )
    capsys.readouterr()
    # resuming a ur5e run: reset prompts need a person, whatever --backend defaults to
    assert main(["train", "block-pick", "--resume", "--run-dir", str(run), "--no-console"]) == 1
    err = capsys.readouterr().err.strip()
    assert "--backend ur5e needs the console to answer reset prompts" in err
    assert len(err.splitlines()) == 1


def test_commissioning_walkthrough_from_a_cell_file_without_hand_eye(tmp_path, monkeypatch, capsys):
    """The README's steps, in order, against the fakes: check (hand-eye missing), a session
    refused until calibrated, calibrate hand-eye, calibrate colour, check --motion, train."""
    plant, robot, server, zivid = _fakes_over_a_plant(monkeypatch, 5)
    red = np.zeros((48, 64, 3), np.uint8)
    red[...] = (30, 30, 200)  # BGR: the red target held up to the side camera
    for i in range(400):
        cv2.imwrite(str(tmp_path / f"side_{i}.png"), red)
    text = (REPO / "cell.example.toml").read_text().replace('"192.168.1.10"', '"127.0.0.1"')
    text = text.replace("port = 63352", f"port = {server.port}")
    text = text.replace("device = 0 ", f'device = "{tmp_path}/side_%d.png" ')
    cell = tmp_path / "cell.toml"
    cell.write_text(text)
    (tmp_path / "zivid_settings.yml").write_text("__version__: 1\n")
    try:
        # 1. check: every device answers; the hand-eye transform is still to do
        assert main(["check", "--cell", str(cell)]) == 0, capsys.readouterr().err
        rows = _rows(capsys.readouterr().out)
        assert rows["hand-eye transform"] == "missing"
        assert [v for k, v in rows.items() if k != "hand-eye transform"] == ["yes"] * 4
        # 2. a session needs it: refused in one line, nothing written
        assert (
            main(
                [
                    "train",
                    "block-pick",
                    "--no-gate",
                    "--backend",
                    "ur5e",
                    "--cell",
                    str(cell),
                    "--no-console",
                    "--run-dir",
                    str(tmp_path / "early"),
                ]
            )
            == 1
        )
        err = capsys.readouterr().err.strip()
        assert "hand_eye is missing" in err and len(err.splitlines()) == 1
        assert not (tmp_path / "early").exists()
        # 3. calibrate hand-eye: residuals, the transform written where the cell file says
        poses = [
            [0.45 + 0.02 * i, -0.05 + 0.02 * i, 0.30, 3.1, 0.1 * (i % 2), 0.0] for i in range(6)
        ]
        (tmp_path / "poses.toml").write_text(f"poses = {poses}\n")
        assert (
            main(
                [
                    "calibrate",
                    "hand-eye",
                    "--cell",
                    str(cell),
                    "--poses",
                    str(tmp_path / "poses.toml"),
                ]
            )
            == 0
        ), capsys.readouterr().err
        assert "translation residual" in capsys.readouterr().out
        assert np.allclose(np.load(tmp_path / "hand_eye.npy"), HAND_EYE)
        # 4. calibrate colour, from the side camera alone
        assert main(["calibrate", "colour", "--cell", str(cell)]) == 0
        assert "channel = 0" in capsys.readouterr().out
        # 5. check --motion: hand-eye found with its residuals; the box's corners, slowly
        assert main(["check", "--cell", str(cell), "--motion", "--yes"]) == 0, (
            capsys.readouterr().err
        )
        out = capsys.readouterr().out
        assert _rows(out)["hand-eye transform"] == "yes" and "residuals median" in out
        for corner in ("x-min y-min", "x-max y-min", "x-max y-max", "x-min y-max"):
            assert corner in out
        assert robot.tcp[:3] == pytest.approx([0.18, 0.0, 0.35], abs=2e-3)
        # 6. the first session, at 30 % speed
        before = len(robot.speeds)
        assert (
            main(
                [
                    "train",
                    "block-pick",
                    "--no-gate",
                    "--backend",
                    "ur5e",
                    "--cell",
                    str(cell),
                    "--steps",
                    "2",
                    "--support-steps",
                    "2",
                    "--no-console",
                    "--operator",
                    "auto",
                    "--no-record",
                    "--speed-scale",
                    "0.3",
                    "--run-dir",
                    str(tmp_path / "run"),
                ]
            )
            == 0
        ), capsys.readouterr().err
        assert (tmp_path / "run" / "checkpoints" / "support_0000002.pt").is_file()
        # the cell file's moveL, guarded-descent and moveJ speeds, scaled
        linear, contact, joint = 0.3 * 0.10, 0.3 * 0.02, 0.3 * 0.5
        assert set(np.round(robot.speeds[before:], 9)) == {linear, contact, joint}
    finally:
        server.close()
        plant.close()


def _rows(table_text: str) -> dict[str, str]:
    return {
        line.split("│")[1].strip(): line.split("│")[2].strip()
        for line in table_text.splitlines()
        if line.count("│") >= 4 and line.split("│")[1].strip()
    }


def test_a_refused_real_cell_start_leaves_no_run_directory(tmp_path, monkeypatch, capsys):
    def unreachable(ip):
        raise RobotError(f"no UR controller answered at {ip}")

    monkeypatch.setattr("robot.ur5e.cell.CONNECT_RTDE", unreachable)
    server = FakeRobotiqServer(sta=3)
    try:
        cell = write_cell(tmp_path, **{"robot.ip": '"127.0.0.1"', "gripper.port": server.port})
        argv = [
            "train",
            "block-pick",
            "--no-gate",
            "--backend",
            "ur5e",
            "--cell",
            str(cell),
            "--no-console",
            "--operator",
            "auto",
            "--run-dir",
            str(tmp_path / "r"),
        ]
        assert main(argv) == 1
        assert "no UR controller answered" in capsys.readouterr().err
        assert not (tmp_path / "r").exists()
    finally:
        server.close()


@pytest.mark.slow
def test_eval_and_run_a_trained_policy_on_the_ur5e_backend(plant_cell, tmp_path, capsys):
    """A policy trained in the sim, evaluated and put to work on the (fake) real cell."""
    cell, plant, robot, server, zivid = plant_cell
    run = tmp_path / "trained"
    assert (
        main(
            [
                "train",
                "block-pick",
                "--no-gate",
                "--steps",
                "3",
                "--support-steps",
                "2",
                "--no-console",
                "--no-record",
                "--run-dir",
                str(run),
            ]
        )
        == 0
    )
    capsys.readouterr()
    assert (
        main(
            [
                "eval",
                str(run),
                "--backend",
                "ur5e",
                "--cell",
                str(cell),
                "--episodes",
                "2",
                "--no-console",
                "--operator",
                "auto",
                "--seed",
                "5",
            ]
        )
        == 0
    ), capsys.readouterr().err
    written = json.loads((run / "eval-ur5e-any-5.json").read_text())
    assert written["backend"] == "ur5e" and written["M-S-Equi"]["episodes"] == 2
    assert len(written["M-Equi"]["ci95"]) == 2 and "results:" in capsys.readouterr().out
    # production needs somewhere for the picks to go: refused in one line, nothing moved
    moves = robot.moves
    assert (
        main(
            [
                "run",
                "block-pick",
                "--policies",
                str(run),
                "--backend",
                "ur5e",
                "--cell",
                str(cell),
                "--episodes",
                "2",
                "--no-console",
                "--operator",
                "auto",
            ]
        )
        == 1
    )
    assert "drop_pose is missing" in capsys.readouterr().err and robot.moves == moves
    with_drop = write_cell(
        tmp_path,
        **{
            "gripper.host": '"127.0.0.1"',
            "gripper.port": server.port,
            "side_camera.device": f'"{tmp_path}/side_%d.png"',
            "robot.drop_pose": "[0.3, -0.3, 0.3, 3.14159, 0.0, 0.0]",
        },
    )
    out_dir = tmp_path / "production"
    assert (
        main(
            [
                "run",
                "block-pick",
                "--policies",
                str(run),
                "--backend",
                "ur5e",
                "--cell",
                str(with_drop),
                "--episodes",
                "2",
                "--no-console",
                "--operator",
                "auto",
                "--out",
                str(out_dir),
            ]
        )
        == 0
    ), capsys.readouterr().err
    summary = json.loads((out_dir / "production.json").read_text())
    assert summary["attempts"] == 2 and summary["backend"] == "ur5e"
    assert (out_dir / "session.rrd").is_file() and "picks/h" in capsys.readouterr().out


def test_run_on_the_sim_reports_picks_per_hour(tmp_path, capsys):
    run = tmp_path / "trained"
    assert (
        main(
            [
                "train",
                "block-push",
                "--no-gate",
                "--steps",
                "3",
                "--support-steps",
                "2",
                "--no-console",
                "--no-record",
                "--run-dir",
                str(run),
            ]
        )
        == 0
    )
    capsys.readouterr()
    assert (
        main(
            [
                "run",
                "block-push",
                "--policies",
                str(run),
                "--episodes",
                "3",
                "--no-console",
                "--no-record",
                "--out",
                str(tmp_path / "p"),
            ]
        )
        == 0
    )
    out = capsys.readouterr().out
    assert "picks/h" in out and "supporting actions per pick" in out
    summary = json.loads((tmp_path / "p" / "production.json").read_text())
    assert summary["attempts"] == 3 and summary["picks_per_hour"] >= 0
    assert main(["run", "block-pick", "--policies", str(run), "--no-console"]) == 1
    assert "holds block-push policies" in capsys.readouterr().err


def test_a_suction_task_on_the_real_cell_is_refused_in_one_line(tmp_path, monkeypatch, capsys):
    def connect(ip):  # never reached: the refusal comes first
        raise AssertionError("connected")

    monkeypatch.setattr("robot.ur5e.cell.CONNECT_RTDE", connect)
    cell = write_cell(tmp_path, **{"robot.ip": '"127.0.0.1"', "gripper.host": '"127.0.0.1"'})
    argv = [
        "train",
        "drawer-pick",
        "--no-gate",
        "--backend",
        "ur5e",
        "--cell",
        str(cell),
        "--no-console",
    ]
    argv += ["--operator", "auto", "--run-dir", str(tmp_path / "r")]
    assert main(argv) == 1
    err = capsys.readouterr().err.strip()
    assert "drawer-pick needs a suction gripper" in err and len(err.splitlines()) == 1
    assert not (tmp_path / "r").exists()
