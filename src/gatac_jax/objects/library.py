"""Named object sets ("train", "ycb", a mesh path) with an on-disk cache of everything costly to build.

The cache file of a set holds its object specs and their grasp sets (`expert/grasps.py`); it is keyed by the set's
recipe and `CACHE_VERSION`, written atomically (a temporary file renamed into place), and rebuilt when missing or
unreadable. The folder is `$GATAC_JAX_CACHE/objects` (default `~/.cache/gatac_jax/objects`).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

from gatac_jax.objects import procedural, ycb
from gatac_jax.objects.mesh_import import import_objects
from gatac_jax.sim.objects import ObjectSpec, Part

CACHE_VERSION = 1
TRAIN_COUNT = 500


def cache_dir() -> Path:
    root = Path(os.environ.get("GATAC_JAX_CACHE", Path.home() / ".cache" / "gatac_jax"))
    return root / "objects"


def spec_to_json(obj: ObjectSpec) -> dict[str, Any]:
    return dataclasses.asdict(obj)


def spec_from_json(data: dict[str, Any]) -> ObjectSpec:
    parts = tuple(Part(p["kind"], tuple(p["size"]), tuple(p["pos"]), tuple(p["quat"]),
                       tuple(tuple(v) for v in p["vertices"])) for p in data["parts"])
    return ObjectSpec(data["name"], parts, data["mass"], data["friction"])


def cached(key: str, build: Callable[[], dict[str, Any]]) -> dict[str, Any]:
    """The JSON document cached under `key`, built by `build()` and stored atomically on a miss."""
    path = cache_dir() / f"{key}-v{CACHE_VERSION}.json"
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        pass
    doc = build()
    path.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.NamedTemporaryFile("w", dir=path.parent, suffix=".tmp", delete=False) as tmp:
        json.dump(doc, tmp)
    os.replace(tmp.name, path)
    return doc


def object_set(name: str, scale: float | None = None, count: int = TRAIN_COUNT, seed: int = 0
               ) -> tuple[ObjectSpec, ...]:
    """`"train"` (the procedural distribution: `count` shapes from `seed`), `"ycb"` (the 9 proxies), or a path to a
    mesh file or folder (which needs `scale`, the factor to metres)."""
    if name == "train":
        return procedural.generate(count, seed)
    if name == "ycb":
        return ycb.proxies()
    if scale is None:
        raise ValueError(f"objects {name!r}: a mesh path needs an explicit scale to metres (--scale)")
    return import_objects(name, scale)


def recipe_key(name: str, scale: float | None, count: int, seed: int) -> str:
    """A short cache key naming the set and hashing its recipe (a path's key covers the files' contents)."""
    if name in ("train", "ycb"):
        return f"{name}-n{count}-s{seed}" if name == "train" else "ycb"
    digest = hashlib.sha256(f"{scale}".encode())
    from gatac_jax.objects.mesh_import import mesh_files
    for f in mesh_files(name):
        digest.update(f.name.encode())
        digest.update(f.read_bytes())
    return f"mesh-{digest.hexdigest()[:16]}"
