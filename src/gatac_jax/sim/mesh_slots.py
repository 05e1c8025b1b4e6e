"""Convex mesh geoms whose hull varies per environment: MJX's hull data, padded to common counts, and rays at them.

MJX-JAX collides a mesh geom through `mjx.Model._impl.mesh_convex[dataid]`: jax arrays `vert` (V, 3), `face`
(F, P, 3) (each face a polygon of P vertex positions), `face_normal` (F, 3), `edge` (E, 2) vertex indices and
`edge_face_normal` (E, 2, 3), all in the geom frame (`mjx/_src/mesh.py::convex`, `collision_convex.py`). Their
shapes and the geom's `geom_dataid` are static, their values are not: a mesh *slot* may hold a different hull in
each env of a vmapped batch if every hull it may hold is padded to the same (V, F, P, E). Padding repeats entries
that already exist (vertex 0, face 0, edge 0, and within a face its last vertex, as MJX itself pads faces), each
appended after the originals: maxima, minima and supports are unchanged, and `argmax` / `argmin`, which return the
first of equal values, still pick the original entry (checked in docs/environment.md, "Mesh slots").

`mjx.ray` cannot follow a slot: it reads `mesh_vert` and `mesh_face`, static numpy fields of the model, so it
would see the placeholder compiled into the scene. `cast` casts rays at the slots' per-env hulls instead (the
camera leaves the slots out of `mjx.ray` by their geom group). A ray against a convex polytope needs no
triangles: it enters through the last front-facing face plane and leaves through the first back-facing one.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import mjx
from mujoco.mjx._src import mesh as mjx_mesh  # the hull processing put_model applies; no public equivalent
from mujoco.mjx._src.types import ConvexMesh

MESH_SLOT_GROUP = 2  # geom group of mesh slots: outside the camera's mjx.ray groups (sim/camera.py)


@dataclasses.dataclass(frozen=True)
class Hull:
    """One convex mesh as MJX collides it (numpy, geom frame, m): vert (V, 3), face (F, P, 3), face_normal (F, 3)
    outward unit normals, edge (E, 2) int vertex indices, edge_face_normal (E, 2, 3) the normals of its faces."""

    vert: np.ndarray
    face: np.ndarray
    face_normal: np.ndarray
    edge: np.ndarray
    edge_face_normal: np.ndarray

    @property
    def counts(self) -> tuple[int, int, int, int]:
        """(V, F, P, E)."""
        return (len(self.vert), self.face.shape[0], self.face.shape[1], len(self.edge))


def hull_of(model: mujoco.MjModel, geom: int) -> Hull:
    """The hull MJX's `put_model` builds for mesh geom `geom` of a compiled `model` (same vertices, merged coplanar
    faces and edges), as numpy arrays."""
    c = mjx_mesh.convex(model, int(model.geom_dataid[geom]))
    return Hull(np.asarray(c.vert, np.float64), np.asarray(c.face, np.float64), np.asarray(c.face_normal, np.float64),
                np.asarray(c.edge, np.int32), np.asarray(c.edge_face_normal, np.float64))


def common_counts(hulls: Sequence[Hull]) -> tuple[int, int, int, int]:
    """The smallest (V, F, P, E) that every hull in `hulls` fits."""
    return tuple(int(max(h.counts[i] for h in hulls)) for i in range(4))


def pad(hull: Hull, counts: tuple[int, int, int, int]) -> Hull:
    """`hull` padded to `counts` = (V, F, P, E) by repeating entries it has (see the module docstring)."""
    v, f, p, e = counts
    if any(n < have for n, have in zip(counts, hull.counts)):
        raise ValueError(f"hull of counts {hull.counts} does not fit the padded counts {counts}")

    def repeat_first(x: np.ndarray, n: int) -> np.ndarray:
        return np.concatenate([x, np.repeat(x[:1], n - len(x), axis=0)])

    face = np.pad(hull.face, ((0, 0), (0, p - hull.face.shape[1]), (0, 0)), mode="edge")
    return Hull(repeat_first(hull.vert, v), repeat_first(face, f), repeat_first(hull.face_normal, f),
                repeat_first(hull.edge, e), repeat_first(hull.edge_face_normal, e))


def to_convex_mesh(vert, face, face_normal, edge, edge_face_normal) -> ConvexMesh:
    """The `mjx.Model._impl.mesh_convex` entry for one hull (jax arrays, possibly traced)."""
    return ConvexMesh(vert=vert, face=face, face_normal=face_normal, edge=edge, edge_face_normal=edge_face_normal)


def ray_convex(plane_point: jax.Array, plane_normal: jax.Array, pnt: jax.Array, vec: jax.Array) -> jax.Array:
    """Ray parameter t >= 0 of the first surface point of a convex polytope on pnt + t vec, inf on a miss.

    plane_point (F, 3) and plane_normal (F, 3): a point and the outward normal of each face, in the frame of pnt
    and vec (3,). From inside the polytope the hit is where the ray leaves it, as `mjx.ray` reports for a mesh.
    """
    denom = plane_normal @ vec  # < 0: the ray enters this face's half-space, > 0: it leaves it
    num = jnp.sum(plane_normal * (plane_point - pnt), axis=-1)  # >= 0: pnt is inside this face's half-space
    t = num / jnp.where(denom == 0, 1.0, denom)
    t_enter = jnp.max(jnp.where(denom < 0, t, -jnp.inf))
    t_exit = jnp.min(jnp.where(denom > 0, t, jnp.inf))
    parallel_outside = jnp.any((denom == 0) & (num < 0))
    hit = (t_enter <= t_exit) & (t_exit >= 0) & ~parallel_outside
    return jnp.where(hit, jnp.where(t_enter >= 0, t_enter, t_exit), jnp.inf)


def cast(model: mjx.Model, data: mjx.Data, geoms: Sequence[int], pnt: jax.Array, vec: jax.Array
         ) -> tuple[jax.Array, jax.Array]:
    """`mjx.ray` restricted to the mesh slots `geoms`, reading each slot's hull from `model` (per env under vmap).

    pnt, vec (3,) world; returns (dist, geom): the ray parameter of the first hit and its geom id, or (-1, -1) for
    no hit. Like `mjx.ray`, geoms with rgba alpha 0 (unused slots) are invisible.
    """
    dists = []
    for g in geoms:
        hull = model._impl.mesh_convex[int(model.geom_dataid[g])]
        rot, pos = data.geom_xmat[g], data.geom_xpos[g]
        d = ray_convex(hull.face[:, 0], hull.face_normal, rot.T @ (pnt - pos), rot.T @ vec)
        dists.append(jnp.where(model.geom_rgba[g, 3] == 0, jnp.inf, d))
    dists = jnp.stack(dists)
    best = jnp.argmin(dists)
    miss = jnp.isinf(dists[best])
    return jnp.where(miss, -1.0, dists[best]), jnp.where(miss, -1, jnp.asarray(geoms)[best])
