"""`--replay-layout linked` trains exactly as the copy layout: the same rows, batches, losses and parameters, on
the tiny configuration of test_training.py. The ring's wrap-around is tested row for row in
tests/learn/test_replay.py; this test checks the trainer's wiring. It compiles the linked layout's iteration (the
copy layout's is test_training's program) and runs 2 x 12 iterations."""

import dataclasses

import jax
import numpy as np
from test_training import TINY

from gatac_jax import train
from gatac_jax.learn import replay
from gatac_jax.training import loop
from gatac_jax.training.trainer import init_carry, run_key, schedule_key

ITERATIONS = 12  # ~24 rows an iteration, half of them expert ones: the 300-row buffers fill about halfway


def run(config):
    trainer = loop.trainer_for(run_key(config))
    carry, kinds, hyper = init_carry(config), schedule_key(config), config.hyper()
    metrics = []
    for _ in range(ITERATIONS):
        carry, m = trainer.iteration(carry, hyper, kinds)
        metrics.append({k: float(v) for k, v in m.items()})
    return carry, metrics


def test_a_linked_replay_trains_exactly_like_the_copy_layout(monkeypatch):
    # TINY's episodes have at most 6 rows (--horizon 6): the default F = C / 8 final clouds are too few for the
    # episodes a 300-row buffer holds (`replay_lost` would count them), F = C / 2 is enough.
    monkeypatch.setattr(replay, "FINALS_PER_ROW", 2)
    _, config, _ = train.parse_args(TINY + ["--eval-every", "0"])
    copy_carry, copy_metrics = run(config)
    linked_carry, linked_metrics = run(dataclasses.replace(config, replay_layout="linked"))
    assert isinstance(linked_carry.expert_buffer, replay.LinkedReplay)
    assert [m.pop("replay_lost") for m in linked_metrics] == [0.0] * ITERATIONS
    assert linked_metrics == copy_metrics
    for a, b in zip(jax.tree.leaves(copy_carry.agent), jax.tree.leaves(linked_carry.agent)):
        assert np.asarray(a).tobytes() == np.asarray(b).tobytes()
    for name in ("expert_buffer", "online_buffer"):
        copy_buffer, linked_buffer = getattr(copy_carry, name), getattr(linked_carry, name)
        key = jax.random.PRNGKey(7)
        a, b = replay.sample(copy_buffer, key, 256), replay.sample(linked_buffer, key, 256)
        assert sorted(a) == sorted(b)
        for k in a:
            assert np.asarray(a[k]).tobytes() == np.asarray(b[k]).tobytes(), (name, k)
        refs = np.asarray(linked_buffer.data["next"][:int(linked_buffer.size)])
        assert np.mean(refs < config.replay_capacity) > 0.5  # most next observations are the next row's cloud
    # With F = C / 2 a linked row takes 11,151.5 B here (0.66 of a copy row's 16,864 B; with F = C / 8, 0.50).
    assert replay.buffer_bytes(linked_carry.expert_buffer) < 0.67 * replay.buffer_bytes(copy_carry.expert_buffer)
