"""The replay's two layouts (`learn/replay.py`): a linked buffer, whose next observations are references to
other rows' clouds, samples bitwise the copy layout's batches from the same rows, masks and keys."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from gatac_jax.env import pointcloud
from gatac_jax.learn import replay
from gatac_jax.learn.pointnet2 import PRESETS

N = 32  # points per cloud
T, B = 7, 5  # steps and envs of a synthetic rollout: T x B rows, time-major, as `episodes.training_episodes`


def rollout(rng, encoder=None, objects=True, min_len=1, holes=0.1, mismatch=True):
    """Rows (T * B, ...) and mask of B episodes of different lengths (1..T policy steps: T is the horizon, so
    those end timed out, the others terminal), as `episodes.training_episodes` makes them: row (t, b) holds cloud
    t and cloud t + 1 of env b; after the episode's end the env is frozen (its later clouds repeat) and the mask
    drops the rows. `holes`: the share of other rows the mask drops (as `trainer.finite_rows` may), so a row's
    successor is missing. With `mismatch`, one row's next cloud differs from its successor's cloud by one bit.
    Some clouds are empty (all-False mask, zero points), one holds a NaN and one a -0."""
    lengths = rng.integers(min_len, T + 1, size=B)
    points = rng.normal(0, 0.1, (T + 1, B, N, 3)).astype(np.float16)
    valid = np.broadcast_to((rng.random((T + 1, B)) > 0.15)[..., None], (T + 1, B, N)).copy()
    points[~valid] = 0
    points[2, 0, 3, 1] = np.nan
    points[1, 1, 0, 0] = -0.0
    groups = {}
    if encoder is not None:
        for k, (shape, dtype) in replay.group_spec(encoder).items():
            high = 2 if dtype == jnp.bool_ else N
            groups[k] = rng.integers(0, high, (T + 1, B) + shape).astype(dtype)
    remaining = np.broadcast_to((T - np.arange(T + 1, dtype=np.float32))[:, None], (T + 1, B)).copy()
    clouds = {"points": points, "valid": valid, "remaining": remaining, **groups}
    for b, length in enumerate(lengths):  # frozen after the last step
        for v in clouds.values():
            v[length + 1:, b] = v[length, b]
    t = np.arange(T)[:, None]
    mask = t < lengths[None]
    terminal = (t == lengths[None] - 1) & (lengths[None] < T)
    mask &= rng.random((T, B)) > holes
    rows = {k: v[:-1] for k, v in clouds.items()}
    rows.update({"next_" + k: v[1:].copy() for k, v in clouds.items()})
    if mismatch:
        b = int(np.argmax(lengths >= 3))
        bits = rows["next_points"][0, b].view(np.uint16)
        bits[0, 0] ^= 1
    rows.update({
        "action": rng.normal(size=(T, B, 6)).astype(np.float32),
        "expert_action": rng.normal(size=(T, B, 6)).astype(np.float32),
        "goal": rng.normal(size=(T, B, 7)).astype(np.float32), "reward": (terminal & (rng.random(B) > 0.5)) * 1.0,
        "terminal": terminal * 1.0, "expert": rng.random((T, B)) > 0.5, "expert_episode": rng.random((T, B)) > 0.5,
        "dart": rng.random((T, B)) > 0.8, "success": rng.random((T, B)) > 0.5})
    rows["reward"] = rows["reward"].astype(np.float32)
    rows["terminal"] = rows["terminal"].astype(np.float32)
    if objects:
        rows.update(object_id=rng.integers(0, 9, (T, B)).astype(np.int32),
                    object_pose=rng.normal(size=(T, B, 7)).astype(np.float32))
    flat = {k: jnp.asarray(v.reshape((T * B,) + v.shape[2:])) for k, v in rows.items()}
    return flat, jnp.asarray(mask.reshape(-1))


def assert_bitwise_equal(a, b, where=""):
    assert sorted(a) == sorted(b), where
    for k in a:
        x, y = np.asarray(a[k]), np.asarray(b[k])
        assert x.dtype == y.dtype and x.shape == y.shape, (where, k)
        assert x.tobytes() == y.tobytes(), (where, k)


add = jax.jit(replay.add, static_argnames="envs")
sample = jax.jit(replay.sample, static_argnums=2)
mixture = jax.jit(replay.sample_mixture, static_argnums=3)


def fill_and_compare(rng, capacity, finals, iterations, encoder=None, objects=True, **episodes):
    """Writes the same rollouts into copy and linked buffers (expert and online, as the trainer does), comparing
    samples after every add; returns the linked buffers and the differences found (one per iteration at most)."""
    copies = [replay.init(capacity, N, encoder, objects) for _ in range(2)]
    linked = [replay.init(capacity, N, encoder, objects, layout="linked", finals=finals) for _ in range(2)]
    differed = []
    for i in range(iterations):
        rows, mask = rollout(rng, encoder, objects, **episodes)
        which = int(rng.random() > 0.5)
        copies[which] = add(copies[which], rows, mask, envs=B)
        linked[which] = add(linked[which], rows, mask, envs=B)
        assert int(copies[which].insert) == int(linked[which].insert)
        assert int(copies[which].size) == int(linked[which].size)
        key = jax.random.PRNGKey(i)
        pairs = [(sample(copies[which], key, 64), sample(linked[which], key, 64)),
                 (mixture(*copies, key, 48), mixture(*linked, key, 48))]
        try:
            for a, b in pairs:
                assert_bitwise_equal(a, b, f"iteration {i}")
        except AssertionError as err:
            differed.append(str(err))
    return linked, differed


@pytest.mark.parametrize("encoder, objects", [(None, True), (PRESETS["cpu"], False)])
def test_linked_replay_samples_bitwise_the_copy_layouts_batches(encoder, objects):
    rng = np.random.default_rng(0)
    capacity = 48  # ~18 rows an add: the ring wraps ~5 times
    linked, differed = fill_and_compare(rng, capacity, finals=capacity, iterations=24, encoder=encoder,
                                        objects=objects)
    assert differed == []
    assert all(int(b.lost) == 0 for b in linked)
    assert all(int(b.written) > 2 * capacity for b in linked)  # both wrapped
    # Most next observations are references to another row's cloud, not final clouds.
    refs = np.asarray(linked[0].data["next"][:int(linked[0].size)])
    assert 0.3 < np.mean(refs < capacity) < 0.95


def test_too_few_final_clouds_are_counted_as_lost():
    """With F below the episodes in the buffer, final clouds are overwritten while their rows stay: `lost` counts
    those rows, and exactly then can the samples differ (only in their next observation)."""
    rng = np.random.default_rng(1)
    linked, differed = fill_and_compare(rng, 48, finals=4, iterations=12)
    assert sum(int(b.lost) for b in linked) > 0 and differed
    assert all("'next_" in message for message in differed), differed
    rng = np.random.default_rng(1)
    # Whole episodes of T rows each need one final cloud: F = 12 spans 84 rows, more than the 48 in the buffer.
    linked, differed = fill_and_compare(rng, 48, finals=12, iterations=12, min_len=T, holes=0, mismatch=False)
    assert sum(int(b.lost) for b in linked) == 0 and differed == []


def test_a_mixed_validity_mask_is_counted_as_lost():
    rows, mask = rollout(np.random.default_rng(2))
    rows["valid"] = rows["valid"].at[0, 1].set(~rows["valid"][0, 1])
    buf = add(replay.init(64, N, layout="linked"), rows, mask, envs=B)
    assert int(buf.lost) == int(mask[0])


def test_regularised_clouds_have_one_validity_flag():
    """The linked layout keeps one bool per cloud: `pointcloud.regularise`'s mask is all-True or all-False."""
    points = jax.random.normal(jax.random.PRNGKey(0), (200, 3))
    for count in (0, 1, 7, 64, 200):
        valid = jnp.arange(200) < count
        _, out = pointcloud.regularise(points, valid, 64, jax.random.PRNGKey(count))
        assert bool(jnp.all(out == (count > 0)))


def test_bytes_per_transition():
    cpu = PRESETS["cpu"]
    assert replay.transition_bytes(1024) == 14_432
    assert replay.transition_bytes(1024, objects=True) == 14_464
    assert replay.transition_bytes(1024, cpu, objects=True) == 16_864
    assert replay.transition_bytes(1024, objects=True, layout="linked") == pytest.approx(7_045.625)
    assert replay.transition_bytes(1024, cpu, objects=True, layout="linked") == pytest.approx(8_395.625)
    capacity = 800
    for encoder in (None, cpu):
        buf = jax.eval_shape(lambda: replay.init(capacity, 1024, encoder, True, layout="linked"))
        per_row = replay.transition_bytes(1024, encoder, True, layout="linked")
        assert replay.buffer_bytes(buf) == capacity * per_row + 4 * 5  # + the five int32 counters
    with pytest.raises(ValueError, match="needs envs"):
        replay.add(replay.init(4, N, layout="linked"), *rollout(np.random.default_rng(0)))
