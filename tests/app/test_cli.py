"""CLI flows: good paths end to end, bad input as one line and a non-zero exit."""

import csv
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from app.cli import main

REPO = Path(__file__).resolve().parents[2]
CUDA = torch.cuda.is_available()


def run_cli(*args, cwd=None):
    """The installed console script if present, else the module: a real process."""
    exe = Path(sys.executable).with_name("symrl-robot")
    cmd = [str(exe)] if exe.exists() else [sys.executable, "-m", "app.cli"]
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    return subprocess.run(
        cmd + list(args), capture_output=True, text=True, cwd=cwd, env=env, timeout=300
    )


def test_tasks_lists_both_block_tasks(capsys):
    assert main(["tasks"]) == 0
    text = capsys.readouterr().out
    assert "block-pick" in text and "block-push" in text and "pre-push -> push" in text
    assert "5000" in text  # Targeted-Pick's main picks
    assert "at most 12 supporting episodes" in " ".join(text.split())  # Targeted-Pick's cap
    for method in ("m-equi", "m-s-equi", "m-s-equi-scene", "m-norm-aug", "m-s-norm-aug"):
        assert method in text
    assert "drawer-pick" in text and "pick [S]" in text and "pick [JP]" in text  # Table III
    from app.domains.tasks import get_task

    # Table IV's 6-DOF row for Drag-Pick's main policy
    six = get_task("drag-pick").main.describe()
    assert "x z 36 (0.02-0.20 m) x phi, theta 16 (+-30 deg)" in six
    assert "z 36" not in get_task("block-pick").main.describe()


def test_stage_1_runs_the_task_s_number_of_picks_unless_told(tmp_path):
    from app.domains.tasks import get_task
    from app.training.builder import NewRun, new_run

    def steps(task, given):
        return new_run(
            get_task(task),
            NewRun(steps=given, support_steps=300, run_dir=tmp_path / f"{task}-{given}"),
        )[1].steps

    assert steps("block-pick", None) == 1500 and steps("targeted-pick", None) == 5000
    assert steps("targeted-pick", 20) == 20


@pytest.mark.slow
def test_train_then_eval_end_to_end(tmp_path):
    run_dir = tmp_path / "run"
    done = run_cli(
        "train",
        "block-push",
        "--no-gate",
        "--steps",
        "8",
        "--support-steps",
        "6",
        "--seed",
        "3",
        "--exit-when-done",
        "--run-dir",
        str(run_dir),
    )
    assert done.returncode == 0, done.stderr
    assert "8/8" in done.stdout and "6/6" in done.stdout and "run directory" in done.stdout
    assert (run_dir / "config.toml").is_file() and (run_dir / "metrics.csv").is_file()
    assert list((run_dir / "checkpoints").glob("main_0000008.pt"))
    assert list((run_dir / "checkpoints").glob("support_0000006.pt"))
    evaluated = run_cli(
        "eval", str(run_dir), "--episodes", "3", "--json", "--placement", "reachable"
    )
    assert evaluated.returncode == 0, evaluated.stderr
    result = json.loads(evaluated.stdout)
    assert result["episodes"] == 3 and result["main_checkpoint_step"] == 8
    assert result["support_checkpoint_step"] == 6
    for name in ("M-Equi", "M-S-Equi"):
        r = result[name]
        assert 0.0 <= r["ci95"][0] <= r["declutter_rate"] <= r["ci95"][1] <= 1.0
    # an existing run directory is never overwritten
    again = run_cli("train", "block-pick", "--no-gate", "--steps", "2", "--run-dir", str(run_dir))
    # stage 2 alone from that main policy, with the ablation
    push = run_cli(
        "train",
        "block-push",
        "--no-gate",
        "--stage",
        "support",
        "--main-from",
        str(run_dir),
        "--support-steps",
        "4",
        "--method",
        "m-s-equi-scene",
        "--run-dir",
        str(tmp_path / "push"),
    )
    assert push.returncode == 0, push.stderr
    assert list((tmp_path / "push" / "checkpoints").glob("support_0000004.pt"))
    assert not list((tmp_path / "push" / "checkpoints").glob("main_*.pt"))
    # what that pushing policy does with out-of-reach blocks (a script that prints JSON)
    diag = subprocess.run(
        [
            sys.executable,
            str(REPO / "scripts" / "push_diagnostics.py"),
            str(tmp_path / "push"),
            "--episodes",
            "2",
        ],
        capture_output=True,
        text=True,
        env={**os.environ, "PYTHONPATH": str(REPO)},
        timeout=300,
    )
    assert diag.returncode == 0, diag.stderr
    report = json.loads(diag.stdout)
    assert report["episodes"] == 2 and len(report["per_episode"]) == 2
    for row in report["per_episode"]:
        assert row["push_map_spread"] >= 0.0  # the chosen endpoint is the map's max
        assert 0.0 <= row["push_end_from_centre_m"] <= 0.2 * 2**0.5  # inside the workspace
    assert again.returncode == 1 and "already exists" in again.stderr
    assert len(again.stderr.strip().splitlines()) == 1


@pytest.mark.parametrize(
    "argv,code,needle",
    [
        (
            ["train", "block-stack"],
            1,
            "unknown task 'block-stack'; choose one of: block-pick, block-push",
        ),
        (
            ["train", "block-pick", "--backend", "ur3"],
            1,
            "unknown backend 'ur3'; choose one of: sim, ur5e",
        ),
        (["train", "block-pick", "--steps", "0"], 2, "--steps"),
        (["train", "block-pick", "--steps", "many"], 2, "--steps"),
        (["train", "block-pick", "--frobnicate"], 2, "No such option"),
        (["eval", "/nonexistent/run"], 1, "not a run directory"),
        (["train", "block-pick", "--stage", "both"], 1, "unknown stage 'both'"),
        (["train", "block-pick", "--stage", "support"], 1, "--stage support needs --main-from"),
        (["train", "block-pick", "--method", "joy"], 1, "unknown method 'joy'; choose one of"),
        (
            ["train", "block-pick", "--method", "m-equi", "--stage", "support"],
            1,
            "m-equi has no supporting policy",
        ),
        (["calibrate-sigma", "/nonexistent/run"], 1, "not a run directory"),
        (["train", "block-pick", "--resume"], 1, "--resume needs --run-dir DIR"),
        (
            ["train", "block-pick", "--resume", "--run-dir", "/nonexistent/run"],
            1,
            "/nonexistent/run does not exist; nothing to resume",
        ),
        (["train", "block-pick", "--operator", "robot"], 1, "unknown operator 'robot'"),
        (
            ["train", "block-pick", "--operator", "console", "--no-console"],
            1,
            "--operator console needs the console",
        ),
        (["review", "/nonexistent/run"], 1, "not a run directory"),
        (["train", "block-pick", "--sigma", "1.5"], 1, "--sigma must lie in (0, 1), got 1.5"),
        (["train", "block-pick", "--sigma", "nan"], 1, "--sigma must lie in (0, 1), got nan"),
        (["eval", "/nonexistent/run", "--sigma", "0"], 1, "--sigma must lie in (0, 1), got 0.0"),
        (["train", "block-pick", "--resume", "--sigma", "0.6"], 1, "--sigma is fixed when a run"),
        (["train", "block-pick", "--device", "gpu"], 1, "unknown --device 'gpu'; choose one of"),
        (["eval", "/nonexistent/run", "--device", "tpu"], 1, "unknown --device 'tpu'"),
        (["train", "block-pick", "--net", "huge"], 1, "unknown --net 'huge'; choose one of"),
        *(
            pytest.param(argv, 1, needle, marks=pytest.mark.skipif(CUDA, reason="has CUDA"))
            for argv, needle in (
                (["train", "block-pick", "--device", "cuda"], "--device cuda: no CUDA here"),
                (["run", "block-pick", "--policies", "/x", "--device", "cuda:1"], "no CUDA"),
                (["calibrate-sigma", "/nonexistent/run", "--device", "cuda"], "no CUDA here"),
            )
        ),
    ],
)
def test_bad_input_is_one_line_and_non_zero(capsys, argv, code, needle):
    assert main(argv) == code
    err = capsys.readouterr().err.strip()
    assert needle in err
    assert len(err.splitlines()) == 1 and "Traceback" not in err


def test_eval_names_a_corrupt_checkpoint_and_a_malformed_config(tmp_path, capsys):
    from app.storage.runs import RunConfig, RunDir

    run = RunDir.create(tmp_path / "r", RunConfig(task="block-pick"))
    (run.checkpoints / "main_0000005.pt").write_bytes(b"not a checkpoint")
    assert main(["eval", str(run.path), "--episodes", "1"]) == 1
    err = capsys.readouterr().err
    assert "main_0000005.pt is corrupt or truncated" in err and len(err.strip().splitlines()) == 1
    run.config_path.write_text("task = [unclosed")
    assert main(["eval", str(run.path)]) == 1
    assert "config.toml is malformed" in capsys.readouterr().err


def test_eval_on_a_placement_the_sim_does_not_know(tmp_path, capsys):
    assert (
        main(
            [
                "train",
                "block-pick",
                "--stage",
                "main",
                "--steps",
                "1",
                "--run-dir",
                str(tmp_path / "r"),
                "--no-console",
            ]
        )
        == 0
    )
    capsys.readouterr()
    assert main(["eval", str(tmp_path / "r"), "--placement", "on-the-moon"]) == 1
    err = capsys.readouterr().err
    assert (
        "unknown placement 'on-the-moon'; choose one of: any, reachable, unreachable, split"
        in " ".join(err.split())
    )


def test_eval_split_reports_the_hard_and_the_easy_half_and_their_even_mix(tmp_path, capsys):
    assert (
        main(
            [
                "train",
                "block-pick",
                "--stage",
                "main",
                "--steps",
                "1",
                "--run-dir",
                str(tmp_path / "r"),
                "--no-console",
            ]
        )
        == 0
    )
    capsys.readouterr()
    assert (
        main(["eval", str(tmp_path / "r"), "--placement", "split", "--episodes", "3", "--json"])
        == 0
    )
    result = json.loads(capsys.readouterr().out)
    assert result["placement"] == "split"
    parts = result["M-Equi"]["by_placement"]
    assert list(parts) == ["unreachable", "reachable"]
    # out of reach, the main arm cannot pick the block: that half is 0 whatever it learnt
    assert parts["unreachable"]["successes"] == 0
    rates = [q["declutter_rate"] for q in parts.values()]
    assert result["M-Equi"]["declutter_rate"] == sum(rates) / 2  # 2 + 1 episodes, even weights
    assert result["M-Equi"]["successes"] == parts["reachable"]["successes"]


@pytest.mark.slow
def test_targeted_pick_two_stages_end_to_end(tmp_path, capsys):
    run = tmp_path / "tp"
    assert (
        main(
            [
                "train",
                "targeted-pick",
                "--no-gate",
                "--steps",
                "4",
                "--support-steps",
                "4",
                "--seed",
                "2",
                "--run-dir",
                str(run),
                "--no-console",
            ]
        )
        == 0
    )
    assert list((run / "checkpoints").glob("support_0000004.pt"))
    capsys.readouterr()
    assert main(["eval", str(run), "--episodes", "2", "--json"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert set(result) >= {"M-Equi", "M-S-Equi"} and result["task"] == "targeted-pick"
    assert result["sigma"] == 0.7  # Table III's
    # a calibrated sigma, chosen for stage 2, is the run's and evaluation's default
    support = tmp_path / "tp-sigma"
    assert (
        main(
            [
                "train",
                "targeted-pick",
                "--no-gate",
                "--stage",
                "support",
                "--main-from",
                str(run),
                "--support-steps",
                "2",
                "--sigma",
                "0.86",
                "--run-dir",
                str(support),
                "--no-console",
                "--no-record",
            ]
        )
        == 0
    )
    assert "sigma = 0.86" in (support / "config.toml").read_text()
    with (support / "metrics.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert rows and all(row["sigma"] == "0.86" and row["stage"] == "support" for row in rows)
    capsys.readouterr()
    assert main(["eval", str(support), "--episodes", "1", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["sigma"] == 0.86
    assert main(["eval", str(support), "--episodes", "1", "--json", "--sigma", "0.6"]) == 0
    assert json.loads(capsys.readouterr().out)["sigma"] == 0.6
    # the run's cap on supporting episodes is evaluation's too (one episode: <= 3 tries + act)
    config = support / "config.toml"
    text = config.read_text()
    assert "max_support_episodes" not in text  # the task's cap (3) unless the run sets one
    config.write_text(text.replace("\nseed = ", "\nmax_support_episodes = 1\nseed = ", 1))
    assert main(["eval", str(support), "--episodes", "2", "--json", "--sigma", "0.99"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert result["max_support_episodes"] == 1
    assert 0 < result["M-S-Equi"]["support_actions_per_episode"] <= 4


@pytest.mark.slow
def test_drawer_pick_two_stages_end_to_end_with_a_recording(tmp_path, capsys):
    """The suction main policy, then the jaws' supporting policy, recorded and evaluated;
    every scene asked of the (automatic) operator, each episode."""
    from app.session.playback import summarise

    run = tmp_path / "dp"
    argv = [
        "train",
        "drawer-pick",
        "--no-gate",
        "--steps",
        "6",
        "--support-steps",
        "6",
        "--seed",
        "1",
    ]
    assert main([*argv, "--run-dir", str(run), "--no-console"]) == 0
    with (run / "metrics.csv").open() as f:
        rows = list(csv.DictReader(f))
    main_rows = [r for r in rows if r["stage"] == "main"]
    assert len(main_rows) == 6 and {r["primitive"] for r in main_rows} == {"pick"}
    support = {r["primitive"] for r in rows if r["policy"] == "support"}
    assert support <= {"pre-push", "push"} and "pre-push" in support
    assert list((run / "checkpoints").glob("support_0000006.pt"))
    assert "drawer" in capsys.readouterr().out  # the operator's prompts name the drawer
    assert summarise(run).steps >= 12 and summarise(run).by_policy["main"] >= 6
    assert main(["eval", str(run), "--episodes", "2", "--json"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert set(result) >= {"M-Equi", "M-S-Equi"} and result["task"] == "drawer-pick"
    assert result["sigma"] == 0.5  # Table III's


@pytest.mark.slow
def test_drag_pick_trains_and_evaluates_whole_bins(tmp_path, capsys):
    """The jaws' main policy, the cup's Pre-Drag -> Drag; evaluation clears bins and scores
    objects picked over objects present."""
    from app.session.playback import read_chunks

    run = tmp_path / "dg"
    argv = [
        "train",
        "drag-pick",
        "--no-gate",
        "--steps",
        "5",
        "--support-steps",
        "6",
        "--no-console",
    ]
    assert main([*argv, "--run-dir", str(run)]) == 0
    with (run / "metrics.csv").open() as f:
        rows = list(csv.DictReader(f))
    # the main policy's 6-DOF grasps: z and tilts in the metrics and the recording
    picks = [r for r in rows if r["policy"] == "main"]
    assert picks and all(0.0 < float(r["tip_z_m"]) <= 0.2 for r in picks)
    assert all(abs(float(r[k])) <= 30 for r in picks for k in ("phi_deg", "theta_deg"))
    assert len({(r["phi_deg"], r["theta_deg"]) for r in picks}) > 1
    recorded = {}
    for chunk in read_chunks(run / "session.rrd"):
        recorded[chunk.entity_path] = recorded.get(chunk.entity_path, 0) + chunk.num_rows
    assert recorded["/grasp/tip_z_m"] == recorded["/grasp/theta_deg"] == len(picks)
    support = [r for r in rows if r["policy"] == "support"]
    assert {r["primitive"] for r in support} <= {"pre-drag", "drag"} and support
    for r in (r for r in support if r["primitive"] == "pre-drag"):
        # V^M is unchanged by a pre-primitive (the camera saw nothing new): the reward is
        # Table II's bonus exactly when the cup sealed on something, else 0
        assert float(r["reward"]) == (0.05 if r["success"] == "1" else 0.0)
    capsys.readouterr()
    assert main(["eval", str(run), "--episodes", "1", "--json"]) == 0
    result = json.loads(capsys.readouterr().out)
    for method in ("M-Equi", "M-S-Equi"):
        assert result[method]["bins"] == 1 and result[method]["objects"] == 9
        assert result[method]["declutter_rate"] == result[method]["successes"] / 9
    assert main(["eval", str(run), "--episodes", "1"]) == 0
    text = capsys.readouterr().out  # the objects, not the bins, are the count
    assert "/9 objects in 1 bins =" in text.replace("\n", " ")


@pytest.mark.slow
def test_review_summarises_the_recording_and_serves_the_web_viewer(tmp_path, capsys):
    import socket
    import time
    import urllib.request

    run = tmp_path / "r"
    assert (
        main(
            [
                "train",
                "block-pick",
                "--stage",
                "main",
                "--steps",
                "3",
                "--seed",
                "1",
                "--run-dir",
                str(run),
                "--no-console",
            ]
        )
        == 0
    )
    capsys.readouterr()
    assert main(["review", str(run), "--no-open"]) == 0
    text = capsys.readouterr().out
    assert "session.rrd" in text and "│ steps" in text and " 3 " in text.split("│ steps")[1][:30]
    (run / "session.rrd").unlink()
    assert main(["review", str(run), "--no-open"]) == 1
    assert "has no session.rrd" in capsys.readouterr().err
    # a resumed run keeps what it started with: an option that says otherwise is refused
    # (a cap may only be raised)
    assert (
        main(
            [
                "train",
                "block-pick",
                "--stage",
                "main",
                "--steps",
                "2",
                "--run-dir",
                str(run),
                "--no-console",
                "--resume",
            ]
        )
        == 1
    )
    err = capsys.readouterr().err.strip()
    assert (
        err.endswith(
            "--steps 2 is below the run's cap of 3: a resumed run's cap can only be raised"
        )
        and len(err.splitlines()) == 1
    )
    assert (
        main(
            [
                "train",
                "block-pick",
                "--no-gate",
                "--stage",
                "support",
                "--run-dir",
                str(run),
                "--no-console",
                "--resume",
            ]
        )
        == 1
    )
    assert "--stage support differs from the run's main" in capsys.readouterr().err
    assert (
        main(
            [
                "train",
                "block-pick",
                "--stage",
                "main",
                "--steps",
                "3",
                "--seed",
                "1",
                "--run-dir",
                str(run),
                "--no-console",
                "--resume",
            ]
        )
        == 0
    )  # the same: fine
    assert "continuing at step 3 with 3 stored transitions" in capsys.readouterr().out
    ports = []
    for _ in range(2):  # free ports for the web viewer and its data stream
        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            ports.append(s.getsockname()[1])
    port = ports[0]
    exe = Path(sys.executable).with_name("symrl-robot")
    proc = subprocess.Popen(
        [str(exe), "review", str(run), "--web", "--port", str(port), "--grpc-port", str(ports[1])],
        stdout=subprocess.PIPE,
        stderr=subprocess.DEVNULL,
        text=True,
    )
    try:
        for _ in range(300):
            try:
                with urllib.request.urlopen(f"http://127.0.0.1:{port}/", timeout=1) as r:
                    assert r.status == 200 and b"Rerun" in r.read()
                break
            except OSError:
                time.sleep(0.1)
        else:
            raise AssertionError("the web viewer did not answer")
    finally:
        proc.terminate()
        proc.wait(20)
    import psutil  # the viewer went with it: no orphan left serving

    assert not [
        p
        for p in psutil.process_iter(["cmdline"])
        if str(port) in " ".join(p.info["cmdline"] or [])
        and "rerun" in " ".join(p.info["cmdline"] or [])
    ]


@pytest.mark.slow
def test_a_paper_sized_run_on_a_named_device_evaluates_anywhere(tmp_path, capsys):
    """--net paper is kept in config.toml and the agents' widths; the session's device goes
    to run.json; the checkpoint (CPU tensors) evaluates under --device auto; a resume may
    change the device but not the networks' size."""
    import tomllib

    run = tmp_path / "paper"
    argv = ["train", "block-pick", "--stage", "main", "--steps", "2", "--net", "paper"]
    argv += ["--device", "cpu", "--run-dir", str(run), "--no-console", "--no-record"]
    assert main(argv) == 0, capsys.readouterr().err
    assert "paper-sized networks on the CPU" in capsys.readouterr().out
    config = tomllib.loads((run / "config.toml").read_text())
    assert config["net"] == "paper" and config["agent"]["net"]["widths"][0] == 16
    assert json.loads((run / "run.json").read_text())["sessions"][-1]["device"] == "cpu"
    assert main(["eval", str(run), "--episodes", "1", "--json", "--device", "auto"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert result["device"].startswith("cuda:") if CUDA else result["device"] == "cpu"
    resumed = ["train", "block-pick", "--stage", "main", "--steps", "2", "--run-dir", str(run)]
    assert main([*resumed, "--no-console", "--resume", "--net", "small"]) == 1
    assert "--net small differs from the run's paper" in capsys.readouterr().err
    default = tmp_path / "default"
    argv = ["train", "block-pick", "--stage", "main", "--steps", "1", "--run-dir", str(default)]
    assert main([*argv, "--no-console", "--no-record"]) == 0
    expected = "paper" if CUDA else "small"  # auto: the paper's size where a GPU makes it cheap
    assert tomllib.loads((default / "config.toml").read_text())["net"] == expected


@pytest.mark.slow
def test_updates_per_transition_are_the_run_s(tmp_path, capsys):
    """From the 8th stored transition (train_start) each one owes --updates-per-step
    gradient steps: 3 transitions x 3 by step 10; a resume keeps the number."""
    from app.storage.runs import RunDir, read_checkpoint

    run = tmp_path / "u3"
    argv = ["train", "block-pick", "--stage", "main", "--steps", "10", "--run-dir", str(run)]
    assert main([*argv, "--updates-per-step", "3", "--no-console", "--no-record"]) == 0
    state = read_checkpoint(RunDir.open(run).checkpoint_files("main")[-1])
    assert state["step"] == 10 and state["agent"]["updates"] == 9
    assert RunDir.open(run).config().updates_per_step == 3
    capsys.readouterr()
    assert main([*argv, "--updates-per-step", "1", "--no-console", "--resume"]) == 1
    assert "--updates-per-step 1 differs from the run's 3" in capsys.readouterr().err


@pytest.mark.slow
def test_the_norm_aug_methods_end_to_end(tmp_path, capsys):
    """M-Norm-Aug trains a plain, augmenting main policy alone; M-S-Norm-Aug freezes that one
    (not an M-Equi main) under its supporting policy; eval names them as Table V does."""
    import tomllib

    from app.storage.runs import RunDir, read_checkpoint

    quiet = ["--no-console", "--no-record", "--seed", "2"]
    main_run, support_run, equi = tmp_path / "aug", tmp_path / "s-aug", tmp_path / "equi"
    argv = ["train", "block-pick", "--no-gate", "--method", "m-norm-aug", "--steps", "10"]
    assert main([*argv, "--run-dir", str(main_run), *quiet]) == 0, capsys.readouterr().err
    config = tomllib.loads((main_run / "config.toml").read_text())
    assert config["method"] == "m-norm-aug" and config["stages"] == ["main"]
    assert config["agent"]["augment"] is True and config["agent"]["net"]["equivariant"] is False
    assert not RunDir.open(main_run).checkpoint_files("support")
    state = read_checkpoint(RunDir.open(main_run).checkpoint_files("main")[-1])
    assert state["agent"]["updates"] == 3  # transitions 8, 9 and 10
    assert "q1.lift.weight" in state["agent"]["net"]  # an nn.Conv2d's [out, in, 3, 3]
    assert state["agent"]["net"]["q1.lift.weight"].dim() == 4
    argv = ["train", "block-pick", "--no-gate", "--stage", "support", "--support-steps", "4"]
    assert (
        main(
            [
                *argv,
                "--method",
                "m-s-norm-aug",
                "--main-from",
                str(main_run),
                "--run-dir",
                str(support_run),
                *quiet,
            ]
        )
        == 0
    ), capsys.readouterr().err
    capsys.readouterr()
    assert main(["eval", str(support_run), "--episodes", "2", "--json"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert result["method"] == "m-s-norm-aug" and {"M-Norm-Aug", "M-S-Norm-Aug"} <= set(result)
    assert "M-Equi" not in result
    # an M-Equi main cannot stand in for M-Norm-Aug's, nor the other way round
    argv = ["train", "block-pick", "--stage", "main", "--steps", "1", "--run-dir", str(equi)]
    assert main([*argv, *quiet]) == 0
    capsys.readouterr()
    argv = ["train", "block-push", "--no-gate", "--stage", "support", "--method", "m-s-norm-aug"]
    assert main([*argv, "--main-from", str(equi), "--run-dir", str(tmp_path / "x")]) == 1
    err = capsys.readouterr().err.strip()
    assert "trained an M-Equi main policy; m-s-norm-aug freezes an M-Norm-Aug one" in err
    assert len(err.splitlines()) == 1 and not (tmp_path / "x").exists()
    argv = ["train", "block-push", "--no-gate", "--stage", "support", "--main-from", str(main_run)]
    assert main([*argv, "--run-dir", str(tmp_path / "y")]) == 1
    assert "m-s-equi freezes an M-Equi one" in capsys.readouterr().err


@pytest.mark.slow
def test_the_gate_ends_train_in_one_line_on_a_main_that_has_not_learnt(tmp_path):
    """Five picks teach nothing: stage 2 does not start, the command says what was measured
    and what to do, and the run keeps its main policy to continue from."""
    run_dir = tmp_path / "run"
    argv = ["train", "block-pick", "--steps", "5", "--support-steps", "4", "--no-console"]
    refused = run_cli(*argv, "--exit-when-done", "--no-record", "--run-dir", str(run_dir))
    assert refused.returncode == 1
    lines = refused.stderr.strip().splitlines()
    assert len(lines) == 1 and "greedy picks, fewer than the 100 to judge on" in lines[0]
    assert "has not learnt" in lines[0] and f"--run-dir {run_dir} --resume --steps N" in lines[0]
    assert "Traceback" not in refused.stderr
    assert list((run_dir / "checkpoints").glob("main_0000005.pt"))
    assert not list((run_dir / "checkpoints").glob("support_*.pt"))
    ended = json.loads((run_dir / "run.json").read_text())["stages"]["main"]
    assert ended["step"] == 5 and not ended["learnt"] and "cap of 5" in ended["ended"]
    # the cap can be raised on resume; a lower one is refused
    lower = run_cli("train", "block-pick", "--resume", "--run-dir", str(run_dir), "--steps", "3")
    assert lower.returncode == 1 and "can only be raised" in lower.stderr
    # a --main-from stage 2 on it is refused the same way, before anything moves
    push = run_cli(
        "train",
        "block-pick",
        "--stage",
        "support",
        "--main-from",
        str(run_dir),
        "--no-console",
        "--exit-when-done",
        "--run-dir",
        str(tmp_path / "push"),
    )
    assert push.returncode == 1 and "has not learnt" in push.stderr
    assert not (tmp_path / "push").exists()
