"""Running mean and variance (parallel Welford/Chan update) for observation normalisation."""

from typing import NamedTuple

import jax
import jax.numpy as jnp


class RunningStats(NamedTuple):
    """Count, mean and sum of squared deviations of everything seen so far. mean, m2: [O]."""

    count: jax.Array
    mean: jax.Array
    m2: jax.Array


def init(size: int) -> RunningStats:
    return RunningStats(jnp.zeros(()), jnp.zeros((size,)), jnp.zeros((size,)))


def update(stats: RunningStats, x: jax.Array) -> RunningStats:
    """Merge a batch x [N, O] into the statistics (Chan et al.'s pairwise formula)."""
    n = jnp.asarray(x.shape[0], stats.mean.dtype)
    batch_mean = jnp.mean(x, axis=0)
    batch_m2 = jnp.sum((x - batch_mean) ** 2, axis=0)
    total = stats.count + n
    delta = batch_mean - stats.mean
    mean = stats.mean + delta * n / total
    m2 = stats.m2 + batch_m2 + delta**2 * stats.count * n / total
    return RunningStats(total, mean, m2)


def std(stats: RunningStats, eps: float = 1e-8) -> jax.Array:
    """Standard deviation of what was seen; 1 until two samples were seen (no scaling)."""
    var = stats.m2 / jnp.maximum(stats.count, 1.0)
    return jnp.where(stats.count > 1, jnp.sqrt(var + eps), 1.0)


def normalize(stats: RunningStats, x: jax.Array, clip: float = 10.0) -> jax.Array:
    """(x − mean) / std, clipped to ±clip. x [..., O]."""
    return jnp.clip((x - stats.mean) / std(stats), -clip, clip)
