"""Named object sets ("train", "ycb", a mesh path) with an on-disk cache of everything costly to build.

The cache file of a set holds its object specs and their grasp sets (`grasps.py`); it is keyed by the set's
recipe and `CACHE_VERSION`, written atomically (a temporary file renamed into place), and rebuilt when missing or
unreadable. The folder is `$GATAC_JAX_CACHE/objects` (default `~/.cache/gatac_jax/objects`).
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import io
import json
import logging
import multiprocessing
import os
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from gatac_jax.jax_setup import cache_root
from gatac_jax.objects import procedural, ycb
from gatac_jax.objects.grasps import MAX_CANDIDATES, sample_grasps
from gatac_jax.objects.mesh_import import import_objects, mesh_files
from gatac_jax.sim.object_spec import ObjectSpec, Part

log = logging.getLogger(__name__)

CACHE_VERSION = 1
TRAIN_COUNT = 500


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


def cached(key: str, build: Callable[[], dict[str, Any]]) -> dict[str, Any]:
    """The JSON document cached under `key`, built by `build()` and stored atomically on a miss."""
    path = cache_dir() / f"{key}-v{CACHE_VERSION}.json"
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        pass
    doc = build()
    _write_atomically(path, json.dumps(doc).encode())
    return doc


def cached_arrays(key: str, build: Callable[[], dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
    """Like `cached`, for a dict of numpy arrays (an .npz file)."""
    path = cache_dir() / f"{key}-v{CACHE_VERSION}.npz"
    try:
        with np.load(path) as f:
            return dict(f)
    except (OSError, ValueError, EOFError):
        pass
    arrays = build()
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    _write_atomically(path, buf.getvalue())
    return arrays


def object_set(name: str, scale: float | None = None, count: int = TRAIN_COUNT, seed: int = 0
               ) -> tuple[ObjectSpec, ...]:
    """`"train"` (the procedural distribution: `count` shapes from `seed`), `"ycb"` (the 9 proxies), or a path to a
    mesh file or folder (which needs `scale`, the factor to metres)."""
    if name == "train":
        return procedural.generate(count, seed)
    if name == "ycb":
        return ycb.proxies()
    if not Path(name).exists():  # before the scale: a misspelt "ycb" is not a mesh without --scale
        raise ValueError(f"objects {name!r}: not train, ycb or an existing mesh file or folder")
    if scale is None:
        raise ValueError(f"objects {name!r}: a mesh path needs an explicit scale to metres (--scale)")
    doc = cached(recipe_key(name, scale, count, seed),
                 lambda: {"objects": [spec_to_json(o) for o in import_objects(name, scale)]})
    return tuple(spec_from_json(o) for o in doc["objects"])


def recipe_key(name: str, scale: float | None, count: int, seed: int) -> str:
    """A short cache key naming the set and hashing its recipe (a path's key covers the files' contents)."""
    if name in ("train", "ycb"):
        return f"{name}-n{count}-s{seed}" if name == "train" else "ycb"
    digest = hashlib.sha256(f"{scale}".encode())
    for f in mesh_files(name):
        digest.update(f.name.encode())
        digest.update(f.read_bytes())
    return f"mesh-{digest.hexdigest()[:16]}"


MAX_GRASPS = 64


@dataclasses.dataclass(frozen=True)
class ObjectLibrary:
    """Objects with their grasp sets: grasp_poses (K, G, 4, 4) hand poses in the object frame, padded with the
    identity where grasp_valid (K, G) is False."""

    objects: tuple[ObjectSpec, ...]
    grasp_poses: np.ndarray
    grasp_valid: np.ndarray

    @property
    def names(self) -> list[str]:
        return [o.name for o in self.objects]


def _grasps_of(obj: ObjectSpec, max_grasps: int = MAX_GRASPS) -> np.ndarray:
    # Denser sets draw from proportionally more candidates, so that they are not the same pool spread thinner.
    candidates = MAX_CANDIDATES * max(1, max_grasps // MAX_GRASPS)
    return sample_grasps(obj, max_grasps=max_grasps, max_candidates=candidates).poses


def compute_grasps(objects: tuple[ObjectSpec, ...], workers: int | None = None, max_grasps: int = MAX_GRASPS
                   ) -> dict[str, np.ndarray]:
    """Grasp sets of all objects, padded to `max_grasps` (in parallel over processes)."""
    workers = workers or min(len(objects), os.cpu_count() or 1)
    grasps_of = functools.partial(_grasps_of, max_grasps=max_grasps)
    if workers > 1 and len(objects) > 4:
        with multiprocessing.get_context("spawn").Pool(workers) as pool:
            sets = pool.map(grasps_of, objects, chunksize=max(1, len(objects) // (4 * workers)))
    else:
        sets = [grasps_of(o) for o in objects]
    poses = np.tile(np.eye(4, dtype=np.float32), (len(objects), max_grasps, 1, 1))
    valid = np.zeros((len(objects), max_grasps), bool)
    for i, g in enumerate(sets):
        poses[i, : len(g)] = g
        valid[i, : len(g)] = True
    return {"grasp_poses": poses, "grasp_valid": valid}


def load(name: str, scale: float | None = None, count: int = TRAIN_COUNT, seed: int = 0,
         max_grasps: int = MAX_GRASPS) -> ObjectLibrary:
    """The object set `name` (see `object_set`) with its grasp sets of at most `max_grasps` (half of them the
    other half's half-turned twins), computed on first use and cached.

    Logs the grasp count of every object; objects without a single grasp are dropped (with a warning), since
    neither the expert nor the training protocol can use them.
    """
    objects = object_set(name, scale, count, seed)
    key = recipe_key(name, scale, count, seed)
    suffix = "" if max_grasps == MAX_GRASPS else f"-g{max_grasps}"
    arrays = cached_arrays(f"{key}-grasps{suffix}", lambda: compute_grasps(objects, max_grasps=max_grasps))
    poses, valid = arrays["grasp_poses"], arrays["grasp_valid"]
    counts = valid.sum(axis=1)
    for obj, n in zip(objects, counts):
        log.info("grasps %-32s %3d", obj.name, n)
    keep = counts > 0
    if not keep.all():
        dropped = [o.name for o, k in zip(objects, keep) if not k]
        log.warning("dropping %d objects without grasps: %s%s", len(dropped), ", ".join(dropped[:8]),
                    f" and {len(dropped) - 8} more" if len(dropped) > 8 else "")
    if not keep.any():
        raise ValueError(f"objects {name!r}: no object has a collision-free grasp")
    log.info("%s: %d objects, %d grasps (min %d, median %d per object)", name, int(keep.sum()),
             int(counts.sum()), int(counts[keep].min()), int(np.median(counts[keep])))
    return ObjectLibrary(tuple(o for o, k in zip(objects, keep) if k), poses[keep], valid[keep])
