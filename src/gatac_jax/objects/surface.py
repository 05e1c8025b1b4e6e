"""Object surfaces as trimesh meshes, and surface samples (points + outward normals) for grasp planning and tests."""

from __future__ import annotations

import numpy as np
import scipy.spatial
import trimesh

from gatac_jax.sim.object_spec import ObjectSpec, Part, quat_to_matrix


def part_mesh(part: Part) -> trimesh.Trimesh:
    """The part's surface in the object frame (capsules and spheres as fine triangulations)."""
    if part.kind == "box":
        mesh = trimesh.creation.box(extents=2.0 * np.asarray(part.size))
    elif part.kind == "capsule":
        mesh = trimesh.creation.capsule(height=2.0 * part.size[1], radius=part.size[0], count=[24, 24])
    elif part.kind == "sphere":
        mesh = trimesh.creation.icosphere(subdivisions=3, radius=part.size[0])
    else:
        mesh = trimesh.convex.convex_hull(np.asarray(part.vertices))
    transform = np.eye(4)
    transform[:3, :3] = quat_to_matrix(np.asarray(part.quat, dtype=np.float64))
    transform[:3, 3] = part.pos
    return mesh.apply_transform(transform)


def object_mesh(obj: ObjectSpec) -> trimesh.Trimesh:
    """All parts' surfaces in one mesh (overlapping parts keep their inner faces; see `sample_surface`)."""
    return trimesh.util.concatenate([part_mesh(p) for p in obj.parts])


def signed_distance_to_part(part: Part, points: np.ndarray) -> np.ndarray:
    """Signed distance (m, negative inside) of object-frame `points` (N, 3) to one part (exact for primitives)."""
    rot = quat_to_matrix(np.asarray(part.quat, dtype=np.float64))
    local = (points - np.asarray(part.pos)) @ rot  # into the part frame
    s = np.asarray(part.size)
    if part.kind == "box":
        q = np.abs(local) - s
        return np.linalg.norm(np.maximum(q, 0.0), axis=-1) + np.minimum(np.max(q, axis=-1), 0.0)
    if part.kind == "capsule":
        z = np.clip(local[:, 2], -s[1], s[1])
        return np.linalg.norm(local - np.stack([0 * z, 0 * z, z], -1), axis=-1) - s[0]
    if part.kind == "sphere":
        return np.linalg.norm(local, axis=-1) - s[0]
    # Convex mesh: the largest face-plane distance (exact inside and near faces; a lower bound near edges/corners).
    planes = scipy.spatial.ConvexHull(np.asarray(part.vertices)).equations  # (F, 4): unit normal, offset
    return np.max(local @ planes[:, :3].T + planes[:, 3], axis=-1)


def signed_distance(obj: ObjectSpec, points: np.ndarray) -> np.ndarray:
    """Signed distance (m, negative inside) of object-frame `points` (N, 3) to the union of the parts."""
    return np.min(np.stack([signed_distance_to_part(p, points) for p in obj.parts]), axis=0)


def sample_surface(obj: ObjectSpec, count: int, rng: np.random.Generator,
                   tolerance: float = 1e-3) -> tuple[np.ndarray, np.ndarray]:
    """About `count` points on the outer surface of the union, area-uniform, with outward unit normals.

    Points of a part's surface that lie more than `tolerance` inside another part are dropped, so fewer than
    `count` may come back (the tolerance covers the triangulation of round parts, whose chords lie up to 0.3 mm
    inside the exact surface).
    Returns (points (M, 3) m, normals (M, 3)) in the object frame.
    """
    mesh = object_mesh(obj)
    points, faces = trimesh.sample.sample_surface(mesh, count, seed=int(rng.integers(2**31)))
    normals = mesh.face_normals[faces]
    outer = signed_distance(obj, points) > -tolerance
    return np.asarray(points[outer]), np.asarray(normals[outer])


def extent(obj: ObjectSpec) -> np.ndarray:
    """Axis-aligned size (x, y, z) of the object in its frame, m."""
    return np.ptp(object_mesh(obj).vertices, axis=0)
