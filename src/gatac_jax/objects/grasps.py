"""Antipodal grasp sets for the Panda gripper, sampled from an object's surface and filtered for collisions.

A grasp is the pose of the hand frame (MJCF `hand`: z = approach, y = finger travel) in the object frame when the
tool centre point (TCP, 0.1034 m along hand z, the centre of the finger pads) sits at the midpoint of two contacts.
Sampling follows the usual antipodal recipe: pick surface points, pair each with a point across the object along
its inward normal whose own normal points back (both within the friction cone), require a span the open gripper
clears, then try approach directions around the finger axis. A candidate is kept if, with the fingers open, the
hand touches neither the object (at the grasp and along the last 8 cm of the approach) nor the table under the
upright object. Collision tests use the hand geometry of `assets/panda_mjcf/panda.xml` against dense object
surface samples, which is cheap in numpy and exact enough at a 3 mm margin.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from gatac_jax.objects.surface import sample_surface, signed_distance
from gatac_jax.sim.gripper import TCP_OFFSET
from gatac_jax.sim.object_spec import ObjectSpec
MAX_SPAN = 0.07  # m between contacts: the 0.08 m opening minus clearance for the pads
MIN_SPAN = 0.004
CONE_HALF_ANGLE = np.radians(15.0)  # well inside friction 0.6-1.2 (atan 0.6 = 31 deg)
APPROACH_STANDOFF = 0.08  # m: the expert's standoff, swept for collisions
COLLISION_MARGIN = 0.003  # m
TABLE_MARGIN = 0.008  # m between the lowest hand point and the table top
DEPTHS = (0.0, 0.01, 0.02)  # m: the TCP at the contact midpoint or this much deeper along the approach
# Fingertip grasps (`sample_grasps(fingertips=True)`): the TCP this far short of the contacts' midpoint, with material
# needed only under the pads' outer half. A low object (3 cm, as most random_urdfs meshes lie) has no grasp at
# DEPTHS: a top-down grasp puts the fingertips 9.5 mm below the TCP, within TABLE_MARGIN of the table, and the full
# pad height (2 x PAD_REACH) of material leaves no TCP height between. The library samples them only for imported
# meshes that have no grasp otherwise (`library._grasps_of`).
FINGERTIP_DEPTHS = (-0.003, -0.006, -0.009)
PAD_REACH = 0.010  # m either side of the TCP along the approach that must hold material (pads: +-9.5 mm)
PAD_HALF_WIDTH = 0.012  # m either side of the TCP along hand x that must hold material (pads: +-8.75 mm,
# plus 3 mm for where the hand really stops: a pad over an edge spins the object out of the grip)
MAX_TAPER = 0.1  # |contact normal . approach| allowed (about 6 deg off parallel)
MAX_CANDIDATES = 500  # filtered candidates kept for the collision tests and the spread (bounds the cost)
# The keys of `sample_grasps(counts=...)`, in the order the filters run: contact pairs for the first two, hand poses
# (each pair x 8 approaches x 3 depths) from the third on. The two clearances are of the same subset, each on its
# own; "collision-free" is both.
FILTERS = ("antipodal pairs", "closing across material", "top-down or horizontal approach",
           "material between the pads", "faces under the whole pads", "collision tests' subset",
           "hand clear of the object", "hand clear of the table", "collision-free")


def _hand_boxes(opening: float = 0.04) -> tuple[np.ndarray, np.ndarray]:
    """Centres (4, 3) and half extents (4, 3) in the hand frame of the finger bodies and pads, fingers `opening` m
    each from the centre (MJCF finger bodies at z 0.0584, sliding along +-y)."""
    centres, halves = [], []
    for side in (1.0, -1.0):
        centres += [(0.0, side * (opening + 0.0145), 0.0584 + 0.018), (0.0, side * (opening + 0.0076), 0.0584 + 0.045)]
        halves += [(0.0105, 0.007, 0.018), (0.00875, 0.0076, 0.0095)]
    return np.asarray(centres), np.asarray(halves)


PALM_CAPSULE = (np.array([0.0, 0.0, 0.03]), 0.06, 0.04)  # centre, half-length along hand y, radius


def hand_points_inside(points_hand: np.ndarray, margin: float = COLLISION_MARGIN) -> np.ndarray:
    """(..., N) bool: which hand-frame points (..., N, 3) lie inside the open hand's collision geometry (+ margin)."""
    centres, halves = _hand_boxes()
    rel = np.abs(points_hand[..., None, :] - centres) - halves - margin  # (..., N, 4, 3)
    in_box = np.any(np.all(rel < 0.0, axis=-1), axis=-1)
    c, half, r = PALM_CAPSULE
    d = points_hand - c
    y = np.clip(d[..., 1], -half, half)
    axis_pt = np.stack([np.zeros_like(y), y, np.zeros_like(y)], axis=-1)
    in_palm = np.linalg.norm(d - axis_pt, axis=-1) < r + margin
    return in_box | in_palm


def hand_samples() -> tuple[np.ndarray, np.ndarray]:
    """Points (N, 3) in the hand frame that stand for the open hand's collision geometry, and each one's radius
    (N,) m: a 3 x 3 x 3 grid over each finger and pad box (radius 0) and 7 points along the palm capsule's segment
    (its radius). Every point of the hand lies within 11 mm of a box sample (half a grid cell's diagonal) or within
    the radius of a palm sample, so samples at least `radius + d` from an obstacle keep the whole hand at least d -
    11 mm from it: a clearance test against geometry that is not sampled densely (the human hand)."""
    centres, halves = _hand_boxes()
    grid = np.array(np.meshgrid([-1, 0, 1], [-1, 0, 1], [-1, 0, 1])).reshape(3, -1).T
    boxes = (centres[:, None, :] + grid[None] * halves[:, None, :]).reshape(-1, 3)
    c, half, r = PALM_CAPSULE
    palm = c + np.linspace(-half, half, 7)[:, None] * np.array([0.0, 1.0, 0.0])
    return np.concatenate([boxes, palm]), np.concatenate([np.zeros(len(boxes)), np.full(len(palm), r)])


def hand_corner_points() -> np.ndarray:
    """(M, 3) hand-frame points bounding the open hand from below in any orientation (box corners, capsule caps)."""
    centres, halves = _hand_boxes()
    signs = np.array(np.meshgrid([-1, 1], [-1, 1], [-1, 1])).reshape(3, -1).T
    corners = (centres[:, None, :] + signs[None] * halves[:, None, :]).reshape(-1, 3)
    c, half, r = PALM_CAPSULE
    # A capsule's lowest point in any orientation is within r of its segment: keep its ends and centre, and
    # account for r in the test.
    return corners, np.stack([c + [0, half, 0], c - [0, half, 0]]), r


def _sdf_normal(obj: ObjectSpec, points: np.ndarray, eps: float = 5e-4) -> np.ndarray:
    """Outward unit normals (N, 3) at points near the surface: the central-difference gradient of the SDF."""
    grad = np.stack([signed_distance(obj, points + eps * e) - signed_distance(obj, points - eps * e)
                     for e in np.eye(3)], axis=-1)
    return grad / np.maximum(np.linalg.norm(grad, axis=-1, keepdims=True), 1e-12)


@dataclasses.dataclass(frozen=True)
class GraspSet:
    """Grasps of one object: poses (G, 4, 4) of the hand frame in the object frame, and contact span (G,) m."""

    poses: np.ndarray
    spans: np.ndarray

    def __len__(self) -> int:
        return len(self.poses)


def _frames(y_axes: np.ndarray, approaches_per_pair: int) -> np.ndarray:
    """Rotations (P * A, 3, 3) with hand y along each y axis and A approach directions spaced about it."""
    ref = np.where(np.abs(y_axes[:, 2:3]) < 0.9, np.array([[0.0, 0.0, 1.0]]), np.array([[1.0, 0.0, 0.0]]))
    a = np.cross(y_axes, ref)
    a /= np.linalg.norm(a, axis=-1, keepdims=True)
    b = np.cross(y_axes, a)
    angles = np.arange(approaches_per_pair) * (2 * np.pi / approaches_per_pair)
    z = np.cos(angles)[None, :, None] * a[:, None] + np.sin(angles)[None, :, None] * b[:, None]  # (P, A, 3)
    y = np.broadcast_to(y_axes[:, None], z.shape)
    x = np.cross(y, z)
    return np.stack([x, y, z], axis=-1).reshape(-1, 3, 3)


def sample_grasps(obj: ObjectSpec, seed: int = 0, max_grasps: int = 64, num_contacts: int = 400,
                  approaches_per_pair: int = 8, surface_samples: int = 1500,
                  max_candidates: int = MAX_CANDIDATES, counts: dict[str, int] | None = None,
                  fingertips: bool = False) -> GraspSet:
    """Collision-free antipodal grasps of `obj` upright on the table (see the module docstring). With
    `fingertips`, grasps on the pads' outer half instead (`FINGERTIP_DEPTHS`): the TCP raised above the contacts'
    midpoint, material required from the TCP to the fingertips only.

    Returns at most `max_grasps`, spread over the candidates; every grasp is also present flipped by pi about its
    approach axis (the same grip for the symmetric gripper), so the expert can pick the one nearer the hand.
    `counts`, if given, is filled with the candidates left after each filter (`FILTERS`, in order, until one
    leaves none): the answer to "why has this mesh no grasp?". The collision tests run on at most
    `max_candidates`, so their counts are of that subset.
    """
    counts = {} if counts is None else counts
    rng = np.random.default_rng(seed)
    points, normals = sample_surface(obj, surface_samples, rng)
    collision_pts = points[rng.permutation(len(points))[:600]]
    rest = obj.rest_height
    corners, palm_ends, palm_r = hand_corner_points()

    # 1. Antipodal contact pairs: from p1 along -n1, a p2 whose normal points along the same line.
    idx = rng.permutation(len(points))[:num_contacts]
    d = points[None, :, :] - points[idx, None, :]  # (C, M, 3) from p1 to every point
    span = np.linalg.norm(d, axis=-1)
    u = d / np.maximum(span[..., None], 1e-9)
    cos_cone = np.cos(CONE_HALF_ANGLE)
    ok = ((span > MIN_SPAN) & (span < MAX_SPAN) & (np.einsum("cmk,ck->cm", u, -normals[idx]) > cos_cone)
          & (np.einsum("cmk,mk->cm", u, normals) > cos_cone))
    c_idx, m_idx = np.nonzero(ok)
    counts["antipodal pairs"] = len(c_idx)
    if len(c_idx) == 0:
        return GraspSet(np.zeros((0, 4, 4)), np.zeros(0))
    # At most 2 partners per contact, the most antipodal.
    keep = []
    for c in np.unique(c_idx):
        sel = np.flatnonzero(c_idx == c)
        score = np.einsum("sk,sk->s", u[c, m_idx[sel]], normals[m_idx[sel]])
        keep += list(sel[np.argsort(-score)[:2]])
    keep = np.asarray(keep)
    p1, p2 = points[idx[c_idx[keep]]], points[m_idx[keep]]
    centres = 0.5 * (p1 + p2)
    inside = signed_distance(obj, centres) < 0.0  # the grasp closes across material, not across a gap
    p1, p2, centres = p1[inside], p2[inside], centres[inside]
    counts["closing across material"] = len(centres)
    if len(centres) == 0:
        return GraspSet(np.zeros((0, 4, 4)), np.zeros(0))
    y_axes = (p2 - p1) / np.linalg.norm(p2 - p1, axis=-1, keepdims=True)

    # 2. Approach directions around each finger axis; hand frame rotations; the TCP at the contact midpoint or
    # pushed deeper along the approach, as long as material fills the pads' height (+-PAD_REACH around the TCP)
    # between the fingers: a grasp on the very edge of a face would slip out.
    depths = FINGERTIP_DEPTHS if fingertips else DEPTHS
    reach = (0.0, PAD_REACH) if fingertips else (-PAD_REACH, PAD_REACH)  # along the approach, from the TCP
    rots = np.repeat(_frames(y_axes, approaches_per_pair), len(depths), axis=0)
    tcp = np.repeat(np.repeat(centres, approaches_per_pair, axis=0), len(depths), axis=0)
    depth = np.tile(depths, len(centres) * approaches_per_pair)
    spans = np.repeat(np.linalg.norm(p2 - p1, axis=-1), approaches_per_pair * len(depths))
    tcp = tcp + depth[:, None] * rots[:, :, 2]
    approach = rots[:, :, 2]
    # Top-down or horizontal approaches only: diagonal ones put the pads' contact lines across box edges and
    # slipped in the lift; coming from below is impossible on a table.
    keep = (approach[:, 2] < -0.95) | (np.abs(approach[:, 2]) < 0.1)
    counts["top-down or horizontal approach"] = int(keep.sum())
    for along in (reach[0], 0.0, reach[1]):
        keep &= signed_distance(obj, tcp + along * approach) < -0.001
    rots, tcp, spans = rots[keep], tcp[keep], spans[keep]
    counts["material between the pads"] = len(rots)
    # Parallel jaws need the contact faces parallel to the approach: where the surface tapers along it (a dome,
    # a chamfer), the squeeze pushes the object out along the approach, and MuJoCo's soft friction lets it creep
    # until it squirts out during the lift. So the contact normals must be nearly perpendicular to the approach,
    # and PAD_REACH further in or out the surface must still be within 3 mm of the pads' lines.
    # The pads are also PAD_HALF_WIDTH wide along hand x: the face must continue under the whole pad there
    # too, or a grasp near an edge holds on a sliver and the squeeze pushes the pads past each other.
    y_axis = rots[:, :, 1]
    offsets = [(0.0, 0.0), (reach[0], 0.0), (reach[1], 0.0), (0.0, -PAD_HALF_WIDTH), (0.0, PAD_HALF_WIDTH)]
    for along, across in offsets:
        for side in (-0.5, 0.5):
            q = tcp + along * rots[:, :, 2] + across * rots[:, :, 0] + side * spans[:, None] * y_axis
            keep = np.abs(signed_distance(obj, q)) < 0.003
            keep &= signed_distance(obj, tcp + along * rots[:, :, 2] + across * rots[:, :, 0]) < -0.001
            if along == 0.0 and across == 0.0:
                keep &= np.abs(np.einsum("gk,gk->g", _sdf_normal(obj, q), rots[:, :, 2])) < MAX_TAPER
            rots, tcp, spans, y_axis = rots[keep], tcp[keep], spans[keep], y_axis[keep]
    counts["faces under the whole pads"] = len(rots)
    subset = rng.permutation(len(rots))[:max_candidates]  # plenty to pick max_grasps from; bounds the cost
    rots, tcp, spans = rots[subset], tcp[subset], spans[subset]
    origins = tcp - TCP_OFFSET * rots[:, :, 2]

    # 3. Collision tests along the approach (grasp pose and 4 and 8 cm back) with the fingers open.
    clear_of_object, clear_of_table = np.ones(len(rots), bool), np.ones(len(rots), bool)
    for back in (0.0, 0.5 * APPROACH_STANDOFF, APPROACH_STANDOFF):
        o = origins - back * rots[:, :, 2]
        local = np.einsum("gji,gmj->gmi", rots, collision_pts[None] - o[:, None])  # object points in hand frame
        clear_of_object &= ~np.any(hand_points_inside(local), axis=-1)
        # Table: the plane z = -rest in the object frame (the object stands upright).
        low_box = np.min(np.einsum("gij,mj->gmi", rots, corners)[..., 2], axis=-1)
        low_palm = np.min(np.einsum("gij,mj->gmi", rots, palm_ends)[..., 2], axis=-1) - palm_r
        clear_of_table &= o[:, 2] + np.minimum(low_box, low_palm) > -rest + TABLE_MARGIN
    free = clear_of_object & clear_of_table
    counts.update({"collision tests' subset": len(rots), "hand clear of the object": int(clear_of_object.sum()),
                   "hand clear of the table": int(clear_of_table.sum()), "collision-free": int(free.sum())})
    rots, origins, spans = rots[free], origins[free], spans[free]
    if len(rots) == 0:
        return GraspSet(np.zeros((0, 4, 4)), np.zeros(0))

    # 4. Spread the kept grasps: farthest-point sampling on TCP position + approach direction.
    half = max_grasps // 2
    feats = np.concatenate([origins + TCP_OFFSET * rots[:, :, 2], 0.05 * rots[:, :, 2]], axis=-1)
    chosen = [int(rng.integers(len(feats)))]
    dist = np.linalg.norm(feats - feats[chosen[0]], axis=-1)
    while len(chosen) < min(half, len(feats)):
        chosen.append(int(np.argmax(dist)))
        dist = np.minimum(dist, np.linalg.norm(feats - feats[chosen[-1]], axis=-1))
    rots, origins, spans = rots[chosen], origins[chosen], spans[chosen]
    flip = np.diag([-1.0, -1.0, 1.0])  # pi about hand z: the same grip with the fingers swapped
    rots = np.concatenate([rots, rots @ flip])
    origins = np.concatenate([origins, origins])
    poses = np.tile(np.eye(4), (len(rots), 1, 1))
    poses[:, :3, :3] = rots
    poses[:, :3, 3] = origins
    return GraspSet(poses, np.concatenate([spans, spans]))
