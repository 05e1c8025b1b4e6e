"""Does padding a hull (sim/mesh_slots.py) change what MJX computes? Numbers for docs/environment.md, "Mesh slots".

    PYTHONPATH=src .venv/bin/python experiments/mesh_slot_padding.py [--meshes DIR] [--count 16] [--poses 64]

For `--count` OBJ meshes of DIR (default: random_urdfs 500-999 from experiments/fetch_random_urdfs.py, at scale
0.015), the hull that mesh_import keeps (at most 32 vertices) is compiled alone with MuJoCo and turned into MJX's
collision data, once as MJX builds it and once padded to the largest counts of the set. Both collide, in `--poses`
random relative poses each, with a finger-sized box (box-mesh, `convex_convex`), the palm capsule
(`capsule_convex`), a sphere (`sphere_convex`) and a plane (`plane_convex`), through MJX's own collision
functions. Rays from random points outside, cast at the padded hull with `mesh_slots.ray_convex`, are compared
with `mjx.ray` on the mesh alone. Prints the largest differences (positions and frames of touching contacts only)
and the hulls with fewer vertices than the box's 8, for which MJX swaps the pair's roles, a static choice made on
the two vertex counts. Bad input gives one `error:` line and exit 2.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import mjx
from mujoco.mjx._src import collision_convex as cc
from mujoco.mjx._src import math as mjx_math
from mujoco.mjx._src import mesh as mjx_mesh
from mujoco.mjx._src.collision_types import ConvexInfo, GeomInfo

from gatac_jax.jax_setup import cache_root
from gatac_jax.objects import mesh_import
from gatac_jax.sim import mesh_slots
from gatac_jax.sim.object_spec import ObjectSpec, Part
from gatac_jax.sim.scene import add_object_body

SCALE = 0.015


def hulls(folder: Path, count: int) -> list[tuple[mujoco.MjModel, mesh_slots.Hull]]:
    """(model compiled alone, MJX hull) of the first `count` meshes that import."""
    out = []
    for path in mesh_import.mesh_files(folder):
        try:
            mesh = mesh_import.load_mesh(path, SCALE)
        except mesh_import.MeshImportError:
            continue
        vertices = mesh_import.limit_vertices(np.asarray(mesh.convex_hull.vertices))
        spec = mujoco.MjSpec()
        spec.add_material(name="any")  # mjx.ray under jit needs one material (shared/reference/mjx_notes.md §5.2)
        add_object_body(spec, ObjectSpec(path.stem, (Part("mesh", vertices=tuple(map(tuple, vertices))),), 0.1),
                        pos=(0.0, 0.0, 0.0))
        model = spec.compile()
        out.append((model, mesh_slots.hull_of(model, 0)))
        if len(out) == count:
            break
    return out


def random_poses(key, n: int, spread: float):
    """n (pos (3,), mat (3, 3)) pairs: positions within `spread` m of the origin, uniform rotations."""
    k1, k2 = jax.random.split(key)
    pos = jax.random.uniform(k1, (n, 3), minval=-spread, maxval=spread)
    q = jax.random.normal(k2, (n, 4))
    q = q / jnp.linalg.norm(q, axis=-1, keepdims=True)
    return pos, jax.vmap(mjx_quat_to_mat)(q)


def mjx_quat_to_mat(q):
    return mjx_math.quat_to_mat(q)


def raw(collider):
    """The collision function inside MJX's `collider` wrapper (which needs a whole model and data)."""
    return next(c.cell_contents for c in collider.__closure__ if callable(c.cell_contents))


def collide_all(hull: mesh_slots.Hull, pos, mat):
    """Contacts of the hull (at the origin, identity) with a box, capsule, sphere and plane at each pose: a dict of
    (dist, pos, frame) batched over poses."""
    c = ConvexInfo(jnp.zeros(3), jnp.eye(3), jnp.zeros(3), *(jnp.asarray(getattr(hull, f)) for f in
                                                             ("vert", "face", "face_normal", "edge",
                                                              "edge_face_normal")))

    def one(p, m):
        size = jnp.array([0.01, 0.01, 0.025])  # mesh.box scales a batch of boxes: give it a batch of one
        box = mjx_mesh.box(GeomInfo(p[None], m[None], size[None]))
        box = box.replace(pos=p, mat=m, size=size, vert=box.vert[0], face=box.face[0])
        out = {"box_mesh": raw(cc.convex_convex)(box, c)}
        out["capsule_mesh"] = raw(cc.capsule_convex)(GeomInfo(p, m, jnp.array([0.01, 0.02, 0.0])), c)
        d, x, f = raw(cc.sphere_convex)(GeomInfo(p, m, jnp.array([0.012, 0.0, 0.0])), c)
        out["sphere_mesh"] = (d[None], x[None], f[None])
        out["plane_mesh"] = raw(cc.plane_convex)(GeomInfo(p, m, jnp.zeros(3)), c)  # the plane z' = 0 of pose p, m
        return out

    return jax.jit(jax.vmap(one))(pos, mat)


def compare(a, b) -> dict[str, tuple[float, float, float]]:
    """Per collider, the largest |difference| of dist (all rows), pos and normal/frame (touching rows)."""
    out = {}
    for name in a:
        da, xa, fa = (np.asarray(v) for v in a[name])
        db, xb, fb = (np.asarray(v) for v in b[name])
        touch = (da < 0)[..., None]
        out[name] = (float(np.max(np.abs(da - db))), float(np.max(np.abs(np.where(touch, xa - xb, 0)))),
                     float(np.max(np.abs(np.where(touch.reshape(touch.shape + (1,) * (fa.ndim - touch.ndim)),
                                                  fa - fb, 0)))), int(np.sum(da < 0)))
    return out


def ray_check(model: mujoco.MjModel, hull: mesh_slots.Hull, key, n: int) -> tuple[float, int, int]:
    """Largest |mjx.ray - ray_convex| over n rays from 10 cm out at random points of the hull's box, and how many
    hit for each."""
    mx = mjx.put_model(model, impl="jax")
    d = mjx.kinematics(mx, mjx.make_data(mx))
    k1, k2 = jax.random.split(key)
    direction = jax.random.normal(k1, (n, 3))
    direction = direction / jnp.linalg.norm(direction, axis=-1, keepdims=True)
    target = jax.random.uniform(k2, (n, 3), minval=-0.6, maxval=0.6) * jnp.asarray(np.ptp(hull.vert, axis=0))
    gpos, gmat = d.geom_xpos[0], d.geom_xmat[0]
    origin = gpos + (target - 0.1 * direction) @ gmat.T
    vec = direction @ gmat.T
    ref, _ = jax.jit(jax.vmap(lambda p, v: mjx.ray(mx, d, p, v)))(origin, vec)
    face, normal = jnp.asarray(hull.face[:, 0]), jnp.asarray(hull.face_normal)
    mine = jax.jit(jax.vmap(lambda p, v: mesh_slots.ray_convex(face, normal, gmat.T @ (p - gpos), gmat.T @ v)))(
        origin, vec)
    ref, mine = np.asarray(ref), np.asarray(mine)
    ref_hit, mine_hit = ref >= 0, np.isfinite(mine)
    both = ref_hit & mine_hit
    diff = float(np.max(np.abs(ref[both] - mine[both]))) if both.any() else 0.0
    return diff, int(ref_hit.sum()), int(np.sum(ref_hit != mine_hit))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--meshes", type=Path, default=cache_root() / "meshes" / "random_urdfs_500-999")
    parser.add_argument("--count", type=int, default=16)
    parser.add_argument("--poses", type=int, default=64)
    args = parser.parse_args(argv)
    if not args.meshes.is_dir() or args.count < 1 or args.poses < 1:
        print(f"error: need an existing --meshes folder (run experiments/fetch_random_urdfs.py) and positive "
              f"--count/--poses, got {args.meshes}, {args.count}, {args.poses}", file=sys.stderr)
        return 2
    sets = hulls(args.meshes, args.count)
    counts = mesh_slots.common_counts([h for _, h in sets])
    print(f"{len(sets)} hulls; (V, F, P, E) from {min(h.counts for _, h in sets)} to padded {counts}")
    worst: dict[str, list[float]] = {}
    few = []
    for i, (model, hull) in enumerate(sets):
        key = jax.random.PRNGKey(i)
        pos, mat = random_poses(key, args.poses, 0.03)
        a, b = collide_all(hull, pos, mat), collide_all(mesh_slots.pad(hull, counts), pos, mat)
        for name, v in compare(a, b).items():
            w = worst.setdefault(name, [0.0, 0.0, 0.0, 0])
            w[:3] = [max(x, y) for x, y in zip(w[:3], v[:3])]
            w[3] += v[3]
        diff, hits, disagree = ray_check(model, mesh_slots.pad(hull, counts), key, 256)
        w = worst.setdefault("ray", [0.0, 0, 0])
        w[0], w[1], w[2] = max(w[0], diff), w[1] + hits, w[2] + disagree
        if hull.counts[0] < 8:
            few.append((model.names.split(b"\0")[0].decode(), hull.counts))
    for name, (d, x, f, touching) in ((k, v) for k, v in worst.items() if k != "ray"):
        print(f"{name:13s} max |d dist| {d:.3g} m, |d pos| {x:.3g} m, |d frame| {f:.3g} ({touching} touching rows)")
    d, hits, disagree = worst["ray"]
    print(f"ray           max |mjx.ray - ray_convex| {d:.3g} m over {hits} hits; {disagree} rays hit in one only")
    from mujoco.mjx._src import ray as mjx_ray
    point = jnp.full((3, 3), 0.05)  # a zero-area triangle, 5 cm off a ray along +z from the origin
    vec = jnp.array([0.0, 0.0, 1.0])
    basis = jnp.array(mjx_math.orthogonals(vec)).T
    zero_area = float(mjx_ray._ray_triangle(point, jnp.zeros(3), vec, basis))
    print(f"mjx's _ray_triangle on a zero-area triangle off the ray: {zero_area} (inf would be a miss)")
    print(f"hulls with < 8 vertices (roles swapped against a box when padded to >= 8): {few or 'none'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
