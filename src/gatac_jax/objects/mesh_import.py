"""Import of user meshes (OBJ/STL/PLY/GLB, a file or a folder) as target objects.

Each file is loaded with trimesh, validated (finite, non-degenerate, watertight or repairable), scaled to metres by
an explicit `scale`, centred on its bounding box, and split into at most `MAX_PARTS` convex parts: a file that is
already a union of separate closed convex pieces (V-HACD's output) keeps them, merged greedily down to
`MAX_PARTS` (`merge_pieces`), and need not be watertight as a whole; others go to CoACD when the optional
`decomposition` extra is installed, else become their convex hull (with a warning). The parts become MJX mesh geoms
(hulls capped at `MAX_HULL_VERTICES`, as MJX's convex collider needs, `mjx_notes.md` §4.1). Any problem raises
`MeshImportError` whose one-line message names the file and the problem.
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
import scipy.spatial
import trimesh

from gatac_jax.sim.object_spec import ObjectSpec, Part

MESH_SUFFIXES = (".obj", ".stl", ".ply", ".glb", ".gltf")
MAX_HULL_VERTICES = 32
MAX_PARTS = 8  # convex pieces per object: each is a mesh slot, which costs in every env of a batch
# Part of every cached import's key (`library.mesh_key`): raise it when a change here changes what a file imports
# as, so that no cache serves the old result. 2: unions of convex pieces keep them (issue 23). 3: the library
# places each mesh in a pose it rests in, and gives low ones fingertip grasps (`library._import`). 4: with its
# centre of mass at least `resting.STABILITY_MARGIN` inside its support.
IMPORT_VERSION = 4
MIN_EXTENT, MAX_EXTENT = 0.01, 0.5  # m: what a table-top gripper can sensibly grasp
DEFAULT_DENSITY = 400.0  # kg/m^3

log = logging.getLogger(__name__)


class MeshImportError(ValueError):
    """A mesh file that cannot become an object; the message is one line naming the file."""


def mesh_files(path: str | Path) -> list[Path]:
    """The mesh files at `path` (a file, or every mesh file in a folder, sorted)."""
    path = Path(path)
    if path.is_dir():
        files = sorted(p for p in path.iterdir() if p.suffix.lower() in MESH_SUFFIXES)
        if not files:
            raise MeshImportError(f"{path}: folder holds no mesh file ({', '.join(MESH_SUFFIXES)})")
        return files
    if not path.exists():
        raise MeshImportError(f"{path}: no such file or folder")
    if path.suffix.lower() not in MESH_SUFFIXES:
        raise MeshImportError(f"{path}: unsupported suffix {path.suffix!r} (use {', '.join(MESH_SUFFIXES)})")
    return [path]


def load_mesh(path: Path, scale: float) -> trimesh.Trimesh:
    """Loads, validates, repairs and scales one file; the result is watertight, in metres, origin at the centre of
    its bounding box (in z too: `ObjectSpec.rest_height` then lifts the object's lowest point onto the table)."""
    if not np.isfinite(scale) or scale <= 0:
        raise MeshImportError(f"{path}: scale must be a positive number, got {scale}")
    try:
        # Unprocessed: trimesh's processing drops non-finite vertices, and the faces using them, without a word.
        mesh = trimesh.load(str(path), force="mesh", process=False)
    except Exception as err:  # trimesh raises many kinds; all mean "unreadable"
        raise MeshImportError(f"{path}: cannot be read as a mesh ({type(err).__name__}: {err})".splitlines()[0]) from None
    if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
        raise MeshImportError(f"{path}: contains no triangles")
    finite = np.isfinite(mesh.vertices).all(axis=1)
    if not finite.all():
        raise MeshImportError(f"{path}: {np.sum(~finite)} of {len(finite)} vertices are not finite (NaN or inf)")
    mesh.process()  # what process=True would have done: merge duplicate vertices
    mesh.remove_unreferenced_vertices()
    mesh.update_faces(mesh.nondegenerate_faces())
    if len(mesh.faces) < 4:
        raise MeshImportError(f"{path}: degenerate (fewer than 4 non-degenerate triangles)")
    pieces = convex_pieces(mesh)  # a union of closed convex pieces need not be watertight as a whole
    if not mesh.is_watertight and pieces is None:
        try:  # fills triangle and quad holes only (use_fan=False): a larger hole's fan may cut through the shape
            trimesh.repair.fill_holes(mesh)
        except ImportError as err:  # trimesh finds the holes with networkx, a dependency that may be missing
            raise MeshImportError(f"{path}: not watertight, and filling its holes needs networkx ({err})") from None
        trimesh.repair.fix_normals(mesh)
        if not mesh.is_watertight:
            raise MeshImportError(f"{path}: not watertight and hole filling could not close it")
    mesh.apply_scale(scale)
    size = float(np.max(mesh.extents))
    if not MIN_EXTENT <= size <= MAX_EXTENT:
        raise MeshImportError(f"{path}: {size:.4g} m across after scale {scale}; expected {MIN_EXTENT}-{MAX_EXTENT} "
                              "m (pass the --scale that converts its units to metres)")
    if abs(volume(mesh)) < 1e-9 or np.min(mesh.extents) < 1e-4:
        raise MeshImportError(f"{path}: degenerate (no volume after scaling)")
    if pieces is None and mesh.volume < 0:
        mesh.invert()
    low, high = mesh.bounds
    mesh.apply_translation([-(low[0] + high[0]) / 2, -(low[1] + high[1]) / 2, -(low[2] + high[2]) / 2])
    return mesh


def convex_pieces(mesh: trimesh.Trimesh) -> list[trimesh.Trimesh] | None:
    """The separate pieces of `mesh` if it has at least 2 and each is a closed convex surface (a union of convex
    pieces, as V-HACD writes them; they may touch or share faces, so the union need not be watertight), else
    None."""
    pieces = mesh.split(only_watertight=False, repair=False)
    if len(pieces) < 2 or not all(p.is_watertight and p.is_convex for p in pieces):
        return None
    return list(pieces)


def volume(mesh: trimesh.Trimesh) -> float:
    """The mesh's volume (m^3 after scaling): a union of convex pieces' is the sum of theirs (overlaps counted
    twice, as for an object's parts, `ObjectSpec.density`)."""
    pieces = convex_pieces(mesh)
    return float(mesh.volume) if pieces is None else float(sum(p.volume for p in pieces))


def merge_pieces(pieces: list[np.ndarray], max_parts: int) -> list[np.ndarray]:
    """Vertex arrays (n, 3) of convex pieces merged greedily down to `max_parts`: each step replaces the pair
    whose merged convex hull adds the least volume to the two pieces by that hull. A pair's cost is computed once
    and only the new piece's pairs after a merge, so 127 pieces take ~16 000 small hulls."""
    pieces = [np.asarray(p, np.float64) for p in pieces]
    vol = [float(scipy.spatial.ConvexHull(p).volume) for p in pieces]
    alive = set(range(len(pieces)))

    def cost(i: int, j: int) -> float:
        return float(scipy.spatial.ConvexHull(np.concatenate([pieces[i], pieces[j]])).volume) - vol[i] - vol[j]

    costs = {(i, j): cost(i, j) for i in alive for j in alive if i < j}
    while len(alive) > max_parts:
        i, j = min(costs, key=costs.get)
        merged = np.concatenate([pieces[i], pieces[j]])
        pieces.append(merged[scipy.spatial.ConvexHull(merged).vertices])
        vol.append(float(scipy.spatial.ConvexHull(pieces[-1]).volume))
        alive -= {i, j}
        costs = {k: c for k, c in costs.items() if i not in k and j not in k}
        new = len(pieces) - 1
        costs.update({(k, new): cost(k, new) for k in alive})
        alive.add(new)
    return [pieces[k] for k in sorted(alive)]


def convex_parts(mesh: trimesh.Trimesh, path: Path, max_parts: int = MAX_PARTS) -> list[np.ndarray]:
    """Vertex arrays of convex pieces whose union approximates `mesh`. A file that already is a union of separate
    convex pieces (what V-HACD writes, e.g. pybullet's random_urdfs) keeps its pieces, merged down to `max_parts`
    by `merge_pieces` where it has more; otherwise CoACD decomposes it if installed, else its convex hull is
    used."""
    pieces = convex_pieces(mesh)
    if pieces is not None:
        return merge_pieces([np.asarray(p.vertices) for p in pieces], max_parts)
    try:
        import coacd
    except ImportError:
        log.warning("%s: coacd is not installed (pip install 'gatac-jax[decomposition]'); using its convex hull, "
                    "which fills every concavity", path)
        return [np.asarray(mesh.convex_hull.vertices)]
    coacd.set_log_level("error")
    pieces = coacd.run_coacd(coacd.Mesh(mesh.vertices, mesh.faces), threshold=0.05, max_convex_hull=max_parts,
                             seed=0)
    return [np.asarray(v) for v, _ in pieces if len(v) >= 4]


def limit_vertices(vertices: np.ndarray) -> np.ndarray:
    """A hull with at most MAX_HULL_VERTICES vertices: the hull's vertices, thinned by farthest-point sampling."""
    hull = trimesh.convex.convex_hull(vertices).vertices
    if len(hull) <= MAX_HULL_VERTICES:
        return np.asarray(hull)
    chosen = [int(np.argmax(np.linalg.norm(hull - hull.mean(0), axis=-1)))]
    dist = np.linalg.norm(hull - hull[chosen[0]], axis=-1)
    while len(chosen) < MAX_HULL_VERTICES:
        chosen.append(int(np.argmax(dist)))
        dist = np.minimum(dist, np.linalg.norm(hull - hull[chosen[-1]], axis=-1))
    return np.asarray(hull[chosen])


def import_object(path: str | Path, scale: float, density: float = DEFAULT_DENSITY,
                  friction: float = 1.0) -> ObjectSpec:
    """One mesh file as an object made of convex mesh parts (mass from its volume at `density` kg/m^3)."""
    path = Path(path)
    mesh = load_mesh(path, scale)
    parts = tuple(Part("mesh", vertices=tuple(map(tuple, limit_vertices(v).astype(float))))
                  for v in convex_parts(mesh, path))
    if not parts:
        raise MeshImportError(f"{path}: convex decomposition returned no usable piece")
    mass = float(np.clip(volume(mesh) * density, 0.01, 2.0))
    return ObjectSpec(path.stem, parts, mass, friction)


def import_objects(path: str | Path, scale: float) -> tuple[ObjectSpec, ...]:
    """Every mesh file at `path` (file or folder) as an object."""
    return tuple(import_object(p, scale) for p in mesh_files(path))
