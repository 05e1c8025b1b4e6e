"""The object library: procedural training shapes, YCB proxies, mesh import with clear errors, the cache."""

import logging
import sys

import numpy as np
import pytest
import trimesh

from gatac_jax.objects import library, procedural, surface, ycb
from gatac_jax.objects.mesh_import import MeshImportError, import_object, import_objects
from gatac_jax.sim import object_table


def test_training_distribution_is_large_distinct_graspable_and_reproducible():
    objs = procedural.generate(500, seed=0)
    assert len({o.name for o in objs}) == 500
    assert len({o.parts for o in objs}) == 500  # distinct geometry, not only names
    assert {o.name.rsplit("_", 1)[0] for o in objs} == set(procedural.FAMILIES)
    for o in objs:
        widths = []
        for p in o.parts:
            if p.kind == "box":
                widths.append(2 * min(p.size[0], p.size[1]))
            elif p.kind == "capsule":
                widths.append(2 * p.size[0])
        assert min(widths) <= procedural.MAX_GRASP_WIDTH + 1e-9, o.name
        assert procedural.MASS_RANGE[0] <= o.mass <= procedural.MASS_RANGE[1]
        assert procedural.FRICTION[0] <= o.friction <= procedural.FRICTION[1]
        assert 0.005 < o.rest_height < 0.15
    assert procedural.generate(500, seed=0) == objs
    assert procedural.generate(20, seed=1) != objs[:20]


def test_training_shapes_share_one_slot_layout_with_valid_mass_properties():
    objs = procedural.generate(36, seed=0)
    table = object_table.build_table(objs)
    assert table.geom_size.shape[:2] == (36, len(object_table.slot_layout(objs)))
    np.testing.assert_allclose(np.asarray(table.body_mass), [o.mass for o in objs], rtol=1e-5)
    assert np.all(np.asarray(table.body_inertia) > 0)
    # Unused slots are invisible to rays; used ones are opaque.
    used = np.asarray(table.geom_rgba[..., 3]) > 0
    assert used.sum() == sum(len(o.parts) for o in objs)


def test_mesh_objects_share_a_batch_in_mesh_slots():
    # Until issue 23, slot_layout refused this pair ("mesh parts ... cannot share a batch").
    mesh_obj = ycb.proxies()[0].__class__("m", (procedural.Part("mesh", vertices=tuple(
        map(tuple, trimesh.creation.box().vertices * 0.05))),), 0.1)
    proxy = ycb.proxies()[0]
    layout = object_table.slot_layout([mesh_obj, proxy])
    assert layout.count("mesh") == 1 and layout[-1] == "mesh"
    table = object_table.build_table([mesh_obj, proxy])
    assert table.mesh_vert.shape == (2, 1, 8, 3)  # the box's hull: 8 vertices, the unused slot's cube too
    mesh_slot = layout.index("mesh")
    np.testing.assert_array_equal(np.asarray(table.geom_rgba[:, mesh_slot, 3]), [1.0, 0.0])  # unused: invisible
    np.testing.assert_allclose(np.ptp(np.asarray(table.mesh_vert[0, 0]), axis=0), [0.05] * 3, atol=1e-6)


def test_ycb_proxies_have_published_dimensions_and_masses():
    proxies = ycb.proxies()
    assert len(proxies) == 9 and all(o.name.endswith("_proxy") for o in proxies)
    for obj, (name, (dims_mm, mass_g)) in zip(proxies, ycb.PUBLISHED.items()):
        parts = obj.parts[:-1] if name == "025_mug" else obj.parts  # the mug's handle bar is outside its 80 mm
        size = surface.extent(obj.__class__(obj.name, parts, obj.mass))
        np.testing.assert_allclose(size * 1000.0, dims_mm, atol=2.0, err_msg=name)
        assert obj.mass == pytest.approx(mass_g / 1000.0)


def _write(mesh, path):
    mesh.export(str(path))
    return path


def l_prism_mm() -> trimesh.Trimesh:
    """A watertight L-shaped prism in millimetres: legs 60 x 20 and 20 x 50, 30 thick."""
    outline = np.array([(0, 0), (60, 0), (60, 20), (20, 20), (20, 50), (0, 50)], float)
    n = len(outline)
    verts = np.concatenate([np.c_[outline, np.zeros(n)], np.c_[outline, np.full(n, 30.0)]])
    fan = [(0, i, i + 1) for i in range(1, n - 1)]  # the fan from the inner-corner-free vertex 0 stays inside the L
    faces = [(a, c, b) for a, b, c in fan] + [(a + n, b + n, c + n) for a, b, c in fan]
    for i in range(n):
        j = (i + 1) % n
        faces += [(i, j, j + n), (i, j + n, i + n)]
    mesh = trimesh.Trimesh(verts, np.array(faces))
    trimesh.repair.fix_normals(mesh)
    return mesh


def test_mesh_import_scales_centres_and_decomposes(tmp_path):
    mesh = l_prism_mm()
    assert mesh.is_watertight
    obj = import_object(_write(mesh, tmp_path / "part.stl"), scale=0.001)
    np.testing.assert_allclose(surface.extent(obj), [0.06, 0.05, 0.03], atol=2e-3)
    assert all(len(p.vertices) <= 32 for p in obj.parts)
    assert obj.rest_height == pytest.approx(0.015, abs=1e-3)
    assert obj.name == "part"
    pytest.importorskip("coacd")
    assert len(obj.parts) >= 2  # a concave L needs more than one convex piece
    # The pieces' union keeps the notch: the centre of the missing corner is outside the object.
    notch = np.array([0.040, 0.035, 0.015]) - np.array([0.030, 0.025, 0.015])
    assert surface.signed_distance(obj, notch[None])[0] > 0.005


def test_mesh_import_without_coacd_falls_back_to_the_hull_with_a_warning(tmp_path, monkeypatch, caplog):
    monkeypatch.setitem(sys.modules, "coacd", None)  # makes `import coacd` raise ImportError
    path = _write(trimesh.creation.icosphere(radius=30.0), tmp_path / "ball.obj")
    with caplog.at_level(logging.WARNING):
        obj = import_object(path, scale=0.001)
    assert len(obj.parts) == 1 and "coacd is not installed" in caplog.text
    # MJX hulls keep 32 of the sphere's vertices, which shaves up to ~3 mm off its 6 cm.
    np.testing.assert_allclose(surface.extent(obj), [0.06] * 3, atol=4e-3)


def test_a_folder_imports_every_mesh(tmp_path):
    _write(trimesh.creation.box(extents=[0.05, 0.05, 0.1]), tmp_path / "a.ply")
    _write(trimesh.creation.box(extents=[0.04, 0.06, 0.08]), tmp_path / "b.glb")
    objs = import_objects(tmp_path, scale=1.0)
    assert [o.name for o in objs] == ["a", "b"]


@pytest.mark.parametrize("content, scale, problem", [
    ("this is not a mesh\n", 1.0, "cannot be read|no triangles"),
    ("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n", 0.05, "degenerate|watertight"),
    (None, 1000.0, "across after scale"),
    (None, -1.0, "scale must be a positive"),
])
def test_bad_meshes_get_one_line_errors_naming_the_file(tmp_path, content, scale, problem):
    path = tmp_path / "bad.obj"
    if content is None:
        _write(trimesh.creation.box(extents=[0.05, 0.05, 0.05]), path)
    else:
        path.write_text(content)
    with pytest.raises(MeshImportError, match=problem) as err:
        import_object(path, scale=scale)
    message = str(err.value)
    assert str(path) in message and "\n" not in message


def _box_mm(drop_faces=(), nan_vertex=None) -> trimesh.Trimesh:
    """A 50 x 60 x 80 mm box without the faces `drop_faces` (indices of its 12 triangles), with vertex `nan_vertex`
    set to NaN; unprocessed, so that it is written as given."""
    box = trimesh.creation.box(extents=[50.0, 60.0, 80.0])
    vertices = box.vertices.copy()
    if nan_vertex is not None:
        vertices[nan_vertex] = np.nan
    return trimesh.Trimesh(vertices, np.delete(box.faces, list(drop_faces), axis=0), process=False)


def test_a_non_finite_vertex_is_reported_not_dropped(tmp_path):
    # trimesh.load(process=True) silently dropped the NaN vertex and its faces: the finiteness check never saw it
    # and the mesh came out with a hole (a traceback without networkx).
    path = _write(_box_mm(nan_vertex=0), tmp_path / "nan.obj")
    with pytest.raises(MeshImportError) as err:
        import_object(path, scale=0.001)
    assert str(err.value) == f"{path}: 1 of 8 vertices are not finite (NaN or inf)"


def test_a_small_hole_is_filled_and_a_large_one_is_an_error(tmp_path):
    obj = import_object(_write(_box_mm(drop_faces=[0]), tmp_path / "hole.obj"), scale=0.001)
    np.testing.assert_allclose(sorted(surface.extent(obj)), [0.05, 0.06, 0.08], atol=1e-3)
    obj = import_object(_write(_box_mm(drop_faces=[0, 1]), tmp_path / "open.obj"), scale=0.001)  # a whole side
    np.testing.assert_allclose(sorted(surface.extent(obj)), [0.05, 0.06, 0.08], atol=1e-3)
    tube = trimesh.creation.cylinder(radius=20.0, height=60.0, sections=16)
    tube.update_faces(np.abs(tube.face_normals[:, 2]) < 0.5)  # no caps: two 16-sided holes, too large to fill
    path = _write(tube, tmp_path / "tube.obj")
    with pytest.raises(MeshImportError) as err:
        import_object(path, scale=0.001)
    assert str(err.value) == f"{path}: not watertight and hole filling could not close it"


def test_a_hole_without_networkx_is_a_one_line_error(tmp_path, monkeypatch):
    from trimesh.exceptions import ExceptionWrapper

    # What trimesh.repair holds in place of networkx when it is not installed.
    monkeypatch.setattr(trimesh.repair, "nx", ExceptionWrapper(ModuleNotFoundError("No module named 'networkx'",
                                                                                   name="networkx")))
    path = _write(_box_mm(drop_faces=[0]), tmp_path / "hole.obj")
    with pytest.raises(MeshImportError) as err:
        import_object(path, scale=0.001)
    assert str(err.value).startswith(f"{path}: not watertight, and filling its holes needs networkx")
    assert "\n" not in str(err.value)


def test_missing_path_and_unknown_suffix_are_refused(tmp_path):
    with pytest.raises(MeshImportError, match="no such file"):
        import_objects(tmp_path / "nothing.obj", 1.0)
    (tmp_path / "x.txt").write_text("")
    with pytest.raises(MeshImportError, match="unsupported suffix"):
        import_objects(tmp_path / "x.txt", 1.0)
    with pytest.raises(ValueError, match="explicit scale"):
        library.object_set(str(tmp_path), scale=None)


@pytest.mark.parametrize("scale", [None, 1.0])
def test_an_unknown_object_set_name_is_not_called_a_mesh_without_scale(tmp_path, scale):
    # "ycbb" used to get "a mesh path needs an explicit scale", which sent the user after the wrong mistake.
    name = str(tmp_path / "ycbb") if scale else "ycbb"
    with pytest.raises(ValueError, match="not train, ycb or an existing mesh file or folder") as err:
        library.object_set(name, scale)
    assert name in str(err.value) and "scale" not in str(err.value)


def test_cache_builds_once_and_survives_a_corrupt_file(tmp_path, monkeypatch):
    monkeypatch.setenv("GATAC_JAX_CACHE", str(tmp_path))
    calls = []

    def build():
        calls.append(1)
        return {"value": 42}

    assert library.cached("k", build) == {"value": 42}
    assert library.cached("k", build) == {"value": 42} and len(calls) == 1
    (library.cache_dir() / f"k-v{library.CACHE_VERSION}.json").write_text("{truncated")
    assert library.cached("k", build) == {"value": 42} and len(calls) == 2


def test_specs_round_trip_through_json():
    for obj in procedural.generate(9) + ycb.proxies():
        assert library.spec_from_json(library.spec_to_json(obj)) == obj


def test_denser_grasp_sets_are_cached_apart_and_hold_more_grasps(tmp_path, monkeypatch):
    monkeypatch.setenv("GATAC_JAX_CACHE", str(tmp_path))
    default = library.load("train", count=3)
    dense = library.load("train", count=3, max_grasps=2 * library.MAX_GRASPS)
    assert dense.names == default.names
    assert dense.grasp_poses.shape == (len(dense.names), 2 * library.MAX_GRASPS, 4, 4)
    assert dense.grasp_valid.sum() > default.grasp_valid.sum()
    files = sorted(p.name for p in library.cache_dir().glob("*-grasps*.npz"))
    assert files == [f"train-n3-s0-grasps-g{2 * library.MAX_GRASPS}-v{library.CACHE_VERSION}.npz",
                     f"train-n3-s0-grasps-v{library.CACHE_VERSION}.npz"]
    # Every grasp comes with its half turn about the approach axis (the second half of each object's set).
    for poses, valid in zip(dense.grasp_poses, dense.grasp_valid):
        g = poses[valid]
        half = len(g) // 2
        np.testing.assert_allclose(g[half:, :3, :3], g[:half, :3, :3] @ np.diag([-1.0, -1.0, 1.0]), atol=1e-5)
