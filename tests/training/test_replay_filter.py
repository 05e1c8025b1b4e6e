"""The trainer keeps rows with a non-finite number out of its replay (one such row would turn every parameter into
NaN at its first update)."""

import jax.numpy as jnp
import numpy as np

from gatac_jax.objects import library
from gatac_jax.training import episodes
from gatac_jax.training.config import with_preset
from gatac_jax.training.trainer import Trainer


def test_a_row_with_a_nan_stays_out_of_the_replay(monkeypatch):
    real = episodes.training_episodes

    def poisoned(*args, **kwargs):  # the first row (env 0, step 0: always a real transition) gets a NaN action
        rows, mask, stats = real(*args, **kwargs)
        return dict(rows, action=rows["action"].at[0].set(jnp.nan)), mask, stats

    monkeypatch.setattr(episodes, "training_episodes", poisoned)
    config = with_preset("cpu", objects="train", object_count=4, num_envs=2, camera="8x8", horizon=4, batch_size=8,
                         updates_per_episode=1, replay_capacity=100, eval_every=0)
    trainer = Trainer(config, library.load("train", count=config.object_count))
    carry, metrics = trainer.iteration(trainer.init(), config.hyper())  # the warm-up: an expert iteration
    assert float(metrics["expert_iteration"]) == 1.0 and float(metrics["transitions"]) > 1
    stored = int(carry.expert_buffer.size)
    assert stored == int(metrics["transitions"]) - 1  # every real row but the poisoned one
    for name, value in carry.expert_buffer.data.items():
        if jnp.issubdtype(value.dtype, jnp.floating):
            assert np.all(np.isfinite(np.asarray(value[:stored], np.float32))), name
