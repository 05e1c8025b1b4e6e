"""Different target objects in one compiled batch: fixed part slots whose model fields vary per environment.

MJX compiles one model; its geom types and collision bits are static, but sizes, poses, colours, friction and the
object body's mass, centre of mass and inertia are plain arrays that may carry a batch axis (`mjx_notes.md` §4.2).
So a set of objects shares one *slot layout*: for each part kind (box, capsule, sphere, convex mesh) as many slots
as the object that needs most of them. Every object fills its own parts into slots of the same kind and leaves the
others unused: shrunk to 1 mm, tucked inside its first part (so nothing can touch them) and made fully transparent
(so rays skip them). `model_for(object_id)` writes one object's row into the model; under `vmap` over object ids
this gives each env its own object inside one program.

A mesh slot's hull is MJX's convex-collision data (`sim/mesh_slots.py`), jax arrays padded to the counts of the
largest hull in the set, so it too is rewritten per env; its geom frame (MuJoCo recentres a mesh on its centroid
and principal axes) comes from compiling the object alone. `mjx.ray` reads mesh vertices from static model data,
so mesh slots sit in geom group `mesh_slots.MESH_SLOT_GROUP` and the camera casts at them itself
(`mark_mesh_slots`). A single object keeps its own parts (a table of one object, compiled exactly as described).
Every slot costs collision and ray work in every env, used or not, and a mesh slot costs as much as the largest
hull, so a layout with many slots slows the whole batch.
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Sequence

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import mjx

from gatac_jax.sim import mesh_slots
from gatac_jax.sim.object_spec import ObjectSpec, Part, quat_to_matrix
from gatac_jax.sim.scene import SceneIndex, add_object_body

BATCHABLE_KINDS = ("box", "capsule", "sphere", "mesh")
UNUSED_SIZE = 1e-3  # m: half extent / radius of an unused slot
# An unused mesh slot, and the placeholder compiled into the scene: a cube of half extent UNUSED_SIZE.
UNUSED_MESH = tuple((sx * UNUSED_SIZE, sy * UNUSED_SIZE, sz * UNUSED_SIZE)
                    for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1))


def slot_layout(objects: Sequence[ObjectSpec]) -> tuple[str, ...]:
    """The static part kinds of the shared model: per kind, the largest count any object needs.

    One object keeps its own parts, in its own order.
    """
    if len(objects) == 1:
        return tuple(p.kind for p in objects[0].parts)
    return tuple(kind for kind in BATCHABLE_KINDS for _ in range(max(_count(o, kind) for o in objects)))


def template_object(objects: Sequence[ObjectSpec]) -> ObjectSpec:
    """An object with the layout's parts, compiled into the scene as the placeholder that `model_for` rewrites."""
    if len(objects) == 1:
        return objects[0]
    parts = tuple(_unused_part(kind) for kind in slot_layout(objects))
    return ObjectSpec("slots", parts, mass=1.0)


def mark_mesh_slots(mj_model: mujoco.MjModel, index: SceneIndex, num_objects: int) -> SceneIndex:
    """Moves the mesh slots of a shared model (`num_objects` > 1) into `mesh_slots.MESH_SLOT_GROUP`, in place, and
    returns `index` naming them in `mesh_slots`: `mjx.ray` would see the placeholder's static vertices, so the
    camera casts at their per-env hulls itself. A single object's meshes stay ordinary geoms."""
    if num_objects == 1:
        return index
    geoms = tuple(g for g in index.object_geoms if mj_model.geom_type[g] == mujoco.mjtGeom.mjGEOM_MESH)
    for g in geoms:
        mj_model.geom_group[g] = mesh_slots.MESH_SLOT_GROUP
    return dataclasses.replace(index, mesh_slots=geoms)


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class ObjectTable:
    """Per-object model rows for K objects in P slots (float32 arrays; index the leading axis by object id).

    geom_*: (K, P, ...) slot sizes, positions (m, object frame), wxyz quaternions, rgba, friction (slide, spin,
    roll), bounding radii (m) and local AABBs (centre, half size). body_*: (K, ...) mass (kg), COM (m), principal
    axes (wxyz), principal inertia (kg m^2), inverse weights; dof_invweight0 (K, 6); rest_height (K,) m of the
    object origin above the table when it stands upright. mesh_*: the M mesh slots' hulls padded to common counts
    (`mesh_slots.Hull`, geom frame, m): vert (K, M, V, 3), face (K, M, F, P, 3), face_normal (K, M, F, 3), edge
    (K, M, E, 2) int32, edge_face_normal (K, M, E, 2, 3); M = 0 for a layout without mesh slots.
    """

    geom_size: jax.Array
    geom_pos: jax.Array
    geom_quat: jax.Array
    geom_rgba: jax.Array
    geom_friction: jax.Array
    geom_rbound: jax.Array
    geom_aabb: jax.Array
    body_mass: jax.Array
    body_ipos: jax.Array
    body_iquat: jax.Array
    body_inertia: jax.Array
    body_invweight0: jax.Array
    dof_invweight0: jax.Array
    rest_height: jax.Array
    mesh_vert: jax.Array
    mesh_face: jax.Array
    mesh_face_normal: jax.Array
    mesh_edge: jax.Array
    mesh_edge_face_normal: jax.Array

    @property
    def num_objects(self) -> int:
        return int(self.body_mass.shape[0])


def build_table(objects: Sequence[ObjectSpec], rgba: tuple[float, float, float, float] = (0.85, 0.35, 0.2, 1.0)
                ) -> ObjectTable:
    """Packs `objects` into the rows of their shared slot layout (see the module docstring)."""
    layout = slot_layout(objects)
    alone = [compile_alone(obj) for obj in objects]
    hulls = [_slot_hulls(obj, model, layout) for obj, model in zip(objects, alone)]
    flat = [h for obj_hulls in hulls for h in obj_hulls]
    counts = mesh_slots.common_counts(flat) if flat else (0, 0, 0, 0)
    rows = [_object_row(obj, model, layout, rgba) | _mesh_rows(h, counts)
            for obj, model, h in zip(objects, alone, hulls)]
    return ObjectTable(**{name: jnp.asarray(np.stack([r[name] for r in rows]),
                                            jnp.int32 if name == "mesh_edge" else jnp.float32) for name in rows[0]})


def model_for(model: mjx.Model, table: ObjectTable, object_geoms: tuple[int, ...], object_body: int,
              object_dof: int, object_id: jax.Array) -> mjx.Model:
    """`model` with the object slots and body set to row `object_id` of `table` (traceable; vmap over ids)."""
    if table.num_objects == 1:
        return model  # compiled from the object itself: already exact
    g = jnp.asarray(object_geoms)
    row = jax.tree.map(lambda x: x[object_id], table)
    dofs = slice(object_dof, object_dof + 6)
    # Mesh slots come last in the layout, so in geom order they are slots 0..M-1 of the table's mesh_* rows.
    meshes = [g for g in object_geoms if model.geom_type[g] == mujoco.mjtGeom.mjGEOM_MESH]
    convex = list(model._impl.mesh_convex)
    for j, geom in enumerate(meshes):
        convex[int(model.geom_dataid[geom])] = mesh_slots.to_convex_mesh(
            row.mesh_vert[j], row.mesh_face[j], row.mesh_face_normal[j], row.mesh_edge[j],
            row.mesh_edge_face_normal[j])
    extra = {"_impl.mesh_convex": tuple(convex)} if meshes else {}
    return model.tree_replace(extra | {
        "geom_size": model.geom_size.at[g].set(row.geom_size),
        "geom_pos": model.geom_pos.at[g].set(row.geom_pos),
        "geom_quat": model.geom_quat.at[g].set(row.geom_quat),
        "geom_rgba": model.geom_rgba.at[g].set(row.geom_rgba),
        "geom_friction": model.geom_friction.at[g].set(row.geom_friction),
        "geom_rbound": model.geom_rbound.at[g].set(row.geom_rbound),
        "geom_aabb": model.geom_aabb.at[g].set(row.geom_aabb),
        "body_mass": model.body_mass.at[object_body].set(row.body_mass),
        "body_subtreemass": model.body_subtreemass.at[object_body].set(row.body_mass),
        "body_ipos": model.body_ipos.at[object_body].set(row.body_ipos),
        "body_iquat": model.body_iquat.at[object_body].set(row.body_iquat),
        "body_inertia": model.body_inertia.at[object_body].set(row.body_inertia),
        "body_invweight0": model.body_invweight0.at[object_body].set(row.body_invweight0),
        "dof_invweight0": model.dof_invweight0.at[dofs].set(row.dof_invweight0),
    })


def _count(obj: ObjectSpec, kind: str) -> int:
    return sum(p.kind == kind for p in obj.parts)


def _unused_size(kind: str) -> tuple[float, float, float]:
    return {"box": (UNUSED_SIZE,) * 3, "capsule": (UNUSED_SIZE, UNUSED_SIZE, 0.0)}.get(kind, (UNUSED_SIZE, 0.0, 0.0))


def _unused_part(kind: str, pos: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> Part:
    if kind == "mesh":
        return Part("mesh", pos=pos, vertices=UNUSED_MESH)
    return Part(kind, _unused_size(kind), pos=pos)


def _rbound_and_aabb(part: Part) -> tuple[float, np.ndarray]:
    """Bounding-sphere radius (m) and local AABB (centre, half size) of a primitive part, as MuJoCo defines them."""
    s = np.asarray(part.size, dtype=np.float64)
    if part.kind == "box":
        half, rbound = s, float(np.linalg.norm(s))
    elif part.kind == "capsule":
        half, rbound = np.array([s[0], s[0], s[0] + s[1]]), float(s[0] + s[1])
    else:  # sphere
        half, rbound = np.full(3, s[0]), float(s[0])
    return rbound, np.concatenate([np.zeros(3), half])


def _anchor(obj: ObjectSpec) -> tuple[float, float, float]:
    """Where unused slots hide: the centre of the first part (for a mesh, its vertices' mean, inside its hull;
    a mesh part's own origin may lie outside it)."""
    first = obj.parts[0]
    if first.kind != "mesh":
        return first.pos
    centre = np.asarray(first.pos) + quat_to_matrix(np.asarray(first.quat)) @ np.mean(first.vertices, axis=0)
    return tuple(float(c) for c in centre)


def assign_slots(obj: ObjectSpec, layout: tuple[str, ...]) -> list[int | None]:
    """For each slot of `layout`, the index of the part of `obj` it holds (parts fill slots of their kind in
    order), or None for an unused slot."""
    free = {kind: [i for i, k in enumerate(layout) if k == kind] for kind in set(layout)}
    slots: list[int | None] = [None] * len(layout)
    for i, part in enumerate(obj.parts):
        slots[free[part.kind].pop(0)] = i
    return slots


def _object_row(obj: ObjectSpec, alone: mujoco.MjModel, layout: tuple[str, ...], rgba) -> dict[str, np.ndarray]:
    """One object's slot values, with mass properties computed by MuJoCo from its parts. A mesh part's geom frame,
    size and bounds are MuJoCo's from `alone` (the object compiled by itself), where its hull was recentred."""
    inertial = _mass_properties(alone)
    anchor = _anchor(obj)
    row = {k: [] for k in ("geom_size", "geom_pos", "geom_quat", "geom_rgba", "geom_friction", "geom_rbound",
                           "geom_aabb")}
    for kind, index in zip(layout, assign_slots(obj, layout)):
        used = index is not None
        if kind == "mesh":
            model, geom = (alone, index) if used else (_unused_mesh_model(), 0)
            offset = np.zeros(3) if used else np.asarray(anchor)
            size, pos, quat = model.geom_size[geom], model.geom_pos[geom] + offset, model.geom_quat[geom]
            rbound, aabb = float(model.geom_rbound[geom]), model.geom_aabb[geom]
        else:
            part = obj.parts[index] if used else _unused_part(kind, pos=anchor)
            size, pos, quat = part.size, part.pos, part.quat
            rbound, aabb = _rbound_and_aabb(part)
        row["geom_size"].append(size)
        row["geom_pos"].append(pos)
        row["geom_quat"].append(quat)
        row["geom_rgba"].append(tuple(rgba[:3]) + ((rgba[3],) if used else (0.0,)))
        row["geom_friction"].append((obj.friction, 0.005, 0.0001))
        row["geom_rbound"].append(rbound)
        row["geom_aabb"].append(aabb)
    out = {k: np.asarray(v, dtype=np.float64) for k, v in row.items()}
    out.update(inertial)
    out["rest_height"] = np.asarray(obj.rest_height)
    return out


def _slot_hulls(obj: ObjectSpec, alone: mujoco.MjModel, layout: tuple[str, ...]) -> list[mesh_slots.Hull]:
    """The hulls of `obj`'s mesh slots, in slot order (the unused-mesh cube where it has no part for a slot)."""
    return [mesh_slots.hull_of(alone, index) if index is not None else _unused_hull()
            for kind, index in zip(layout, assign_slots(obj, layout)) if kind == "mesh"]


def _mesh_rows(hulls: list[mesh_slots.Hull], counts: tuple[int, int, int, int]) -> dict[str, np.ndarray]:
    """One object's mesh_* table fields: its slot hulls padded to `counts`, stacked over slots."""
    v, f, p, e = counts
    padded = [mesh_slots.pad(h, counts) for h in hulls]

    def stack(name: str, shape: tuple[int, ...]) -> np.ndarray:
        return np.stack([getattr(h, name) for h in padded]) if padded else np.zeros((0,) + shape)

    return {"mesh_vert": stack("vert", (v, 3)), "mesh_face": stack("face", (f, p, 3)),
            "mesh_face_normal": stack("face_normal", (f, 3)), "mesh_edge": stack("edge", (e, 2)),
            "mesh_edge_face_normal": stack("edge_face_normal", (e, 2, 3))}


def compile_alone(obj: ObjectSpec) -> mujoco.MjModel:
    """`obj` compiled by itself (a free body, geom i = part i), as the scene compiles it."""
    spec = mujoco.MjSpec()
    add_object_body(spec, obj, pos=(0.0, 0.0, 1.0))
    model = spec.compile()
    assert model.ngeom == len(obj.parts)
    return model


@functools.cache
def _unused_mesh_model() -> mujoco.MjModel:
    return compile_alone(ObjectSpec("unused", (_unused_part("mesh"),), mass=1.0))


@functools.cache
def _unused_hull() -> mesh_slots.Hull:
    return mesh_slots.hull_of(_unused_mesh_model(), 0)


def _mass_properties(model: mujoco.MjModel) -> dict[str, np.ndarray]:
    """Mass, COM, principal frame and inertia of the object compiled alone in `model`, as MuJoCo derives them from
    its parts (uniform density), plus the free body's inverse weights, which the constraint solver uses to scale
    contact softness."""
    body = 1
    return {
        "body_mass": np.asarray(model.body_mass[body]),
        "body_ipos": model.body_ipos[body].copy(),
        "body_iquat": model.body_iquat[body].copy(),
        "body_inertia": model.body_inertia[body].copy(),
        "body_invweight0": model.body_invweight0[body].copy(),
        "dof_invweight0": model.dof_invweight0[:6].copy(),
    }
