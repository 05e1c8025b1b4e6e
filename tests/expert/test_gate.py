"""The expert gate's counting rule (issue 23, item 5): an object without a collision-free grasp counts as a
failure over its round-robin share of the episodes, not as a drop from the set."""

import json

import numpy as np
import trimesh

from gatac_jax.env import rollout
from gatac_jax.expert import __main__ as gate


def test_each_object_s_share_is_what_round_robin_gives_it():
    def run_batch(keys, ids):
        return {"success": np.zeros(len(ids)), "steps": np.zeros(len(ids), int)}

    for episodes, objects, batch in ((8, 3, 3), (5, 7, 4), (30, 5, 64), (1000, 500, 64)):
        out = rollout.round_robin(run_batch, objects, episodes, batch, seed=0)
        np.testing.assert_array_equal(out["episodes"], gate.share_episodes(episodes, objects))


def test_objects_without_grasps_are_failures_in_overall():
    out = {"success": np.array([1.0, 0.5]), "episodes": np.array([3, 3]), "overall": 0.75,
           "steps": np.arange(6)}
    result = gate.gate_result(["a", "b"], np.array([64, 10]), out, ["w"], episodes=9)
    assert result["objects"]["w"] == {"success": 0.0, "episodes": 3, "grasps": 0}
    assert result["objects"]["b"] == {"success": 0.5, "episodes": 3, "grasps": 10}
    assert result["overall"] == 4.5 / 9 and result["overall_with_grasps"] == 0.75
    assert result["without_grasps"] == ["w"]


def test_the_gate_on_a_mesh_folder_counts_every_mesh(tmp_path, monkeypatch, capsys):
    """The gate CLI on three meshes, one without a grasp (the wedge of tests/objects/test_mesh_sets.py) and one
    that cannot be imported (5 mm across), with the episodes replaced by a stand-in that lifts every object it is
    given: the two others' episodes must come out as failures in `overall`."""
    monkeypatch.setenv("GATAC_JAX_CACHE", str(tmp_path / "cache"))
    monkeypatch.setattr(gate, "enable_compilation_cache", lambda: None)  # the shared XLA cache stays put
    run = {}

    def every_episode_lifts(run_batch, num_objects, episodes, batch_size, seed, on_batch=None):
        run.update(objects=num_objects, episodes=episodes)
        counts = gate.share_episodes(episodes, num_objects)
        return {"success": np.ones(num_objects), "episodes": counts, "overall": 1.0,
                "steps": np.full(episodes, 7)}

    monkeypatch.setattr(rollout, "round_robin", every_episode_lifts)
    folder = tmp_path / "meshes"
    folder.mkdir()
    trimesh.creation.box(extents=[50, 50, 80]).export(str(folder / "a_box.obj"))
    wedge = np.array([[0, 0, 0], [60, 0, 0], [0, 40, 0], [0, 0, 70], [60, 0, 70], [0, 40, 70]], float)
    trimesh.convex.convex_hull(wedge).export(str(folder / "b_wedge.obj"))
    trimesh.creation.box(extents=[5, 5, 5]).export(str(folder / "c_tiny.obj"))
    out = tmp_path / "gate.json"
    assert gate.main(["--objects", str(folder), "--scale", "0.001", "--camera", "none", "--episodes", "8",
                      "--json", str(out)]) == 0
    assert run == {"objects": 1, "episodes": 3}  # the box's share of 8 over 3 objects; the others are not run
    result = json.loads(out.read_text())
    assert result["objects"]["a_box"]["success"] == 1.0 and result["objects"]["a_box"]["episodes"] == 3
    assert result["objects"]["b_wedge"] == {"success": 0.0, "episodes": 3, "grasps": 0}
    tiny = result["objects"]["c_tiny"]
    assert (tiny["success"], tiny["episodes"]) == (0.0, 2) and "0.005 m across" in tiny["refused"]
    assert result["overall"] == 3 / 8 and result["overall_with_grasps"] == 1.0
    assert result["without_grasps"] == ["b_wedge"] and list(result["refused"]) == ["c_tiny"]
    printed = capsys.readouterr().out
    assert ("2 of 3 objects count as failures over their 5 episodes, unrun: 1 without a collision-free grasp, "
            "1 that could not be imported") in printed
    assert "  without a collision-free grasp: b_wedge\n" in printed
