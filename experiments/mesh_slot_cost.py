"""What the per-env model rewrite (`object_table.model_for`) costs with mesh slots, at one batch size on this machine.

    PYTHONPATH=src .venv/bin/python experiments/mesh_slot_cost.py [--meshes DIR] [--objects 64] [--slots 8]
                                                                 [--batch 64]

Builds `--objects` objects of `--slots` convex mesh parts each (the hulls mesh_import keeps of the random_urdfs
meshes at scale 0.015, shifted copies; only the counts matter here) and times, jitted and vmapped over `--batch`
env ids, the rewrite of every field `model_for` sets (the rewritten leaves are returned, so that none is skipped),
against the same for the 8-slot primitive layout of 64 procedural training shapes. Also prints the table's size
and the padded counts (V, F, P, E). Bad input gives one `error:` line and exit 2.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from gatac_jax.env.grasp import GraspEnv
from gatac_jax.jax_setup import cache_root
from gatac_jax.objects import mesh_import, procedural
from gatac_jax.sim.object_spec import ObjectSpec, Part


def mesh_objects(folder: Path, count: int, slots: int) -> list[ObjectSpec]:
    hulls = []
    for path in mesh_import.mesh_files(folder):
        try:
            mesh = mesh_import.load_mesh(path, 0.015)
        except mesh_import.MeshImportError:
            continue
        hulls.append(mesh_import.limit_vertices(np.asarray(mesh.convex_hull.vertices)))
        if len(hulls) == count:
            break
    return [ObjectSpec(f"m{i}", tuple(Part("mesh", vertices=tuple(map(tuple, hulls[(i + j) % len(hulls)] * 0.5
                                                                          + [0.0, 0.0, 0.02 * j])))
                                      for j in range(slots)), mass=0.2) for i in range(count)]


def rewrite_seconds(env: GraspEnv, batch: int, repeats: int = 20) -> float:
    """Mean wall time (s) of one jitted, vmapped rewrite of `batch` env models (the rewritten leaves only)."""
    def rewritten(object_id):
        m = env.model(object_id)
        return (m.geom_size, m.geom_pos, m.geom_quat, m.geom_rgba, m.geom_friction, m.geom_rbound, m.geom_aabb,
                m.body_mass, m.body_ipos, m.body_iquat, m.body_inertia, m.body_invweight0, m.dof_invweight0,
                m._impl.mesh_convex if env.index.mesh_slots else ())

    fn = jax.jit(jax.vmap(rewritten))
    ids = jnp.arange(batch) % env.num_objects
    jax.block_until_ready(fn(ids))
    start = time.perf_counter()
    for _ in range(repeats):
        jax.block_until_ready(fn(ids))
    return (time.perf_counter() - start) / repeats


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--meshes", type=Path, default=cache_root() / "meshes" / "random_urdfs_500-999")
    parser.add_argument("--objects", type=int, default=64)
    parser.add_argument("--slots", type=int, default=8)
    parser.add_argument("--batch", type=int, default=64)
    args = parser.parse_args(argv)
    if not args.meshes.is_dir() or min(args.objects, args.slots, args.batch) < 1:
        print(f"error: need an existing --meshes folder (experiments/fetch_random_urdfs.py) and positive sizes",
              file=sys.stderr)
        return 2
    meshes = GraspEnv(mesh_objects(args.meshes, args.objects, args.slots))
    prims = GraspEnv(procedural.generate(64, seed=0))
    table_bytes = sum(x.size * x.dtype.itemsize for x in jax.tree.leaves(meshes.table))
    v, f, p, e = (int(meshes.table.mesh_vert.shape[2]), *meshes.table.mesh_face.shape[2:4],
                  int(meshes.table.mesh_edge.shape[2]))
    print(f"{args.objects} objects x {args.slots} mesh slots, padded (V, F, P, E) = ({v}, {f}, {p}, {e}); table "
          f"{table_bytes / 2**20:.1f} MiB ({table_bytes / args.objects / 1024:.0f} KiB per object)")
    for name, env in (("mesh slots", meshes), ("8 primitive slots", prims)):
        print(f"{name:18s} rewrite of {args.batch} env models: {1e3 * rewrite_seconds(env, args.batch):.3f} ms")
    return 0


if __name__ == "__main__":
    sys.exit(main())
