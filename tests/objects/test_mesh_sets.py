"""Mesh folders as object sets (issue 23): per-file caches keyed by content, progress, lists of sets, and the
objects without grasps that a set leaves out."""

import functools
import logging
import os
import shutil

import numpy as np
import pytest
import trimesh

from gatac_jax.objects import library

SCALE = 0.001  # the meshes below are in mm


def _box(path, extents):
    trimesh.creation.box(extents=extents).export(str(path))
    return path


def _wedge(path):
    """A 60 x 40 x 70 mm triangular prism: no antipodal pair fits the 7 cm gripper with its pads supported, so it
    has no grasp (checked below)."""
    v = np.array([[0, 0, 0], [60, 0, 0], [0, 40, 0], [0, 0, 70], [60, 0, 70], [0, 40, 70]], float)
    trimesh.convex.convex_hull(v).export(str(path))
    return path


@pytest.fixture
def counted(tmp_path, monkeypatch):
    """A fresh cache, and counters of the mesh imports and grasp-set computations the library runs (in this
    process: sets of at most 4 objects are built without worker processes)."""
    monkeypatch.setenv("GATAC_JAX_CACHE", str(tmp_path / "cache"))
    calls = {"import": [], "grasps": []}
    real_import, real_grasps = library.import_object, library._grasps_of

    def import_object(path, scale):
        calls["import"].append(path.name)
        return real_import(path, scale)

    def grasps_of(obj, max_grasps=library.MAX_GRASPS, fingertip_fallback=False):
        calls["grasps"].append(obj.name)
        return real_grasps(obj, max_grasps, fingertip_fallback)

    monkeypatch.setattr(library, "import_object", import_object)
    monkeypatch.setattr(library, "_grasps_of", grasps_of)
    return calls


def test_a_second_run_pays_nothing_and_the_cache_follows_file_contents(tmp_path, counted, caplog):
    first = tmp_path / "first"
    first.mkdir()
    _box(first / "a.obj", [50, 50, 80])
    _box(first / "b.stl", [40, 60, 100])
    with caplog.at_level(logging.INFO, logger="gatac_jax.progress"):
        lib = library.load(str(first), SCALE)
    assert sorted(counted["import"]) == ["a.obj", "b.stl"] and sorted(counted["grasps"]) == ["a", "b"]
    # The first run says what it builds and how long it took.
    lines = [r.getMessage() for r in caplog.records if r.name == "gatac_jax.progress"]
    assert any(line.startswith(f"importing meshes of {first}: 2 in ") for line in lines), lines
    # The import samples their grasp sets (the pose a mesh is placed in depends on them): no second pass.
    assert not any(line.startswith("grasp sets:") for line in lines), lines

    counted["import"].clear(), counted["grasps"].clear()
    again = library.load(str(first), SCALE)
    assert counted == {"import": [], "grasps": []}  # the second run pays nothing
    assert again.objects == lib.objects
    np.testing.assert_array_equal(again.grasp_poses, lib.grasp_poses)
    np.testing.assert_array_equal(again.grasp_valid, lib.grasp_valid)

    # Another folder: a.obj under another name (its content is cached), a changed b.stl and a new file.
    second = tmp_path / "second"
    second.mkdir()
    shutil.copy(first / "a.obj", second / "renamed.obj")
    _box(second / "b.stl", [40, 60, 90])
    _box(second / "c.ply", [30, 50, 60])
    other = library.load(str(second), SCALE)
    assert sorted(counted["import"]) == ["b.stl", "c.ply"] and sorted(counted["grasps"]) == ["b", "c"]
    assert other.names == ["b", "c", "renamed"]  # named after their own files
    assert other.objects[2].parts == lib.objects[0].parts
    np.testing.assert_array_equal(other.grasp_poses[2], lib.grasp_poses[0])
    # A different scale is a different import.
    counted["import"].clear()
    library.object_set(str(first), 2 * SCALE)
    assert sorted(counted["import"]) == ["a.obj", "b.stl"]


def test_an_interrupted_first_run_keeps_the_files_it_finished(tmp_path, counted, monkeypatch):
    folder = tmp_path / "meshes"
    folder.mkdir()
    for i, height in enumerate((60, 70, 80)):
        _box(folder / f"m{i}.obj", [40, 50, height])
    counting = library.import_object

    def interrupted_at_the_last(path, scale):
        if path.name == "m2.obj":
            raise KeyboardInterrupt
        return counting(path, scale)

    monkeypatch.setattr(library, "import_object", interrupted_at_the_last)
    with pytest.raises(KeyboardInterrupt):
        library.object_set(str(folder), SCALE)
    assert counted["import"] == ["m0.obj", "m1.obj"]
    counted["import"].clear()
    monkeypatch.setattr(library, "import_object", counting)
    assert [o.name for o in library.object_set(str(folder), SCALE)] == ["m0", "m1", "m2"]
    assert counted["import"] == ["m2.obj"]


def test_progress_lines_give_the_count_the_time_and_what_is_left(monkeypatch, caplog):
    monkeypatch.setattr(library, "PROGRESS_EVERY_S", 0.0)
    with caplog.at_level(logging.INFO, logger="gatac_jax.progress"):
        out = list(library.parallel_map(lambda x: x * x, [1, 2, 3], "squares", workers=1))
    assert out == [(0, 1), (1, 4), (2, 9)]
    lines = [r.getMessage() for r in caplog.records]
    assert len(lines) == 3
    assert lines[0] == "squares: 1/3, 0 s, about 0 s left"
    assert lines[1].startswith("squares: 2/3, 0 s, about ") and lines[1].endswith(" left")
    assert lines[-1] == "squares: 3 in 0 s"


def test_spawned_workers_keep_jax_off_the_gpu(monkeypatch):
    # On a GPU machine each worker that touched JAX took a share of the card's memory: they must see the CPU only,
    # and the parent's own setting is left as it was.
    monkeypatch.delenv("JAX_PLATFORMS", raising=False)
    out = list(library.parallel_map(functools.partial(os.getenv, "JAX_PLATFORMS"), ["unset"] * 5, "env", workers=2))
    assert [v for _, v in out] == ["cpu"] * 5
    assert "JAX_PLATFORMS" not in os.environ


def test_a_list_of_sets_is_one_set_and_names_stay_unique(tmp_path, counted):
    folder = tmp_path / "meshes"
    folder.mkdir()
    _box(folder / "a.obj", [50, 50, 80])
    objects = library.object_set(f"train,{folder}", SCALE, count=3)
    assert [o.name for o in objects][-1] == "a" and len(objects) == 4
    assert objects[:3] == library.object_set("train", count=3)
    assert [o.name for o in library.object_set(f"{folder},ycb", SCALE)][0] == "a"
    _box(folder / "a.stl", [40, 40, 60])
    with pytest.raises(ValueError, match="two objects are named 'a'"):
        library.object_set(str(folder), SCALE)
    with pytest.raises(ValueError, match="'ycbb': not train, ycb or an existing mesh"):
        library.object_set("train,ycbb")
    with pytest.raises(ValueError, match="an empty name"):
        library.object_set("train,")
    # A bad member of a list fails before the others are built (train's 500 grasp sets took minutes).
    counted["import"].clear(), counted["grasps"].clear()
    with pytest.raises(ValueError, match=f"'{folder}': a mesh path needs an explicit scale"):
        library.load(f"train,{folder}", None, count=3)
    assert counted == {"import": [], "grasps": []}


def test_objects_without_grasps_are_left_out_and_named(tmp_path, counted, caplog):
    folder = tmp_path / "meshes"
    folder.mkdir()
    _box(folder / "a_box.obj", [50, 50, 80])
    _wedge(folder / "b_wedge.obj")
    _box(folder / "c_box.obj", [40, 60, 100])
    with caplog.at_level(logging.DEBUG, logger="gatac_jax.objects.library"):
        lib = library.load(str(folder), SCALE)
    assert lib.names == ["a_box", "c_box"] and lib.without_grasps == ("b_wedge",)
    assert lib.grasp_valid.any(axis=1).all()
    assert "1 of 3 objects have no collision-free grasp, not in the library's objects: b_wedge" in caplog.text
    # No warning: each entry point says once what it does with them (training leaves them out, the gate counts
    # them as failures), so the library's own line is debug only.
    assert [r.levelname for r in caplog.records if r.levelno >= logging.WARNING] == []
    assert library.listed(["a", "b", "c"], limit=2) == "a, b and 1 more" and library.listed(["a"]) == "a"


def test_a_quick_failure_prints_no_progress_before_its_error(caplog):
    """The CLIs' bad-input contract is one `error:` line: a mesh refused at once logs no progress line first."""
    def refuse(item):
        raise ValueError(f"bad {item}")

    with caplog.at_level(logging.INFO, logger="gatac_jax.progress"):
        with pytest.raises(ValueError, match="bad 1"):
            list(library.parallel_map(refuse, [1, 2], "meshes", workers=1))
    assert not caplog.records


def test_a_union_of_convex_pieces_keeps_its_pieces_without_coacd(tmp_path, monkeypatch):
    """pybullet's random_urdfs OBJs are V-HACD unions of convex pieces (2-127 per file; CoACD took 70-315 s on
    one of them on the loaded 2-core machine, and was still running on a 126-piece one after 20 minutes): they
    keep their pieces, merged down to MAX_PARTS where there are more, without CoACD."""
    import coacd

    from gatac_jax.objects import mesh_import
    from gatac_jax.objects.surface import signed_distance

    calls = []
    real = coacd.run_coacd
    monkeypatch.setattr(coacd, "run_coacd", lambda *a, **k: (calls.append(1), real(*a, **k))[1])

    def pieces(count, step=15.0):
        boxes = [trimesh.creation.box(extents=[20, 30, 40]) for _ in range(count)]
        for i, b in enumerate(boxes):
            b.apply_translation([step * i, 0, 0])  # overlapping neighbours, as V-HACD's pieces overlap
        path = tmp_path / f"pieces{count}-{step:g}.obj"
        trimesh.util.concatenate(boxes).export(str(path))
        return path, trimesh.util.concatenate(boxes)

    path, _ = pieces(3)
    obj = mesh_import.import_object(path, SCALE)
    assert len(obj.parts) == 3 and not calls
    np.testing.assert_allclose(sorted(np.ptp(np.asarray(p.vertices), axis=0)[0] for p in obj.parts),
                               [0.02] * 3, atol=1e-9)
    path, union = pieces(mesh_import.MAX_PARTS + 3)
    obj = mesh_import.import_object(path, SCALE)
    assert not calls and len(obj.parts) == mesh_import.MAX_PARTS
    # Merging fills nothing here (the boxes' hulls are boxes): every piece's corners are on the parts' surface.
    corners = (union.vertices - union.bounds.mean(axis=0)) * SCALE
    np.testing.assert_allclose(signed_distance(obj, corners), 0.0, atol=1e-9)
    # Two pieces that share an edge (as two of random_urdfs/523's pieces do): the union is not watertight as a
    # whole (that edge has four faces), and hole filling cannot change that; it is still a union of convex pieces.
    a, b = trimesh.creation.box(extents=[20, 30, 40]), trimesh.creation.box(extents=[20, 30, 40])
    b.apply_translation([20, 30, 0])
    path = tmp_path / "edge.obj"
    trimesh.util.concatenate([a, b]).export(str(path))
    assert not trimesh.load(str(path), force="mesh").is_watertight
    assert len(mesh_import.import_object(path, SCALE).parts) == 2 and not calls


def test_merging_pieces_joins_the_pair_that_adds_least_volume():
    from gatac_jax.objects import mesh_import

    cube = trimesh.creation.box(extents=[1, 1, 1]).vertices
    far, next_to_it, other = cube + [10, 0, 0], cube + [1, 0, 0], cube + [0, 0, 3]
    merged = mesh_import.merge_pieces([cube, far, next_to_it, other], 3)
    sizes = sorted(tuple(np.ptp(m, axis=0)) for m in merged)
    assert sizes == [(1, 1, 1), (1, 1, 1), (2, 1, 1)]  # the cube and its neighbour, whose hull adds nothing


def test_a_new_import_version_is_a_new_cache_entry(tmp_path, counted, monkeypatch):
    folder = tmp_path / "meshes"
    folder.mkdir()
    _box(folder / "a.obj", [50, 50, 80])
    library.object_set(str(folder), SCALE)
    library.object_set(str(folder), SCALE)
    assert counted["import"] == ["a.obj"]
    monkeypatch.setattr(library, "IMPORT_VERSION", library.IMPORT_VERSION + 1)
    library.object_set(str(folder), SCALE)
    assert counted["import"] == ["a.obj", "a.obj"]


def test_a_mesh_that_cannot_be_imported_is_left_out_of_a_folder_with_its_reason(tmp_path, counted, caplog):
    """random_urdfs/824 is 8 mm across at scale 0.015: one such mesh must not refuse the other 499. A folder
    leaves it out with a warning (cached: a second run does not import it again); the file alone is an error."""
    from gatac_jax.objects.mesh_import import MeshImportError

    folder = tmp_path / "meshes"
    folder.mkdir()
    _box(folder / "a.obj", [50, 50, 80])
    tiny = _box(folder / "b_tiny.obj", [5, 5, 5])
    with caplog.at_level(logging.WARNING, logger="gatac_jax.objects.library"):
        lib = library.load(str(folder), SCALE)
    assert lib.names == ["a"] and [n for n, _ in lib.refused] == ["b_tiny"]
    assert "0.005 m across" in lib.refused[0][1] and "leaving out 1 of 2 meshes" in caplog.text
    counted["import"].clear()
    assert [o.name for o in library.object_set(str(folder), SCALE)] == ["a"] and counted["import"] == []
    with pytest.raises(MeshImportError, match="0.005 m across"):
        library.object_set(str(tiny), SCALE)
    a = folder / "a.obj"
    a.write_text("not a mesh\n")  # now none of the folder's meshes can be imported
    with pytest.raises(MeshImportError, match="none of its 2 meshes can be imported"):
        library.object_set(str(folder), SCALE)


def test_a_cached_refusal_names_the_file_read_now_not_the_first_copy(tmp_path, counted):
    """The cache is keyed by a file's bytes: a copy of a refused mesh elsewhere reads the first copy's refusal,
    and its message must name the copy (the CLIs print it as their one error line)."""
    from gatac_jax.objects.mesh_import import MeshImportError

    first, second = tmp_path / "first", tmp_path / "second"
    first.mkdir(), second.mkdir()
    tiny = _box(first / "tiny.obj", [5, 5, 5])
    with pytest.raises(MeshImportError, match=str(tiny)):
        library.object_set(str(tiny), SCALE)
    copy = second / "tiny.obj"
    shutil.copy(tiny, copy)
    counted["import"].clear()
    with pytest.raises(MeshImportError) as refused:
        library.object_set(str(copy), SCALE)
    assert counted["import"] == [] and str(copy) in str(refused.value) and str(first) not in str(refused.value)
