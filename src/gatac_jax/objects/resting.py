"""How an imported mesh object rests on the table: the poses it is placed in, each one it would stay in.

An import stands a mesh on its lowest point as the file orients it (`mesh_import.load_mesh`). Most of pybullet's
random_urdfs meshes do not stay that way: their centre of mass lies outside the patch they stand on, so they tip
over at the reset, and a grasp chosen for the upright pose turns with them (docs/results.md, "How the expert fails
on the random_urdfs meshes"). `rest_poses` lists the poses an object can be placed in: the file's own, if the
object stands in it, then its stable poses in order of probability (trimesh's `compute_stable_poses`: the chance
that the object, dropped in a random orientation, comes to rest on that face of its hull). The library places each
mesh in the first of them that has a grasp (`library._import`).
"""

from __future__ import annotations

import dataclasses

import numpy as np
import scipy.spatial
import trimesh

from gatac_jax.objects.surface import part_mesh
from gatac_jax.sim.object_spec import ObjectSpec, quat_to_matrix

SUPPORT_TOLERANCE = 0.001  # m: vertices this close to the lowest one form the patch the object stands on
# m the centre of mass must lie inside the edge of that patch. With less, the object still tipped at the reset:
# of 96 random_urdfs meshes placed without a margin, 12 of the 28 whose centre of mass was under 5 mm from the
# edge moved away from the expert's grasp before it got there, against 6 of the 68 with more (2026-12-25).
STABILITY_MARGIN = 0.005
MIN_PROBABILITY = 0.02  # stable poses less likely than this are not offered (slivers of the hull)
MAX_POSES = 4  # poses offered per object, the file's own included: each costs a grasp set to try
SAME_FACE_COS = np.cos(np.radians(5.0))  # two poses whose down directions agree this well rest on the same face


def part_vertices(part) -> np.ndarray:
    """A mesh part's vertices (V, 3) in the object frame (m)."""
    return np.asarray(part.vertices) @ quat_to_matrix(np.asarray(part.quat, float)).T + np.asarray(part.pos)


def centre_of_mass(obj: ObjectSpec) -> tuple[np.ndarray, list[trimesh.Trimesh]]:
    """The volume-weighted centroid (3,) of `obj`'s convex mesh parts (uniform density, as MuJoCo derives the
    body's mass properties from its mesh geoms; object frame, m) and the parts' hulls."""
    hulls = [part_mesh(p) for p in obj.parts]
    volumes = np.array([h.volume for h in hulls])
    return (np.array([h.center_mass for h in hulls]) * volumes[:, None]).sum(0) / volumes.sum(), hulls


def support_margin(com: np.ndarray, vertices: np.ndarray, tolerance: float = SUPPORT_TOLERANCE) -> float:
    """How far (m) `com` (3,) lies inside the convex hull of the `vertices` (N, 3) within `tolerance` m of their
    lowest z, seen from above: negative outside it, -inf for a support of a point or a line."""
    low = vertices[vertices[:, 2] < vertices[:, 2].min() + tolerance][:, :2]
    try:
        hull = scipy.spatial.ConvexHull(low)
    except scipy.spatial.QhullError:
        return -np.inf
    # Each row of `equations` is (unit outward normal, offset): normal . x + offset is x's distance outside that edge.
    return float(-np.max(hull.equations[:, :2] @ com[:2] + hull.equations[:, 2]))


def margin(obj: ObjectSpec) -> float:
    """`support_margin` of `obj` (mesh parts) placed on its lowest point."""
    com, hulls = centre_of_mass(obj)
    return support_margin(com, np.concatenate([h.vertices for h in hulls]))


def stands(obj: ObjectSpec) -> bool:
    """Whether `obj`, of mesh parts, stays as placed on its lowest point: its centre of mass is at least
    `STABILITY_MARGIN` inside its support."""
    return margin(obj) >= STABILITY_MARGIN


def rotated(obj: ObjectSpec, rotation: np.ndarray) -> ObjectSpec:
    """`obj` (mesh parts) with every vertex rotated by `rotation` (3, 3) and re-centred on its bounding box, as
    an import centres a file (`ObjectSpec.rest_height` then stands its lowest point on the table)."""
    verts = [part_vertices(p) @ rotation.T for p in obj.parts]
    everything = np.concatenate(verts)
    centre = (everything.min(0) + everything.max(0)) / 2
    parts = tuple(dataclasses.replace(p, vertices=tuple(map(tuple, (v - centre).astype(float))),
                                      pos=(0.0, 0.0, 0.0), quat=(1.0, 0.0, 0.0, 0.0))
                  for p, v in zip(obj.parts, verts))
    return dataclasses.replace(obj, parts=parts)


@dataclasses.dataclass(frozen=True)
class RestPose:
    """One way to place an object: the object in that pose, and the probability of its stable pose (None for the
    file's own pose, which is offered first when the object stands in it)."""

    obj: ObjectSpec
    probability: float | None


def rest_poses(obj: ObjectSpec, max_poses: int = MAX_POSES, min_probability: float = MIN_PROBABILITY
               ) -> list[RestPose]:
    """The poses to place `obj` (mesh parts) in, best first: its own if it `stands` in it, then its stable poses
    in which it `stands`, by probability (at least `min_probability`; one per resting face), `max_poses` at most.
    Never empty: an object that stands in none of them is offered its most probable stable pose."""
    com, hulls = centre_of_mass(obj)
    vertices = np.concatenate([h.vertices for h in hulls])
    own = support_margin(com, vertices) >= STABILITY_MARGIN  # `stands`, from the hulls computed once
    poses = [RestPose(obj, None)] if own else []
    downs = [np.array([0.0, 0.0, -1.0])] if own else []
    transforms, probabilities = trimesh.poses.compute_stable_poses(trimesh.util.concatenate(hulls),
                                                                   center_mass=com)
    for transform, probability in zip(transforms, probabilities):
        if len(poses) >= max_poses or probability < min_probability:
            break
        rotation = transform[:3, :3]
        down = rotation.T @ np.array([0.0, 0.0, -1.0])  # the object-frame direction that ends up pointing down
        if any(float(down @ d) > SAME_FACE_COS for d in downs):
            continue
        # The margin is a rigid body's: rotating the centre of mass and the vertices is rotating the object.
        if support_margin(rotation @ com, vertices @ rotation.T) >= STABILITY_MARGIN:
            downs.append(down)
            poses.append(RestPose(rotated(obj, rotation), float(probability)))
    return poses or [RestPose(rotated(obj, transforms[0][:3, :3]), float(probabilities[0]))]
