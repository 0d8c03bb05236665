"""`--object-dir`: meshes in GraspNet-1Billion's layout (`<id>/convex.obj`), written by the
test itself (GraspNet's cannot be fetched or bundled), scaled by one rule for all."""

import numpy as np
import pybullet as pb
import pytest

from app.domains.backends import backend_options
from robot.types import RobotError
from sim_backend.cell import SimCell, SimConfig
from sim_backend.object_sets import MAX_EXTENT_M, ObjectSetError, graspnet_objects


def write_box(path, sides_m):
    """A closed box mesh with the given side lengths, centred off the origin (as GraspNet's
    meshes are in their own frames)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    sx, sy, sz = sides_m
    corners = [
        (x * sx + 0.3, y * sy - 0.1, z * sz + 0.05) for x in (0, 1) for y in (0, 1) for z in (0, 1)
    ]
    faces = [(1, 2, 4, 3), (5, 7, 8, 6), (1, 5, 6, 2), (3, 4, 8, 7), (1, 3, 7, 5), (2, 6, 8, 4)]
    lines = [f"v {x} {y} {z}" for x, y, z in corners]
    lines += [f"f {a} {b} {c}\nf {a} {c} {d}" for a, b, c, d in faces]
    path.write_text("\n".join(lines) + "\n")


@pytest.fixture
def object_dir(tmp_path):
    sizes = {
        "000": (0.05, 0.04, 0.03),
        "001": (0.2, 0.05, 0.05),
        "002": (0.06, 0.06, 0.02),
        "003": (0.04, 0.04, 0.04),
    }
    for name, sides in sizes.items():
        write_box(tmp_path / "models" / name / "convex.obj", sides)
    (tmp_path / "models" / "004").mkdir()  # no convex.obj: not an object
    return tmp_path / "models"


def test_the_layout_splits_by_id_and_one_rule_scales_every_object(object_dir):
    sets = graspnet_objects(object_dir)
    assert [m.name for m in sets["train"]] == ["000", "002"]
    assert [m.name for m in sets["test"]] == ["001", "003"]
    scales = {m.name: m.scale for m in sets["train"] + sets["test"]}
    assert scales["000"] == scales["002"] == scales["003"] == 1.0  # metres, kept
    assert scales["001"] == pytest.approx(MAX_EXTENT_M / 0.2)  # 20 cm: shrunk to 8 cm


def test_targeted_pick_scenes_are_built_from_the_directory(workspace, object_dir):
    for objects, largest in (("train", 0.06), ("test", MAX_EXTENT_M)):
        cell = SimCell(
            workspace,
            SimConfig(seed=1, scene="target-clutter", objects=objects, object_dir=str(object_dir)),
        )
        try:
            extents = []
            for body in cell.objects[1:]:  # the distractors; the target block comes first
                _, vertices = pb.getMeshData(body, -1, physicsClientId=cell.client)
                v = np.array(vertices)  # the collision hull, in the body's frame
                extents.append(float((v.max(0) - v.min(0)).max()))
            assert max(extents) == pytest.approx(largest, abs=1e-4)
            assert (cell.heightmap() > 0.015).sum() > 200  # they stand in the bin
        finally:
            cell.close()


def test_a_directory_without_meshes_or_with_a_broken_one_is_one_clear_error(tmp_path, object_dir):
    with pytest.raises(ObjectSetError, match="at least 2 objects in GraspNet's layout"):
        graspnet_objects(tmp_path / "models" / "004")
    with pytest.raises(ObjectSetError, match="not a directory"):
        graspnet_objects(tmp_path / "nowhere")
    (object_dir / "002" / "convex.obj").write_text("v 1 2\nv nan 0 0\n")
    with pytest.raises(ObjectSetError, match="002/convex.obj"):
        graspnet_objects(object_dir)


def test_the_option_belongs_to_the_sim_and_to_scenes_with_meshes(workspace, object_dir):
    assert backend_options("sim", None, object_dir=object_dir) == {
        "object_dir": str(object_dir.resolve())
    }
    with pytest.raises(RobotError, match="--object-dir is for the sim"):
        backend_options("ur5e", None, object_dir=object_dir)
    with pytest.raises(RobotError, match="'drawer' scene uses no mesh objects"):
        SimCell(workspace, SimConfig(scene="drawer", object_dir=str(object_dir)))


def test_the_default_set_is_unchanged(workspace):
    """Without --object-dir the scenes are pybullet's random_urdfs as before (same seed,
    same scene)."""
    a = SimCell(workspace, SimConfig(seed=4, scene="target-clutter"))
    b = SimCell(workspace, SimConfig(seed=4, scene="target-clutter"))
    try:
        assert np.array_equal(a.heightmap(), b.heightmap())
    finally:
        a.close()
        b.close()


@pytest.mark.slow
def test_train_and_eval_targeted_pick_on_the_directory_s_objects(tmp_path, object_dir, capsys):
    import json

    from app.cli import main

    run = tmp_path / "tp"
    argv = [
        "train",
        "targeted-pick",
        "--no-gate",
        "--steps",
        "2",
        "--support-steps",
        "2",
        "--no-console",
    ]
    argv += ["--no-record", "--object-dir", str(object_dir), "--run-dir", str(run)]
    assert main(argv) == 0
    assert f'object_dir = "{object_dir.resolve()}"' in (run / "config.toml").read_text()
    capsys.readouterr()
    assert main(["eval", str(run), "--episodes", "1", "--json"]) == 0  # the held-out half
    assert json.loads(capsys.readouterr().out)["task"] == "targeted-pick"
    other = tmp_path / "other"
    other.mkdir()
    resumed = ["train", "targeted-pick", "--resume", "--run-dir", str(run), "--no-console"]
    assert main([*resumed, "--object-dir", str(other)]) == 1
    err = capsys.readouterr().err
    assert "--object-dir" in err and "differs from the run's" in err and len(err.splitlines()) == 1
