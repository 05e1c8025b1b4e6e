"""How imported meshes rest on the table (issue 23): a mesh that would tip over is placed in a stable pose, one
that stands keeps its file's pose, and low objects get fingertip grasps."""

import numpy as np
import pytest
import trimesh

from gatac_jax.objects import grasps, library, resting, surface
from gatac_jax.objects.mesh_import import import_object
from gatac_jax.sim import object_spec

SCALE = 0.001  # mm


def _export(mesh, path):
    mesh.export(str(path))
    return path


def _gallows(path, arm_length=90.0):
    """Two convex pieces (mm): a 30 x 30 x 80 post and an `arm_length` x 30 x 30 arm along +x on its top. Stood on
    the post's foot, as the file has it, its centre of mass is 3 cm outside the foot (90 mm), so it would fall
    over."""
    post = trimesh.creation.box(extents=[30, 30, 80])
    arm = trimesh.creation.box(extents=[arm_length, 30, 30])
    arm.apply_translation([arm_length / 2 - 15, 0, 40 + 15])
    return _export(trimesh.util.concatenate([post, arm]), path)


def test_a_mesh_that_would_tip_over_is_placed_in_a_stable_pose(tmp_path, monkeypatch):
    monkeypatch.setenv("GATAC_JAX_CACHE", str(tmp_path / "cache"))
    folder = tmp_path / "meshes"
    folder.mkdir()
    _gallows(folder / "gallows.obj")
    _export(trimesh.creation.box(extents=[50, 40, 80]), folder / "box.obj")

    as_filed = import_object(folder / "gallows.obj", SCALE)
    assert not resting.stands(as_filed)
    entries = dict((obj.name, (key, obj)) for key, obj in library.mesh_entries(str(folder), SCALE))
    key, placed = entries["gallows"]
    assert resting.stands(placed)
    rest = library._read_json(key)["rest"]
    assert rest["probability"] is not None and rest["probability"] >= resting.MIN_PROBABILITY
    # Re-posing rotates the parts rigidly: the same volume, mass and part count.
    assert placed.mass == as_filed.mass and len(placed.parts) == len(as_filed.parts) == 2
    assert sum(p.volume() for p in placed.parts) == pytest.approx(sum(p.volume() for p in as_filed.parts))
    # Lying on its side, it is 3 cm high.
    assert surface.extent(placed)[2] == pytest.approx(0.03, abs=1e-3)

    # The box stands as the file has it: its own pose, first of those offered.
    key, box = entries["box"]
    assert library._read_json(key)["rest"] == {"pose": 0, "of": library._read_json(key)["rest"]["of"],
                                              "probability": None}
    np.testing.assert_allclose(surface.extent(box), [0.05, 0.04, 0.08], atol=1e-3)
    assert box.parts == import_object(folder / "box.obj", SCALE).parts


def test_rest_poses_offer_one_pose_per_resting_face_most_probable_first(tmp_path):
    box = import_object(_export(trimesh.creation.box(extents=[50, 40, 80]), tmp_path / "b.obj"), SCALE)
    poses = resting.rest_poses(box, max_poses=6, min_probability=0.0)
    assert poses[0].obj is box and poses[0].probability is None
    # A box rests on its faces: three pairs of opposite faces, the file's own (80 mm high) offered once.
    heights = sorted(round(float(surface.extent(p.obj)[2]) * 1000) for p in poses)
    assert heights == [40, 40, 50, 50, 80, 80]
    probabilities = [p.probability for p in poses[1:]]
    assert probabilities == sorted(probabilities, reverse=True)
    assert all(resting.stands(p.obj) for p in poses)


@pytest.mark.parametrize("height", [0.028, 0.024])
def test_a_low_object_gets_only_fingertip_grasps(height):
    # A 5 x 5 cm box under 3 cm high: with the full pad height on material, a top-down grasp's fingertips come within
    # TABLE_MARGIN of the table, and a horizontal one's palm hits it.
    low = object_spec.box("low", (0.025, 0.025, height / 2), mass=0.1)
    assert len(grasps.sample_grasps(low)) == 0
    tips = grasps.sample_grasps(low, fingertips=True)
    assert len(tips) > 0
    approach = tips.poses[:, :3, 2]
    assert np.all(approach[:, 2] < -0.95)  # top-down
    tcp = tips.poses[:, :3, 3] + grasps.TCP_OFFSET * approach
    fingertips = tcp[:, 2] - 0.0095  # the pads reach 9.5 mm past the TCP, here straight down
    assert np.all(fingertips > -low.rest_height + grasps.TABLE_MARGIN - 1e-9)
    assert np.all(tcp[:, 2] < height / 2 - 0.001)  # the TCP inside the object: the pads' outer half holds it
    # The library samples them only where asked (imported meshes), as a fallback.
    assert len(library._grasps_of(low)) == 0 and len(library._grasps_of(low, fingertip_fallback=True)) > 0


def test_the_fingertip_fallback_leaves_an_object_with_grasps_as_it_was():
    box = object_spec.TEST_BOX
    np.testing.assert_array_equal(library._grasps_of(box, fingertip_fallback=True), library._grasps_of(box))


def test_the_support_margin_is_the_centre_of_mass_distance_inside_the_support_edge():
    # A 20 x 20 mm square foot at z = 0 under a 30 mm tall column.
    square = np.array([[x, y, z] for x in (-0.01, 0.01) for y in (-0.01, 0.01) for z in (0.0, 0.03)])
    assert resting.support_margin(np.array([0.008, 0.0, 0.015]), square) == pytest.approx(0.002)
    assert resting.support_margin(np.array([0.0, 0.0, 0.015]), square) == pytest.approx(0.01)
    assert resting.support_margin(np.array([0.012, 0.0, 0.015]), square) == pytest.approx(-0.002)
    edge = square[square[:, 0] > 0]  # resting on one edge (a line): nothing stands on it
    assert resting.support_margin(np.array([0.01, 0.0, 0.015]), edge) == -np.inf



def test_a_mesh_whose_centre_of_mass_is_barely_over_its_foot_is_placed_in_another_pose(tmp_path):
    # An 81.5 mm arm puts the centre of mass 2 mm inside the foot's edge: such meshes tipped at the reset.
    barely = import_object(_gallows(tmp_path / "barely.obj", arm_length=81.5), SCALE)
    assert resting.margin(barely) == pytest.approx(0.002, abs=3e-4)
    assert not resting.stands(barely)
    poses = resting.rest_poses(barely)
    assert poses[0].probability is not None and all(resting.stands(p.obj) for p in poses)
