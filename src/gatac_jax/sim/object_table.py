"""Different target objects in one compiled batch: fixed part slots whose model fields vary per environment.

MJX compiles one model; its geom types and collision bits are static, but sizes, poses, colours, friction and the
object body's mass, centre of mass and inertia are plain arrays that may carry a batch axis (`mjx_notes.md` §4.2).
So a set of objects made of primitives shares one *slot layout*: for each primitive kind (box, capsule, sphere)
as many slots as the object that needs most of them. Every object fills its own parts into slots of the same kind
and leaves the others unused: shrunk to 1 mm, tucked inside its first part (so nothing can touch them) and made
fully transparent (so `mjx.ray` skips them). `model_for(object_id)` writes one object's row into the model; under
`vmap` over object ids this gives each env its own object inside one program.

Limits: only box, capsule and sphere parts can share a batch (a mesh's vertices are static model data); an object
with mesh parts gets a model of its own (a table of one object, compiled exactly as described). Every slot costs
collision and ray work in every env, used or not, so a layout with many slots slows the whole batch.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import mjx

from gatac_jax.sim.object_spec import ObjectSpec, Part
from gatac_jax.sim.scene import add_object_body

BATCHABLE_KINDS = ("box", "capsule", "sphere")
UNUSED_SIZE = 1e-3  # m: half extent / radius of an unused slot


def slot_layout(objects: Sequence[ObjectSpec]) -> tuple[str, ...]:
    """The static part kinds of the shared model: per kind, the largest count any object needs.

    One object keeps its own parts (meshes included). Several objects must be made of batchable primitives.
    """
    if len(objects) == 1:
        return tuple(p.kind for p in objects[0].parts)
    for obj in objects:
        bad = [p.kind for p in obj.parts if p.kind not in BATCHABLE_KINDS]
        if bad:
            raise ValueError(
                f"object {obj.name!r} has {bad[0]} parts, which cannot share a batch with other objects (MJX mesh "
                "data is static per model): evaluate it in an environment of its own")
    return tuple(kind for kind in BATCHABLE_KINDS for _ in range(max(_count(o, kind) for o in objects)))


def template_object(objects: Sequence[ObjectSpec]) -> ObjectSpec:
    """An object with the layout's parts, compiled into the scene as the placeholder that `model_for` rewrites."""
    if len(objects) == 1:
        return objects[0]
    parts = tuple(Part(kind, _unused_size(kind)) for kind in slot_layout(objects))
    return ObjectSpec("slots", parts, mass=1.0)


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class ObjectTable:
    """Per-object model rows for K objects in P slots (float32 arrays; index the leading axis by object id).

    geom_*: (K, P, ...) slot sizes, positions (m, object frame), wxyz quaternions, rgba, friction (slide, spin,
    roll), bounding radii (m) and local AABBs (centre, half size). body_*: (K, ...) mass (kg), COM (m), principal
    axes (wxyz), principal inertia (kg m^2), inverse weights; dof_invweight0 (K, 6); rest_height (K,) m of the
    object origin above the table when it stands upright.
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

    @property
    def num_objects(self) -> int:
        return int(self.body_mass.shape[0])


def build_table(objects: Sequence[ObjectSpec], rgba: tuple[float, float, float, float] = (0.85, 0.35, 0.2, 1.0)
                ) -> ObjectTable:
    """Packs `objects` into the rows of their shared slot layout (see the module docstring)."""
    layout = slot_layout(objects)
    rows = [_object_row(obj, layout, rgba) for obj in objects]
    return ObjectTable(**{name: jnp.asarray(np.stack([r[name] for r in rows]), jnp.float32) for name in rows[0]})


def model_for(model: mjx.Model, table: ObjectTable, object_geoms: tuple[int, ...], object_body: int,
              object_dof: int, object_id: jax.Array) -> mjx.Model:
    """`model` with the object slots and body set to row `object_id` of `table` (traceable; vmap over ids)."""
    if table.num_objects == 1:
        return model  # compiled from the object itself: already exact
    g = jnp.asarray(object_geoms)
    row = jax.tree.map(lambda x: x[object_id], table)
    dofs = slice(object_dof, object_dof + 6)
    return model.tree_replace({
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


def _rbound_and_aabb(part: Part) -> tuple[float, np.ndarray]:
    """Bounding-sphere radius (m) and local AABB (centre, half size) of a part, as MuJoCo defines them."""
    s = np.asarray(part.size, dtype=np.float64)
    if part.kind == "box":
        half, rbound = s, float(np.linalg.norm(s))
    elif part.kind == "capsule":
        half, rbound = np.array([s[0], s[0], s[0] + s[1]]), float(s[0] + s[1])
    elif part.kind == "sphere":
        half, rbound = np.full(3, s[0]), float(s[0])
    else:  # mesh
        v = np.asarray(part.vertices, dtype=np.float64)
        half, rbound = np.max(np.abs(v), axis=0), float(np.max(np.linalg.norm(v, axis=-1)))
    return rbound, np.concatenate([np.zeros(3), half])


def _object_row(obj: ObjectSpec, layout: tuple[str, ...], rgba) -> dict[str, np.ndarray]:
    """One object's slot values, with mass properties computed by MuJoCo from its parts."""
    inertial = _mass_properties(obj)
    free = {kind: [i for i, k in enumerate(layout) if k == kind] for kind in set(layout)}
    slots: list[Part | None] = [None] * len(layout)
    for part in obj.parts:
        slots[free[part.kind].pop(0)] = part
    anchor = obj.parts[0].pos  # unused slots hide at the centre of the first part
    row = {k: [] for k in ("geom_size", "geom_pos", "geom_quat", "geom_rgba", "geom_friction", "geom_rbound",
                           "geom_aabb")}
    for kind, part in zip(layout, slots):
        used = part is not None
        part = part if used else Part(kind, _unused_size(kind), pos=anchor)
        rbound, aabb = _rbound_and_aabb(part)
        row["geom_size"].append(part.size)
        row["geom_pos"].append(part.pos)
        row["geom_quat"].append(part.quat)
        row["geom_rgba"].append(tuple(rgba[:3]) + ((rgba[3],) if used else (0.0,)))
        row["geom_friction"].append((obj.friction, 0.005, 0.0001))
        row["geom_rbound"].append(rbound)
        row["geom_aabb"].append(aabb)
    out = {k: np.asarray(v, dtype=np.float64) for k, v in row.items()}
    out.update(inertial)
    out["rest_height"] = np.asarray(obj.rest_height)
    return out


def _mass_properties(obj: ObjectSpec) -> dict[str, np.ndarray]:
    """Mass, COM, principal frame and inertia of `obj` as MuJoCo derives them from its parts (uniform density),
    plus the free body's inverse weights, which the constraint solver uses to scale contact softness."""
    spec = mujoco.MjSpec()
    add_object_body(spec, obj, pos=(0.0, 0.0, 1.0))
    model = spec.compile()
    body = 1
    return {
        "body_mass": np.asarray(model.body_mass[body]),
        "body_ipos": model.body_ipos[body].copy(),
        "body_iquat": model.body_iquat[body].copy(),
        "body_inertia": model.body_inertia[body].copy(),
        "body_invweight0": model.body_invweight0[body].copy(),
        "dof_invweight0": model.dof_invweight0[:6].copy(),
    }
