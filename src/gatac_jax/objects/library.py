"""Named object sets ("train", "ycb", a mesh path, or a comma-separated list of them) with an on-disk cache of
everything costly to build.

Caches live in `$GATAC_JAX_CACHE/objects` (default `~/.cache/gatac_jax/objects`); every file is written atomically
(a temporary file renamed into place), rebuilt when missing or unreadable, and named with `CACHE_VERSION`:

- the procedural and proxy sets' grasp sets (`grasps.py`), one file per set (`train-n500-s0-grasps-v1.npz`);
- per mesh file, keyed by its bytes and the scale (not by its name or folder, `mesh_key`): the imported object
  with its convex decomposition, in the pose it rests in (`_import`), in `meshfile-<hash>-v1.json`, and its
  grasp set (`meshfile-<hash>-grasps-v1.npz`).
  A second run on a folder, or on another folder holding some of the same files, imports and samples nothing
  it has seen. Each entry is written as soon as it is built, so an interrupted first run keeps what it did.

Building them runs over processes and logs progress on `gatac_jax.progress` (a line every `PROGRESS_EVERY_S`
seconds and a last one with the total time).
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import hashlib
import io
import json
import logging
import multiprocessing
import os
import tempfile
import time
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from gatac_jax.jax_setup import cache_root
from gatac_jax.objects import procedural, ycb
from gatac_jax.objects.grasps import MAX_CANDIDATES, sample_grasps
from gatac_jax.objects.mesh_import import IMPORT_VERSION, MeshImportError, import_object, mesh_files
from gatac_jax.objects.resting import rest_poses
from gatac_jax.sim.object_spec import ObjectSpec, Part

log = logging.getLogger(__name__)
progress_log = logging.getLogger("gatac_jax.progress")  # shown at INFO by every CLI (`cli.quiet_logging`)

CACHE_VERSION = 1
TRAIN_COUNT = 500
PROGRESS_EVERY_S = 30.0


def cache_dir() -> Path:
    return cache_root() / "objects"


def spec_to_json(obj: ObjectSpec) -> dict[str, Any]:
    return dataclasses.asdict(obj)


def spec_from_json(data: dict[str, Any]) -> ObjectSpec:
    parts = tuple(Part(p["kind"], tuple(p["size"]), tuple(p["pos"]), tuple(p["quat"]),
                       tuple(tuple(v) for v in p["vertices"])) for p in data["parts"])
    return ObjectSpec(data["name"], parts, data["mass"], data["friction"])


def _write_atomically(path: Path, data: bytes) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.NamedTemporaryFile("wb", dir=path.parent, suffix=".tmp", delete=False) as tmp:
        tmp.write(data)
    os.replace(tmp.name, path)


def _json_path(key: str) -> Path:
    return cache_dir() / f"{key}-v{CACHE_VERSION}.json"


def _npz_path(key: str) -> Path:
    return cache_dir() / f"{key}-v{CACHE_VERSION}.npz"


def _read_json(key: str) -> dict[str, Any] | None:
    try:
        return json.loads(_json_path(key).read_text())
    except (OSError, ValueError):
        return None


def _write_json(key: str, doc: dict[str, Any]) -> None:
    _write_atomically(_json_path(key), json.dumps(doc).encode())


def _read_npz(key: str) -> dict[str, np.ndarray] | None:
    try:
        with np.load(_npz_path(key)) as f:
            return dict(f)
    except (OSError, ValueError, EOFError):
        return None


def _write_npz(key: str, arrays: dict[str, np.ndarray]) -> None:
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    _write_atomically(_npz_path(key), buf.getvalue())


def cached(key: str, build: Callable[[], dict[str, Any]]) -> dict[str, Any]:
    """The JSON document cached under `key`, built by `build()` and stored atomically on a miss."""
    doc = _read_json(key)
    if doc is None:
        doc = build()
        _write_json(key, doc)
    return doc


def cached_arrays(key: str, build: Callable[[], dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
    """Like `cached`, for a dict of numpy arrays (an .npz file)."""
    arrays = _read_npz(key)
    if arrays is None:
        arrays = build()
        _write_npz(key, arrays)
    return arrays


def _duration(seconds: float) -> str:
    seconds = int(round(seconds))
    return f"{seconds // 60} min {seconds % 60:02d} s" if seconds >= 60 else f"{seconds} s"


@contextlib.contextmanager
def _cpu_only_children() -> Iterator[None]:
    """Processes spawned inside get `JAX_PLATFORMS=cpu`. The workers do numpy work, but importing the package
    may touch JAX; on a GPU machine each of them then took a share of the card's memory, and 16 of them ran the
    training process out of it (seen on an H200, 2026-12-25)."""
    before = os.environ.get("JAX_PLATFORMS")
    os.environ["JAX_PLATFORMS"] = "cpu"
    try:
        yield
    finally:
        if before is None:
            del os.environ["JAX_PLATFORMS"]
        else:
            os.environ["JAX_PLATFORMS"] = before


def parallel_map(fn: Callable[[Any], Any], items: Sequence[Any], what: str, workers: int | None = None
                 ) -> Iterator[tuple[int, Any]]:
    """Yields (i, fn(items[i])) in order, over `workers` spawned processes (default one per core) when there are
    more than 4 items. Logs progress on `gatac_jax.progress`: '<what>: done/total, elapsed, about T left' every
    `PROGRESS_EVERY_S` seconds, then '<what>: n in T' when all are done (nothing before the first
    `PROGRESS_EVERY_S`, so that a quick failure is still the one `error:` line of the CLIs). An exception in
    `fn` is raised here, at its item."""
    n = len(items)
    if n == 0:
        return
    workers = workers or min(n, os.cpu_count() or 1)
    t0 = last = time.perf_counter()

    def report(done: int) -> None:
        nonlocal last
        now = time.perf_counter()
        if done == n:
            progress_log.info("%s: %d in %s", what, n, _duration(now - t0))
        elif now - last >= PROGRESS_EVERY_S:
            last = now
            left = (now - t0) / done * (n - done)
            progress_log.info("%s: %d/%d, %s, about %s left", what, done, n, _duration(now - t0), _duration(left))

    if workers > 1 and n > 4:
        with _cpu_only_children(), multiprocessing.get_context("spawn").Pool(workers) as pool:
            for i, result in enumerate(pool.imap(fn, items)):
                yield i, result
                report(i + 1)
    else:
        for i, item in enumerate(items):
            yield i, fn(item)
            report(i + 1)


# ---------------------------------------------------------------------------------------------- object sets
def components(name: str, scale: float | None) -> list[str]:
    """The sets that `name` lists: itself when it is train, ycb, an existing path or has no comma, else its
    comma-separated parts ("train,meshes/" is the procedural shapes, then every mesh in meshes/). Each is checked
    first (a known set, or an existing path with a `scale`), so that a bad one fails before any is built."""
    if name in ("train", "ycb") or "," not in name or Path(name).exists():
        parts = [name]
    else:
        parts = [p.strip() for p in name.split(",")]
        if not all(parts):
            raise ValueError(f"objects {name!r}: an empty name in the comma-separated list")
    for part in parts:
        if part in ("train", "ycb"):
            continue
        if not Path(part).exists():  # before the scale: a misspelt "ycb" is not a mesh without --scale
            raise ValueError(f"objects {part!r}: not train, ycb or an existing mesh file or folder")
        if scale is None:
            raise ValueError(f"objects {part!r}: a mesh path needs an explicit scale to metres (--scale)")
    return parts


def object_set(name: str, scale: float | None = None, count: int = TRAIN_COUNT, seed: int = 0
               ) -> tuple[ObjectSpec, ...]:
    """`"train"` (the procedural distribution: `count` shapes from `seed`), `"ycb"` (the 9 proxies), a path to a
    mesh file or folder (which needs `scale`, the factor to metres), or several of these separated by commas, in
    that order. Object names must be unique across the set."""
    objects = tuple(o for part in components(name, scale) for o in _one_set(part, scale, count, seed))
    _check_unique(name, objects)
    return objects


def _check_unique(name: str, objects: Sequence[ObjectSpec]) -> None:
    seen: set[str] = set()
    for o in objects:
        if o.name in seen:
            raise ValueError(f"objects {name!r}: two objects are named {o.name!r} (results are keyed by name)")
        seen.add(o.name)


def _one_set(name: str, scale: float | None, count: int, seed: int) -> tuple[ObjectSpec, ...]:
    if name == "train":
        return procedural.generate(count, seed)
    if name == "ycb":
        return ycb.proxies()
    return tuple(obj for _, obj in mesh_entries(name, scale))


def mesh_key(path: Path, scale: float) -> str:
    """The cache key of one mesh file imported at `scale`: a hash of its bytes, the scale and
    `mesh_import.IMPORT_VERSION` (the version of what an import does)."""
    digest = hashlib.sha256(f"scale={float(scale)!r}\nimport={IMPORT_VERSION}\n".encode())
    digest.update(path.read_bytes())
    return f"meshfile-{digest.hexdigest()[:20]}"


def _import(args: tuple[Path, float]) -> tuple[dict[str, Any], dict[str, np.ndarray] | None]:
    """The cache document of one file and its padded grasp arrays (`MAX_GRASPS`).

    The document is {"object": spec, "rest": how it was placed} or, for a file that cannot be imported,
    {"error": its one-line message, "path": the path it names} (and no arrays): the cache is keyed by content, so
    another copy of the file may read the message later, and `_refusal` names that copy instead.

    The object is placed in the first of its `resting.rest_poses` that has a grasp (the file's own pose if it
    stands in it, else its most probable stable pose, and so on), or in the first of them if none has one. "rest"
    records which: {"pose": index, "of": poses offered, "probability": that stable pose's, None for the file's
    own}. The grasps that decided it are returned, so that they are not sampled twice."""
    try:
        obj = import_object(*args)
    except MeshImportError as err:
        return {"error": str(err), "path": str(args[0])}, None
    poses = rest_poses(obj)
    for index, pose in enumerate(poses):
        grasps = _grasps_of(pose.obj, MAX_GRASPS, fingertip_fallback=True)
        if len(grasps):
            break
    else:  # no pose has a grasp: the first (its grasps are as empty as the last's)
        index, pose = 0, poses[0]
    rest = {"pose": index, "of": len(poses), "probability": pose.probability}
    return {"object": spec_to_json(pose.obj), "rest": rest}, _padded(grasps, MAX_GRASPS)


def _refusal(doc: dict[str, Any], path: Path) -> str:
    """A cached refusal's message, naming `path` (the file read now) where it named the file first imported."""
    return doc["error"].replace(doc["path"], str(path)) if "path" in doc else doc["error"]


def mesh_entries(name: str, scale: float | None) -> list[tuple[str, ObjectSpec]]:
    """(cache key, object) of every mesh file at path `name`, in file order; each object is named after its
    file's stem. Imports (and caches) only the files whose key is not cached yet. A single file that cannot be
    imported raises its `MeshImportError`; in a folder of several such a file is left out with a warning that
    gives its reason (`refused_meshes` lists them; the expert gate counts them as failures), so that one bad
    mesh of 500 does not refuse the other 499. Refusals are cached too."""
    return _mesh_entries(name, scale)[0]


def refused_meshes(name: str, scale: float | None) -> list[tuple[str, str]]:
    """(name, reason) of every file at mesh path `name` that cannot be imported (see `mesh_entries`)."""
    return _mesh_entries(name, scale)[1]


def _mesh_entries(name: str, scale: float | None) -> tuple[list[tuple[str, ObjectSpec]], list[tuple[str, str]]]:
    if not Path(name).exists():  # before the scale: a misspelt "ycb" is not a mesh without --scale
        raise ValueError(f"objects {name!r}: not train, ycb or an existing mesh file or folder")
    if scale is None:
        raise ValueError(f"objects {name!r}: a mesh path needs an explicit scale to metres (--scale)")
    files = mesh_files(name)
    keys = [mesh_key(f, scale) for f in files]
    docs = [_read_json(k) for k in keys]
    missing = [i for i, d in enumerate(docs) if d is None]
    for j, (doc, grasps) in parallel_map(_import, [(files[i], scale) for i in missing],
                                         f"importing meshes of {name}"):
        i = missing[j]
        if grasps is not None:  # first, so that an interrupted run never has the object without its grasps
            _write_npz(f"{keys[i]}-grasps", grasps)
        docs[i] = doc | {"file": files[i].name}
        _write_json(keys[i], docs[i])
    refused = [(f.stem, _refusal(d, f)) for f, d in zip(files, docs) if "error" in d]
    if refused and len(files) == 1:
        raise MeshImportError(refused[0][1])
    if missing:
        progress_log.info("%s: %d meshes, %d imported, %d from the cache", name, len(files), len(missing),
                          len(files) - len(missing))
    if refused:
        log.warning("%s: leaving out %d of %d meshes that cannot be imported: %s%s", name, len(refused),
                    len(files), "; ".join(reason for _, reason in refused[:5]),
                    f"; and {len(refused) - 5} more" if len(refused) > 5 else "")
        if len(refused) == len(files):
            raise MeshImportError(f"{name}: none of its {len(files)} meshes can be imported ({refused[0][1]})")
    entries = [(k, dataclasses.replace(spec_from_json(d["object"]), name=f.stem))
               for k, f, d in zip(keys, files, docs) if "object" in d]
    return entries, refused


def recipe_key(name: str, scale: float | None, count: int, seed: int) -> str:
    """The cache key of the grasp sets of the procedural set ("train-n500-s0") or the proxies ("ycb")."""
    if name not in ("train", "ycb"):
        raise ValueError(f"recipe_key is for train and ycb; mesh files have their own keys (mesh_key): {name!r}")
    return f"{name}-n{count}-s{seed}" if name == "train" else "ycb"


# ---------------------------------------------------------------------------------------------- grasp sets
MAX_GRASPS = 64


@dataclasses.dataclass(frozen=True)
class ObjectLibrary:
    """Objects with their grasp sets: grasp_poses (K, G, 4, 4) hand poses in the object frame, padded with the
    identity where grasp_valid (K, G) is False. `without_grasps`: the names of the set's objects that have no
    collision-free grasp, left out of `objects` (the expert cannot act on them; the gate counts them as
    failures); `refused`: (name, reason) of the meshes of a folder that could not be imported (`mesh_entries`),
    which the gate counts as failures too."""

    objects: tuple[ObjectSpec, ...]
    grasp_poses: np.ndarray
    grasp_valid: np.ndarray
    without_grasps: tuple[str, ...] = ()
    refused: tuple[tuple[str, str], ...] = ()

    @property
    def names(self) -> list[str]:
        return [o.name for o in self.objects]


def listed(names: Sequence[str], limit: int = 8) -> str:
    """The first `limit` of `names`, comma-separated, and how many more: for the one line that names a set's
    objects without grasps."""
    more = f" and {len(names) - limit} more" if len(names) > limit else ""
    return ", ".join(names[:limit]) + more


def _grasps_of(obj: ObjectSpec, max_grasps: int = MAX_GRASPS, fingertip_fallback: bool = False) -> np.ndarray:
    """Grasp poses (G, 4, 4) of `obj`, at most `max_grasps`. With `fingertip_fallback`, an object that has none
    is sampled again for fingertip grasps (`sample_grasps(fingertips=True)`), which low objects need. Only imported
    meshes get that fallback: the procedural and proxy sets keep the grasp sets that every training result so far
    was measured with."""
    # Denser sets draw from proportionally more candidates, so that they are not the same pool spread thinner.
    candidates = MAX_CANDIDATES * max(1, max_grasps // MAX_GRASPS)
    poses = sample_grasps(obj, max_grasps=max_grasps, max_candidates=candidates).poses
    if fingertip_fallback and len(poses) == 0:
        poses = sample_grasps(obj, max_grasps=max_grasps, max_candidates=candidates, fingertips=True).poses
    return poses


def _padded(grasps: np.ndarray, max_grasps: int) -> dict[str, np.ndarray]:
    """One object's grasps (n, 4, 4) as grasp_poses (max_grasps, 4, 4) float32 padded with the identity and
    grasp_valid (max_grasps,)."""
    poses = np.tile(np.eye(4, dtype=np.float32), (max_grasps, 1, 1))
    poses[: len(grasps)] = grasps
    return {"grasp_poses": poses, "grasp_valid": np.arange(max_grasps) < len(grasps)}


def compute_grasps(objects: tuple[ObjectSpec, ...], workers: int | None = None, max_grasps: int = MAX_GRASPS,
                   on_object: Callable[[int, dict[str, np.ndarray]], None] | None = None,
                   fingertip_fallback: bool = False) -> dict[str, np.ndarray]:
    """Grasp sets of all objects, padded to `max_grasps` (in parallel over processes, with progress lines;
    `fingertip_fallback` as in `_grasps_of`); `on_object(i, arrays)` sees each object's padded arrays as soon as they
    are computed."""
    rows = [None] * len(objects)
    grasps_of = functools.partial(_grasps_of, max_grasps=max_grasps, fingertip_fallback=fingertip_fallback)
    for i, grasps in parallel_map(grasps_of, objects, "grasp sets", workers):
        rows[i] = _padded(grasps, max_grasps)
        if on_object is not None:
            on_object(i, rows[i])
    if not rows:
        return {"grasp_poses": np.zeros((0, max_grasps, 4, 4), np.float32),
                "grasp_valid": np.zeros((0, max_grasps), bool)}
    return {k: np.stack([r[k] for r in rows]) for k in ("grasp_poses", "grasp_valid")}


def _set_grasps(name: str, scale: float | None, count: int, seed: int, max_grasps: int
                ) -> tuple[tuple[ObjectSpec, ...], dict[str, np.ndarray], list[tuple[str, str]]]:
    """One component's objects, padded grasp arrays and refused meshes (name, reason): a procedural or proxy
    set's from its set file, a mesh path's from each file's own entry (computing only the missing ones)."""
    suffix = "" if max_grasps == MAX_GRASPS else f"-g{max_grasps}"
    if name in ("train", "ycb"):
        objects = _one_set(name, scale, count, seed)
        key = recipe_key(name, scale, count, seed)
        return objects, cached_arrays(f"{key}-grasps{suffix}",
                                      lambda: compute_grasps(objects, max_grasps=max_grasps)), []
    entries, refused = _mesh_entries(name, scale)
    keys = [f"{k}-grasps{suffix}" for k, _ in entries]
    rows = [_read_npz(k) for k in keys]
    missing = [i for i, r in enumerate(rows) if r is None]

    def store(j: int, arrays: dict[str, np.ndarray]) -> None:
        rows[missing[j]] = arrays
        _write_npz(keys[missing[j]], arrays)

    compute_grasps(tuple(entries[i][1] for i in missing), max_grasps=max_grasps, on_object=store,
                   fingertip_fallback=True)
    objects = tuple(obj for _, obj in entries)
    return objects, {k: np.stack([r[k] for r in rows]) for k in ("grasp_poses", "grasp_valid")}, refused


def load(name: str, scale: float | None = None, count: int = TRAIN_COUNT, seed: int = 0,
         max_grasps: int = MAX_GRASPS) -> ObjectLibrary:
    """The object set `name` (see `object_set`) with its grasp sets of at most `max_grasps` (half of them the
    other half's half-turned twins), computed on first use and cached.

    Logs the grasp count of every object. Objects without a single grasp are left out of the library's objects
    (neither the expert nor the training protocol can use them) and listed in `ObjectLibrary.without_grasps`; a
    set in which no object has a grasp is an error. Their names are logged at debug level only: what becomes of
    them is the caller's to say, once (training leaves them out, the expert gate counts them as failures).
    """
    objects, poses, valid, refused = (), [], [], []
    for part in components(name, scale):
        objs, arrays, left_out = _set_grasps(part, scale, count, seed, max_grasps)
        refused += left_out
        objects += objs
        poses.append(arrays["grasp_poses"])
        valid.append(arrays["grasp_valid"])
    _check_unique(name, objects)
    poses, valid = np.concatenate(poses), np.concatenate(valid)
    counts = valid.sum(axis=1)
    for obj, n in zip(objects, counts):
        log.info("grasps %-32s %3d", obj.name, n)
    keep = counts > 0
    dropped = tuple(o.name for o, k in zip(objects, keep) if not k)
    if dropped:
        log.debug("%d of %d objects have no collision-free grasp, not in the library's objects: %s", len(dropped),
                  len(objects), listed(dropped))
    if not keep.any():
        raise ValueError(f"objects {name!r}: no object has a collision-free grasp")
    log.info("%s: %d objects, %d grasps (min %d, median %d per object)", name, int(keep.sum()),
             int(counts.sum()), int(counts[keep].min()), int(np.median(counts[keep])))
    return ObjectLibrary(tuple(o for o, k in zip(objects, keep) if k), poses[keep], valid[keep], dropped,
                         tuple(refused))
