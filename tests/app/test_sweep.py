"""Sweeps: the expansion into runs, a 2 tasks x 2 methods x 2 seeds sweep of a few steps on a
local Ray (its order, its idempotence, a killed run redone), the report built from it, and
the robot-time estimate."""

import contextlib
import csv
import json
import math
import sys
from pathlib import Path

import pytest

from app.cli import main
from app.domains.robot_time import MotionModel
from app.experiments.manifest import Manifest, SweepError, expand, read_manifest

TINY = """
tasks = ["block-pick", "block-push"]
methods = ["m-equi", "m-s-equi"]
seeds = [0, 1]
main_steps = 10
support_steps = 4
main_eval_every = 5
support_eval_every = 2
eval_episodes = 2
"""


def test_expansion_gives_a_main_per_task_and_seed_and_puts_it_first():
    # Block-Pick's main sees the pixels' positions and Block-Push's does not: one each
    runs = expand(
        Manifest(tasks=("block-pick", "block-push"), methods=("m-s-equi", "m-s-norm-aug"))
    )
    assert len({r.id for r in runs}) == len(runs) == 3 * (4 + 4)
    mains = [r for r in runs if r.kind == "main"]
    assert {r.id for r in mains} == {
        f"mains/{t}/{m}-1500/s{s}"
        for t in ("block-pick", "block-push")
        for m in ("m-equi", "m-norm-aug")
        for s in range(3)
    }
    assert runs[: len(mains)] == mains  # every main before every run that needs one
    by_id = {r.id: r for r in runs}
    push = by_id["runs/block-push/m-s-norm-aug/s2"]
    assert push.needs == "mains/block-push/m-norm-aug-1500/s2" and push.kind == "support"
    alone = expand(Manifest(tasks=("block-push",), methods=("m-equi",)))
    assert [r.kind for r in alone] == ["main"] * 3 + ["alone"] * 3
    assert alone[0].task == "block-push"
    # stable: the same manifest gives the same ids, in the same order
    assert [r.id for r in runs] == [
        r.id
        for r in expand(
            Manifest(tasks=("block-pick", "block-push"), methods=("m-s-equi", "m-s-norm-aug"))
        )
    ]
    targeted = expand(Manifest(tasks=("targeted-pick",), methods=("m-equi",), seeds=(0,)))
    assert targeted[0].id == "mains/targeted-pick/m-equi-5000/s0"


@pytest.mark.parametrize(
    "text,needle",
    [
        (
            'tasks = ["block-pick"]\nmethods = ["m-equi"]\nseeds = [0]\nsupport_step = 3',
            "support_step",
        ),
        ('tasks = ["block-stack"]\nmethods = ["m-equi"]', "unknown task 'block-stack'"),
        ('tasks = ["block-pick"]\nmethods = ["vpg"]', "unknown method 'vpg'"),
        ('tasks = ["block-pick"]\nmethods = ["m-equi"]\neval_episodes = "5"', "eval_episodes"),
        ('tasks = "block-pick"', "tasks"),
    ],
)
def test_a_bad_manifest_is_one_line(tmp_path, capsys, text, needle):
    path = tmp_path / "m.toml"
    path.write_text(text)
    with pytest.raises(SweepError, match="is malformed"):
        read_manifest(path)
    assert main(["sweep", str(path), "--results", str(tmp_path / "s"), "--dry-run"]) == 1
    err = capsys.readouterr().err.strip()
    assert needle in err and len(err.splitlines()) == 1


def test_sweep_without_tasks_or_without_ray_is_one_line(tmp_path, capsys, monkeypatch):
    assert main(["sweep", "--results", str(tmp_path), "--methods", "m-equi"]) == 1
    assert "a sweep needs --tasks and --methods" in capsys.readouterr().err
    monkeypatch.setitem(sys.modules, "ray", None)  # as if Ray were not installed
    argv = ["sweep", "--results", str(tmp_path), "--tasks", "block-pick", "--methods", "m-equi"]
    assert main(argv) == 1
    err = capsys.readouterr().err.strip()
    assert "pip install -e '.[sweep]'" in err and len(err.splitlines()) == 1
    assert main(["report", str(tmp_path / "none")]) == 1
    assert "is not a sweep directory" in capsys.readouterr().err
    assert main(["report", str(tmp_path)]) == 1
    assert "has no finished sweep runs" in capsys.readouterr().err


@pytest.fixture
def local_ray():
    ray = pytest.importorskip("ray")
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False, configure_logging=False)
    yield ray
    ray.shutdown()


def _done(root):
    return {
        str(p.parent.relative_to(root)): json.loads(p.read_text()) for p in root.rglob("done.json")
    }


@pytest.mark.slow
def test_a_small_sweep_on_local_ray_is_ordered_idempotent_and_reported(tmp_path, capsys, local_ray):
    manifest, root = tmp_path / "m.toml", tmp_path / "sweep"
    manifest.write_text(TINY)
    assert main(["sweep", str(manifest), "--results", str(root)]) == 0
    capsys.readouterr()
    done = _done(root)
    assert len(done) == 4 + 2 * 2 * 2  # a main per task and seed, eight runs
    for run_id, d in done.items():  # a run started only after its main had finished
        needs = d["run"]["needs"]
        if needs is not None:
            assert d["started"] >= done[needs]["finished"], run_id
    for s in (0, 1):  # ordinary run directories
        support = root / f"runs/block-push/m-s-equi/s{s}"
        assert (support / "config.toml").is_file() and list(support.glob("checkpoints/support_*"))
        with (support / "curve.csv").open() as f:
            steps = [int(row["support_step"]) for row in csv.DictReader(f)]
        # step 0, then after whole episodes (an episode may take several supporting steps)
        assert steps[0] == 0 and steps[-1] >= 4 and steps == sorted(set(steps))
    # a rerun runs nothing
    before = {k: d["finished"] for k, d in done.items()}
    assert main(["sweep", str(manifest), "--results", str(root)]) == 0
    assert "(12 already done)" in capsys.readouterr().out
    assert {k: d["finished"] for k, d in _done(root).items()} == before
    # a run killed before its marker is redone from scratch, and only it
    killed = root / "runs/block-pick/m-s-equi/s1"
    (killed / "done.json").unlink()
    (killed / "metrics.csv").write_text("half a file")
    assert main(["sweep", str(manifest), "--results", str(root)]) == 0
    out = capsys.readouterr().out
    assert "(11 already done)" in out and "done runs/block-pick/m-s-equi/s1" in out
    after = {k: d["finished"] for k, d in _done(root).items()}
    assert [k for k in after if after[k] != before[k]] == ["runs/block-pick/m-s-equi/s1"]
    assert (killed / "metrics.csv").read_text().startswith("stage,step")
    # the report: a row per task and method, the figures drawn
    assert main(["report", str(root), "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    rows = {(r["task"], r["method"]): r for r in summary["final"]}
    assert set(rows) == {
        (t, m) for t in ("block-pick", "block-push") for m in ("M-Equi", "M-S-Equi")
    }
    assert rows[("block-push", "M-S-Equi")]["seeds"] == 2
    assert rows[("block-push", "M-S-Equi")]["support_step"] == 4
    assert all(0 <= r["ci95_lo"] <= r["declutter_mean"] <= r["ci95_hi"] <= 1 for r in rows.values())
    assert all(s > 0 for s in summary["robot_seconds_per_support_step"].values())
    import matplotlib.image

    image = matplotlib.image.imread(root / "report" / "fig5.png")[..., :3]
    coloured = (image.max(-1) - image.min(-1)) > 0.2  # the curves' colours, not grey axes
    assert coloured.sum() > 200
    assert (root / "report" / "main.png").is_file()
    assert "| block-push | M-S-Equi | 2 |" in (root / "report" / "final.md").read_text()


def test_the_robot_time_of_moves_and_primitives():
    m = MotionModel()
    assert m.line_s(0.5) == pytest.approx(0.5 / 0.25 + 0.25 / 1.2)  # cruising
    assert m.line_s(0.01) == pytest.approx(2 * math.sqrt(0.01 / 1.2))  # a triangle
    home = m.trapezoid_s(1.2, 1.05, 1.4)
    assert m.primitive_s("pick") == pytest.approx(0.6 + 2 * home + 2 * m.line_s(0.1) + 1.0)
    assert m.primitive_s("push", 0.1) > m.primitive_s("push", 0.0)
    assert m.primitive_s("pre-push") == pytest.approx(0.6 + home + 0.1 / 0.02)


def test_the_cell_file_s_speeds_set_the_robot_time():

    example = Path(__file__).resolve().parents[2] / "cell.example.toml"  # read, never dialled
    slow = MotionModel.from_cell_file(example)
    assert slow.speed_mps <= MotionModel().speed_mps
    assert slow.primitive_s("pick") > MotionModel().primitive_s("pick")


def test_a_curve_point_leaves_the_training_rng_where_it_was():
    from app.domains.backends import make_cell
    from app.domains.tasks import agent_config, get_task
    from app.experiments.curves import main_point
    from app.training.declutter import evaluate_main
    from learning.agent import ASRAgent
    from robot.workspace import Workspace

    task = get_task("block-pick")
    agent = ASRAgent(agent_config(task.main), seed=0)
    before = agent.rng.bit_generator.state
    main_point(agent, task, 0, 2)
    assert agent.rng.bit_generator.state == before
    cell = make_cell("sim", Workspace(), task, 0)
    evaluate_main(agent, cell, task, 2)  # without the care, greedy acting moves it
    cell.close()
    assert agent.rng.bit_generator.state != before


def test_the_shipped_manifests_read_and_expand():

    shipped = sorted((Path(__file__).resolve().parents[2] / "sweeps").glob("*.toml"))
    assert shipped
    for path in shipped:
        runs = expand(read_manifest(path))
        assert runs and len({r.id for r in runs}) == len(runs), path.name
    folder = shipped[0].parent
    fig5 = {r.id for r in expand(read_manifest(folder / "fig5.toml"))}
    masks = {r.id for r in expand(read_manifest(folder / "paper-masks.toml"))}
    assert {i for i in masks if i.startswith("mains/")} <= fig5  # the same mains


def test_a_method_keeps_its_colour_across_the_report_s_panels(tmp_path):
    """Block-Pick's panel lacks M-Equi here, so colouring by a panel's own order would give
    M-S-Equi a different colour in each panel (the bug of the first reports)."""
    import matplotlib.colors

    from app.experiments.report import Finished, fig5_figure, method_colours

    def run(task, method, kind, masks="engineered"):
        curve = [{"support_step": s, "declutter_rate": 0.1 * s} for s in (0, 4)]
        done = {"run": {"task": task, "method": method, "kind": kind, "action_masks": masks}}
        path = tmp_path / task / method / masks
        path.mkdir(parents=True)
        (path / "metrics.csv").write_text("primitive,row,col\n")  # no robot time drawn
        return Finished(path, done, curve if kind == "support" else curve[-1:])

    runs = [
        run("block-pick", "m-s-equi", "support"),
        run("block-pick", "vpg-equi", "parallel"),
        run("block-push", "m-equi", "alone"),
        run("block-push", "m-s-equi", "support"),
        run("block-push", "m-s-equi", "support", "paper"),
        run("block-push", "vpg-equi", "parallel"),
    ]
    colour = method_colours(runs)
    assert len(set(colour.values())) == len(colour) == 4
    fig = fig5_figure(runs, MotionModel())
    seen: dict[str, set] = {}
    for ax in fig.axes:
        drawn = [(line.get_label(), line) for line in ax.get_lines()]
        drawn += [(c.get_label(), c.lines[0]) for c in ax.containers]  # VPG's error bars
        for name, line in drawn:
            name = name.removesuffix(" (final, 2x samples)")
            if name in colour:
                seen.setdefault(name, set()).add(matplotlib.colors.to_hex(line.get_color()))
    assert seen["M-S-Equi"] == {matplotlib.colors.to_hex(colour["M-S-Equi"])}
    assert seen["VPG-Equi"] == {matplotlib.colors.to_hex(colour["VPG-Equi"])}
    assert len(seen) == 4


@pytest.fixture
def two_node_cluster():
    """A Ray head and a worker node of one CPU each, started as a user starts a cluster
    (`ray start`) but on loopback; each in its own process group, stopped by its group so
    that another Ray on the machine (a sweep running) is left alone."""
    import os
    import shutil
    import signal
    import socket
    import subprocess
    import time

    pytest.importorskip("ray")
    ray_cli = shutil.which("ray", path=os.path.dirname(sys.executable))
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    address = f"127.0.0.1:{port}"
    common = ["--node-ip-address=127.0.0.1", "--num-cpus=1", "--disable-usage-stats", "--block"]
    nodes = []

    def start(*args):
        nodes.append(
            subprocess.Popen(
                [ray_cli, "start", *args, *common],
                start_new_session=True,
                stdout=subprocess.DEVNULL,
                stderr=subprocess.DEVNULL,
            )
        )

    def wait_for(count):
        for _ in range(120):
            status = subprocess.run(
                [ray_cli, "status", f"--address={address}"], capture_output=True, text=True
            )
            if status.returncode == 0 and status.stdout.count(" node_") >= count:
                return
            time.sleep(0.5)
        raise RuntimeError(f"the test cluster did not come up with {count} node(s)")

    # `ray start` writes its address where a plain ray.init() looks first (Ray's private
    # helper names the file): put back what was there, or a later sweep would try to join
    # this cluster once it is gone
    from ray._common.utils import get_ray_address_file

    address_file = Path(get_ray_address_file(None))
    before = address_file.read_bytes() if address_file.exists() else None
    try:
        start("--head", f"--port={port}", "--include-dashboard=false")
        wait_for(1)
        start(f"--address={address}")
        wait_for(2)
        yield address
    finally:
        for node in nodes:
            os.killpg(node.pid, signal.SIGTERM)
        time.sleep(5)
        for node in nodes:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(node.pid, signal.SIGKILL)
            node.wait()
        if before is None:
            address_file.unlink(missing_ok=True)
        else:
            address_file.write_bytes(before)


@pytest.mark.slow
def test_the_same_manifest_runs_unchanged_on_a_two_node_ray_cluster(
    tmp_path, capsys, two_node_cluster
):
    """`sweep --address`: the results directory shared by both nodes; the two seeds' mains,
    which need nothing, run at once, one on each node (one CPU each)."""
    import ray

    manifest, root = tmp_path / "m.toml", tmp_path / "sweep"
    manifest.write_text(TINY.replace('"block-pick", "block-push"', '"block-push"'))
    argv = ["sweep", str(manifest), "--results", str(root), "--methods", "m-equi"]
    argv += ["--address", two_node_cluster]
    try:
        assert main(argv) == 0, capsys.readouterr().err
        done = _done(root)
        assert len(done) == 4  # two mains, then M-Equi alone on each
        mains = [d for d in done.values() if d["run"]["kind"] == "main"]
        assert len({d["node"] for d in mains}) == 2
        ray.shutdown()
        assert main(argv) == 0  # done: nothing rerun
        assert "(4 already done)" in capsys.readouterr().out
    finally:
        ray.shutdown()


PRODUCT = """
product = true
tasks = ["block-pick"]
methods = ["m-equi", "m-s-equi"]
seeds = [5]
main_steps = 12
support_steps = 6
eval_episodes = 2
gate = false
records = "{records}"
"""


@pytest.mark.slow
def test_a_product_sweep_runs_the_commands_keeps_records_and_continues_from_them(
    tmp_path, capsys, local_ray
):
    """The reliability run's form: train, eval and run through the CLI, one compact record
    per seed; a later session with only the records (a fresh clone) runs nothing again."""
    records, root = tmp_path / "records", tmp_path / "sweep"
    manifest = tmp_path / "m.toml"
    manifest.write_text(PRODUCT.format(records=records))
    assert main(["sweep", str(manifest), "--results", str(root)]) == 0
    assert "done runs/block-pick/product/s5" in capsys.readouterr().out
    seed = root / "runs/block-pick/product/s5"
    assert (seed / "train/run.json").is_file() and (seed / "production/production.json").is_file()
    (record,) = [json.loads(p.read_text()) for p in records.glob("*.json")]
    assert record["task"] == "block-pick" and record["seed"] == 5
    assert set(record["eval"]) == {"M-Equi", "M-S-Equi"}
    assert record["stages"]["main"]["step"] == 12  # the cap: 12 picks cannot show learning
    assert record["stages"]["support"]["step"] >= 6 and record["robot_hours"] > 0
    assert set(record["wall_s"]) == {"train_s", "eval_s", "run_s"}  # the three commands ran
    # the records alone (the sweep directory gone): nothing trains again, the report follows
    import shutil

    shutil.rmtree(root)
    assert main(["sweep", str(manifest), "--results", str(root), "--dry-run"]) == 0
    assert "(1 already done)" in capsys.readouterr().out
    assert main(["sweep", str(manifest), "--results", str(root)]) == 0
    capsys.readouterr()
    assert not (root / "runs/block-pick/product/s5/train").exists()
    assert main(["report", str(root), "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    (row,) = summary["final"]
    assert row["stage1_picks"] == 12 and row["m_s_equi"] == record["eval"]["M-S-Equi"]["rate"]
    text = (root / "report" / "final.md").read_text()
    assert "| block-pick | 5 |" in text and "## Each task" in text


@pytest.mark.slow
def test_the_gate_s_refusal_is_a_seed_s_record(tmp_path):
    """A main that has not learnt ends the seed's train in the gate's line, kept as its record."""
    from app.experiments.reliability import Budgets, one_seed

    record = one_seed("block-pick", 6, tmp_path / "s6", Budgets(steps=8, episodes=2))
    assert "has not learnt" in record["refused"] and "--resume --steps" in record["refused"]
    assert record["stages"]["main"]["step"] == 8 and not record["stages"]["main"]["learnt"]
    assert not (tmp_path / "s6/production").exists()


def test_a_product_sweep_takes_only_the_methods_it_evaluates(tmp_path):
    bad = tmp_path / "m.toml"
    bad.write_text(PRODUCT.format(records=tmp_path).replace('"m-equi", ', ""))
    with pytest.raises(SweepError, match="methods"):
        read_manifest(bad)


class _NoChance:
    """A small rule's tracker that takes no random picks as chance (the scripted picks
    alternate whether explored or not), so that stage 1's verdict rests on its window."""

    @staticmethod
    def make(*what):
        from app.training.evidence import Rule, Tracker

        class Tracker_(Tracker):
            def add_chance(self, success):
                pass

        rule = Rule(window=4, every=2, patience=2, min_auc=0.0, min_each=1, min_separation=0.0)
        return Tracker_(rule, *what)


@pytest.mark.slow
def test_an_evidence_sweep_ends_stages_on_evidence_and_judges_what_eval_loads(
    tmp_path, monkeypatch
):
    """`evidence = true`: stage 1 ends on its plateau before its cap, stage 2's last point
    judges its best checkpoint, and VPG-Equi gets twice what M-S-Equi used; each run's
    compact record is written as it finishes."""
    import itertools

    import app.training.supervisor as supervisor
    from app.experiments.sweep import execute

    outcomes = itertools.cycle([True, False])
    monkeypatch.setattr(supervisor, "pick_succeeded", lambda *a: next(outcomes))
    monkeypatch.setattr(supervisor, "main_tracker", _NoChance.make)
    monkeypatch.setattr(supervisor, "support_tracker", lambda: _NoChance.make("supported episodes"))
    records, root = tmp_path / "records", tmp_path / "sweep"
    manifest = Manifest(
        tasks=("block-push",),
        methods=("m-equi", "m-s-equi", "vpg-equi"),
        seeds=(3,),
        main_steps=40,
        support_steps=40,
        main_eval_every=10,
        support_eval_every=20,
        eval_episodes=2,
        evidence=True,
        records=str(records),
    )
    runs = expand(manifest)
    assert [r.kind for r in runs] == ["main", "alone", "support", "parallel"]
    vpg = runs[-1]
    assert vpg.needs == "runs/block-push/m-s-equi/s3"  # its budget is what that one used
    from app.training.parallel import ParallelTrainer

    # VPG-Equi's training is test_vpg.py's; here only the budget it is given
    monkeypatch.setattr(ParallelTrainer, "train", lambda self, on_step=None: None)
    done = {r.id: execute(r, manifest, str(root)) for r in runs}
    main_run = done["mains/block-push/m-equi-40/s3"]
    assert main_run["stage"]["ended"] and main_run["final"]["main_step"] < 40
    assert main_run["stage"]["step"] == main_run["final"]["main_step"]
    support = done["runs/block-push/m-s-equi/s3"]
    from app.storage.runs import RunDir

    best, _ = RunDir.open(root / "runs/block-push/m-s-equi/s3").load_best("support")
    assert best is not None and support["final"]["checkpoint_step"] == best["step"]
    assert support["stage"]["step"] == support["final"]["support_step"]
    assert support["robot_s_per_support_step"] > 0
    used = [main_run["final"]["main_step"], support["final"]["support_step"]]
    assert done[vpg.id]["budget_of"] == {vpg.needs: used}
    config = RunDir.open(root / vpg.path).config()
    assert [config.steps, config.support_steps] == used  # ParallelTrainer doubles their sum
    kept = sorted(p.name for p in records.glob("*.json"))
    assert len(kept) == 4 and "mains-block-push-m-equi-40-s3.json" in kept


RECORDED = """
tasks = ["block-push"]
methods = ["m-equi", "m-s-equi"]
seeds = [0]
main_steps = 6
support_steps = 4
main_eval_every = 3
support_eval_every = 2
eval_episodes = 2
evidence = true
records = "{records}"
"""


@pytest.mark.slow
def test_a_curve_sweep_continues_from_its_records_and_trains_a_main_again_only_if_needed(
    tmp_path, capsys, local_ray
):
    """A later session holds only the committed records: what they cover is not run again
    (the report draws from them), and a main whose weights a run still to do needs is
    trained again, its record replaced."""
    import shutil

    records, root = tmp_path / "records", tmp_path / "sweep"
    manifest = tmp_path / "m.toml"
    manifest.write_text(RECORDED.format(records=records))
    assert main(["sweep", str(manifest), "--results", str(root)]) == 0
    capsys.readouterr()
    first = {p.name: json.loads(p.read_text()) for p in records.glob("*.json")}
    assert len(first) == 3 and all(r["curve"] and "final" in r for r in first.values())
    shutil.rmtree(root)  # a fresh clone: the records alone
    assert main(["sweep", str(manifest), "--results", str(root)]) == 0
    assert "(3 already done)" in capsys.readouterr().out
    assert {k: d["finished"] for k, d in _done(root).items()} == {
        r["run"]["id"]: r["finished"] for r in first.values()
    }
    assert not (root / "mains/block-push/m-equi-6/s0/checkpoints").exists()  # nothing trained
    assert main(["report", str(root), "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert {r["method"] for r in summary["final"]} == {"M-Equi", "M-S-Equi"}
    assert summary["robot_seconds_per_support_step"]["block-push"] > 0  # from the record
    assert main(["report", str(records), "--out", str(tmp_path / "r"), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["final"] == summary["final"]  # the records alone
    damaged = records / "runs-block-push-m-equi-s0.json"
    kept = damaged.read_text()
    damaged.write_text(kept[: len(kept) // 2])  # a write cut short
    assert main(["report", str(records)]) == 1
    assert "runs-block-push-m-equi-s0.json is not a readable record" in capsys.readouterr().err
    damaged.write_text(kept)
    # the supporting run's record lost: it runs again, on its main trained again
    shutil.rmtree(root)
    (records / "runs-block-push-m-s-equi-s0.json").unlink()
    assert main(["sweep", str(manifest), "--results", str(root)]) == 0
    out = capsys.readouterr().out
    assert "done mains/block-push/m-equi-6/s0" in out and "done runs/block-push/m-s-equi/s0" in out
    assert "done runs/block-push/m-equi/s0" not in out
    again = json.loads((records / "mains-block-push-m-equi-6-s0.json").read_text())
    assert again["finished"] > first["mains-block-push-m-equi-6-s0.json"]["finished"]
    assert (records / "runs-block-push-m-s-equi-s0.json").is_file()
