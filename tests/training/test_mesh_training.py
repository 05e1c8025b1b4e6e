"""Training and evaluation on procedural shapes and imported meshes in one compiled program (issue 23, item 1):
primitive and mesh slots in one layout, a mesh without a grasp left out of training with a warning that says so,
and evaluation on a mesh folder (every mesh counted, also one without grasps)."""

import json
import logging

import numpy as np
import trimesh

from gatac_jax import evaluate, train
from gatac_jax.objects import library

from tests.training.test_training import TINY, rows

SCALE = 0.001


def _meshes(folder):
    """A 50 x 50 x 80 mm box and the wedge of tests/objects/test_mesh_sets.py, which has no grasp."""
    folder.mkdir()
    trimesh.creation.box(extents=[50, 50, 80]).export(str(folder / "a_box.obj"))
    wedge = np.array([[0, 0, 0], [60, 0, 0], [0, 40, 0], [0, 0, 70], [60, 0, 70], [0, 40, 70]], float)
    trimesh.convex.convex_hull(wedge).export(str(folder / "b_wedge.obj"))
    return folder


def test_train_and_evaluate_on_shapes_and_meshes_in_one_program(tmp_path, monkeypatch, caplog):
    monkeypatch.setenv("GATAC_JAX_CACHE", str(tmp_path / "cache"))  # the object caches; XLA's stays shared:
    monkeypatch.setattr(train, "enable_compilation_cache", lambda: None)
    monkeypatch.setattr(evaluate, "enable_compilation_cache", lambda: None)
    meshes = _meshes(tmp_path / "meshes")
    objects = f"train,{meshes}"
    lib = library.load(objects, SCALE, count=3)  # can_0001 has no grasp either
    assert lib.names[-1] == "a_box" and lib.without_grasps[-1] == "b_wedge"
    assert len(lib.names) + len(lib.without_grasps) == 5

    run = tmp_path / "run"
    argv = [a for a in TINY]
    argv[argv.index("--object-count") + 1] = "3"
    argv[argv.index("--objects") + 1] = objects
    with caplog.at_level(logging.WARNING):
        assert train.main(argv + ["--scale", str(SCALE), "--eval-objects", str(meshes), "--updates", "4",
                                  "--out", str(run)]) == 0
    left_out = lib.without_grasps
    assert (f"training leaves out {len(left_out)} of the 5 objects of {objects}: they have no collision-free grasp "
            f"({', '.join(left_out)})" in caplog.text)
    table = rows(run)
    assert len(table) == 2 and all(float(r["transitions"]) > 0 for r in table)
    assert table[-1]["eval/success"] != ""  # evaluated at the end, on the mesh folder

    out = tmp_path / "eval.json"
    assert evaluate.main(["--checkpoint", str(run), "--objects", str(meshes), "--scale", str(SCALE),
                          "--episodes", "2", "--seeds", "1", "--json", str(out)]) == 0
    result = json.loads(out.read_text())
    assert sorted(result["objects"]) == ["a_box", "b_wedge"]  # a policy needs no grasps: every mesh is evaluated
    assert all(row["episodes"] == 2 for row in result["objects"].values())
