"""Why the meshes of a folder have no grasp: for each importable mesh, the narrowest width of its convex hull, its
grasp count, and the filter of `grasps.sample_grasps` that left no candidate (issue 23, item 5).

    .venv/bin/python experiments/grasp_coverage.py DIR --scale S [--table-margin M ...] [--json FILE]

The hull's width is the smallest extent over 20 000 random directions and the hull's face normals (an upper bound
on the true minimum, within a fraction of a millimetre); a hull wider than the open gripper (8 cm) need not mean no
grasp, since a non-convex mesh can be held by a thinner part. Each `--table-margin` (m) reruns the sampler with
that clearance between the hand and the table top (the library's is `grasps.TABLE_MARGIN`) and says how many of the
meshes without a grasp get at least 2. Grasp sets are sampled as the library samples them (same seed and counts),
one process, not cached. Prints a summary; the JSON has the per-mesh rows. Bad input: one `error:` line, exit 2.
"""

from __future__ import annotations

import argparse
import collections
import json
import sys
from pathlib import Path

import numpy as np

OPENING = 0.08  # m: the Panda's open fingers


def hull_min_width(vertices: np.ndarray, directions: np.ndarray) -> float:
    """The smallest extent (m) of points `vertices` (N, 3) over unit `directions` (D, 3)."""
    extent = vertices @ directions.T
    return float(np.min(extent.max(0) - extent.min(0)))


def last_filter(counts: dict[str, int]) -> str:
    """The filter that left no candidate, or "" where some remain."""
    return next((name for name, left in counts.items() if left == 0), "")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("folder", type=Path)
    p.add_argument("--scale", type=float, required=True, help="mesh units -> metres")
    p.add_argument("--table-margin", type=float, action="append", default=[],
                   help="m between the hand and the table top, instead of the library's (repeatable)")
    p.add_argument("--json", type=Path, help="write the per-mesh rows here")
    args = p.parse_args(argv)
    if not args.folder.is_dir():
        print(f"error: {args.folder} is not a folder", file=sys.stderr)
        return 2
    if any(not 0.0 <= m < 0.05 for m in args.table_margin):
        print(f"error: --table-margin must be in [0, 0.05) m, got {args.table_margin}", file=sys.stderr)
        return 2

    import trimesh

    from gatac_jax.objects import grasps, library
    from gatac_jax.objects.surface import object_mesh

    try:
        entries = library.mesh_entries(str(args.folder), args.scale)
    except ValueError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    rng = np.random.default_rng(0)
    directions = rng.normal(size=(20_000, 3))
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    by_name = {obj.name: obj for _, obj in entries}
    rows = {}
    for obj in by_name.values():
        hull = trimesh.convex.convex_hull(object_mesh(obj).vertices)
        counts: dict[str, int] = {}
        found = len(grasps.sample_grasps(obj, counts=counts))
        rows[obj.name] = {"hull_min_width_m": hull_min_width(hull.vertices, np.concatenate([directions,
                                                                                              hull.face_normals])),
                          "grasps": found, "counts": counts, "last_filter": last_filter(counts) if found < 2 else ""}
    without = [n for n, r in rows.items() if r["grasps"] < 2]
    wide = [n for n, r in rows.items() if r["hull_min_width_m"] > OPENING]
    print(f"{args.folder}: {len(rows)} meshes imported, {len(without)} without a grasp (< 2)")
    print(f"hulls wider than the {OPENING * 100:.0f} cm opening in every direction: {len(wide)}, of which "
          f"{len(set(wide) - set(without))} have grasps (held by a thinner part)")
    print("the filter that left no candidate, over the meshes without a grasp:")
    both = "collision-free (each clearance alone leaves some, both together none)"
    for name, n in collections.Counter(both if rows[m]["last_filter"] == "collision-free" else rows[m]["last_filter"]
                                       for m in without).most_common():
        print(f"  {n:4d}  {name}")
    default = grasps.TABLE_MARGIN
    variants = {}
    for margin in args.table_margin:
        grasps.TABLE_MARGIN = margin  # the sampler reads the module's constant; restored below
        try:
            variants[str(margin)] = [m for m in without if len(grasps.sample_grasps(by_name[m])) >= 2]
        finally:
            grasps.TABLE_MARGIN = default
        print(f"table margin {margin * 1000:.1f} mm (library: {default * 1000:.1f}): {len(variants[str(margin)])} "
              f"of the {len(without)} get grasps")
    if args.json:
        args.json.write_text(json.dumps({"meshes": rows, "without_grasps": without, "rescued_by_margin": variants},
                                        indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
