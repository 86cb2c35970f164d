"""Replay buffer (FIFO, uniform sampling) and running statistics against NumPy."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from amf_jax import replay, running_stats


def _tr(start, n):
    x = jnp.arange(start, start + n, dtype=jnp.float32)[:, None]
    return replay.Transitions(jnp.tile(x, (1, 2)), x, x + 0.5)


def test_push_is_fifo_and_overwrites_oldest():
    state = replay.init(5, 2, 1)
    push = jax.jit(replay.push)
    state = push(state, _tr(0, 3))
    assert int(state.size) == 3 and int(state.insert) == 3
    state = push(state, _tr(3, 3))  # 6 items into 5 slots: item 0 is gone
    assert int(state.size) == 5 and int(state.insert) == 1
    assert sorted(np.asarray(state.action[:, 0]).tolist()) == [1, 2, 3, 4, 5]
    np.testing.assert_array_equal(state.next_obs[:, 0], state.action[:, 0] + 0.5)
    with pytest.raises(ValueError, match="capacity"):
        replay.push(state, _tr(0, 6))


def test_sample_is_uniform_over_filled_part():
    state = replay.push(replay.init(100, 2, 1), _tr(0, 10))
    batch = jax.jit(replay.sample, static_argnums=2)(state, jax.random.PRNGKey(0), 20000)
    values = np.asarray(batch.action[:, 0])
    assert set(values.tolist()) <= set(range(10))
    counts = np.bincount(values.astype(int), minlength=10)
    # Each of the 10 filled slots has p = 0.1: 2000 expected, sd ≈ 42.
    assert np.all(np.abs(counts - 2000) < 250)
    np.testing.assert_array_equal(batch.obs[:, 0], batch.action[:, 0])


def test_running_stats_match_numpy_over_several_batches():
    rng = np.random.default_rng(0)
    data = [rng.normal(3.0, 2.0, size=(n, 4)) for n in (7, 50, 1, 300)]
    stats = running_stats.init(4)
    for x in data:
        stats = jax.jit(running_stats.update)(stats, jnp.asarray(x, jnp.float32))
    allx = np.concatenate(data)
    np.testing.assert_allclose(stats.mean, allx.mean(0), rtol=1e-5)
    np.testing.assert_allclose(running_stats.std(stats), allx.std(0), rtol=1e-4)
    z = running_stats.normalize(stats, jnp.asarray(allx, jnp.float32))
    np.testing.assert_allclose(np.mean(z, 0), 0.0, atol=1e-4)
