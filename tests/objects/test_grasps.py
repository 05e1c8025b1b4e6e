"""Grasp sets: antipodal, collision-free, on the faces where a parallel gripper can hold a shape."""

import numpy as np
import pytest

from gatac_jax.objects import grasps, surface
from gatac_jax.sim import gripper, object_spec


@pytest.fixture(scope="module")
def box_grasps():
    return grasps.sample_grasps(object_spec.TEST_BOX, seed=0)


def test_box_grasps_close_on_opposite_faces(box_grasps):
    """The 5 x 5 x 10 cm box can only be held across x or y (5 cm); the 10 cm height exceeds the opening."""
    obj = object_spec.TEST_BOX
    assert len(box_grasps) >= 50
    half = np.asarray(obj.parts[0].size)
    for pose, span in zip(box_grasps.poses, box_grasps.spans):
        rot, origin = pose[:3, :3], pose[:3, 3]
        np.testing.assert_allclose(rot @ rot.T, np.eye(3), atol=1e-6)
        y = rot[:, 1]
        axis = int(np.argmax(np.abs(y)))
        assert axis in (0, 1) and abs(y[axis]) > np.cos(grasps.CONE_HALF_ANGLE)
        tcp = origin + gripper.TCP_OFFSET * rot[:, 2]
        contacts = tcp[None] + np.array([-0.5, 0.5])[:, None] * span * y[None]
        # Both contacts on the box surface, on the two faces normal to that axis.
        assert np.abs(surface.signed_distance(obj, contacts)).max() < 2e-3
        assert abs(contacts[0, axis] + contacts[1, axis]) < 4e-3 and abs(abs(contacts[0, axis]) - half[axis]) < 3e-3
        assert span <= grasps.MAX_SPAN


def test_box_grasps_are_collision_free_and_clear_the_table(box_grasps):
    obj = object_spec.TEST_BOX
    pts, _ = surface.sample_surface(obj, 4000, np.random.default_rng(1))
    corners, palm_ends, palm_r = grasps.hand_corner_points()
    for pose in box_grasps.poses:
        rot, origin = pose[:3, :3], pose[:3, 3]
        for back in (0.0, grasps.APPROACH_STANDOFF):
            o = origin - back * rot[:, 2]
            local = (pts - o) @ rot
            # A finer sampling than the planner's, with half its margin: still no object point inside the hand.
            assert not grasps.hand_points_inside(local, margin=0.0015).any()
            lowest = o[2] + min((corners @ rot.T)[:, 2].min(), (palm_ends @ rot.T)[:, 2].min() - palm_r)
            assert lowest > -obj.rest_height


def test_approaches_are_top_down_or_horizontal_and_come_in_flipped_pairs(box_grasps):
    z = box_grasps.poses[:, :3, 2]
    assert np.all((z[:, 2] < -0.95) | (np.abs(z[:, 2]) < 0.1))
    assert (z[:, 2] < -0.95).any() and (np.abs(z[:, 2]) < 0.1).any()  # both families on a box
    n = len(box_grasps) // 2
    first, second = box_grasps.poses[:n], box_grasps.poses[n:]
    np.testing.assert_allclose(second[:, :3, 3], first[:, :3, 3])
    np.testing.assert_allclose(second[:, :3, 2], first[:, :3, 2])
    np.testing.assert_allclose(second[:, :3, 1], -first[:, :3, 1])


def test_an_object_wider_than_the_gripper_gets_no_grasp():
    wide = object_spec.box("wide_cube", (0.06, 0.06, 0.06), mass=0.5)
    assert len(grasps.sample_grasps(wide)) == 0


def test_counts_say_which_filter_left_no_grasp():
    # A 6 x 6 x 2 cm slab: pairs across it pass every contact and pad test, and some hand poses clear the object,
    # but with the TCP at mid-height (1 cm) the fingertips reach below the table top: the table test leaves none.
    counts = {}
    assert len(grasps.sample_grasps(object_spec.box("slab", (0.03, 0.03, 0.01), mass=0.1), counts=counts)) == 0
    assert list(counts) == list(grasps.FILTERS)
    assert counts["faces under the whole pads"] > 0 and counts["hand clear of the object"] > 0
    assert counts["hand clear of the table"] == 0 and counts["collision-free"] == 0
    # Wider than the gripper: no antipodal pair at all, and the counts stop there.
    counts = {}
    grasps.sample_grasps(object_spec.box("wide_cube", (0.06, 0.06, 0.06), mass=0.5), counts=counts)
    assert counts == {"antipodal pairs": 0}


def test_counts_of_a_graspable_box_end_at_its_collision_free_candidates(box_grasps):
    counts = {}
    again = grasps.sample_grasps(object_spec.TEST_BOX, seed=0, counts=counts)
    np.testing.assert_array_equal(again.poses, box_grasps.poses)  # counting changes nothing
    assert list(counts) == list(grasps.FILTERS)
    assert counts["collision-free"] <= min(counts["hand clear of the object"], counts["hand clear of the table"])
    assert counts["collision-free"] >= len(box_grasps) // 2  # half are spread over them, the other half their flips
