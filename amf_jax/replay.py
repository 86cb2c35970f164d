"""Jittable FIFO replay buffer of raw transitions (s, a, s') as a pytree of fixed-size arrays.

The buffer stores raw observations; callers normalise at use (docs/design.md §1, decisions).
"""

from typing import NamedTuple

import jax
import jax.numpy as jnp


class ReplayState(NamedTuple):
    """obs, next_obs: [C, O]; action: [C, A]; insert: next write slot; size: filled slots."""

    obs: jax.Array
    action: jax.Array
    next_obs: jax.Array
    insert: jax.Array
    size: jax.Array


class Transitions(NamedTuple):
    obs: jax.Array
    action: jax.Array
    next_obs: jax.Array


def init(capacity: int, obs_size: int, action_size: int) -> ReplayState:
    if capacity < 1:
        raise ValueError(f"replay capacity must be >= 1, got {capacity}")
    return ReplayState(
        obs=jnp.zeros((capacity, obs_size)),
        action=jnp.zeros((capacity, action_size)),
        next_obs=jnp.zeros((capacity, obs_size)),
        insert=jnp.zeros((), jnp.int32),
        size=jnp.zeros((), jnp.int32),
    )


def push(state: ReplayState, batch: Transitions) -> ReplayState:
    """Append N transitions, overwriting the oldest when full. batch leaves: [N, ...], N <= C."""
    capacity = state.obs.shape[0]
    n = batch.obs.shape[0]
    if n > capacity:
        raise ValueError(f"cannot push {n} transitions into a buffer of capacity {capacity}")
    idx = (state.insert + jnp.arange(n)) % capacity
    return ReplayState(
        obs=state.obs.at[idx].set(batch.obs),
        action=state.action.at[idx].set(batch.action),
        next_obs=state.next_obs.at[idx].set(batch.next_obs),
        insert=(state.insert + n) % capacity,
        size=jnp.minimum(state.size + n, capacity),
    )


def sample(state: ReplayState, key: jax.Array, batch_size: int) -> Transitions:
    """Uniform sample with replacement from the filled part. Leaves [batch_size, ...]."""
    idx = jax.random.randint(key, (batch_size,), 0, jnp.maximum(state.size, 1))
    return Transitions(state.obs[idx], state.action[idx], state.next_obs[idx])
