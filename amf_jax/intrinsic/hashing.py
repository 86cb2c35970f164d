"""`method=hashing`: SimHash counts (Tang et al. 2017), bonus 1/√n(φ(s')).

φ(s) = sgn(A·ŝ) ∈ {−1, 1}^k of the running-normalised state ŝ, A [k, O] with N(0, 1)
entries drawn once (k = `method.hash_bits`). Counts live in a count-min sketch: R =
`method.hash_tables` rows of B = `method.hash_buckets` int32 counters, row r indexing a code
by (Σ_i b_i·m_ri) mod B with the bits b ∈ {0, 1}^k and random multipliers m_ri ∈ [0, B)
(a random linear hash of the code); n(φ) is the minimum over rows, exact unless all R rows
collide. The reward of a step is 1/√n of the state it reached, s', counted including the
current batch (as Tang et al. count a batch before computing its bonuses); eq. 16 then
normalises and β (Table 1) weighs it.

The counts are committed in the model phase: every transition pushed into the replay buffer
since the previous model phase is counted once (at the first training iteration the whole
warm-up, App. D's B = 40 batches of the initial policy; one rollout afterwards). Decision:
the new transitions are counted one rollout window at a time, ⌈new / L⌉ windows in a loop,
never the whole buffer at once: under `jax.vmap` over seeds a `lax.cond` between a window and
the whole buffer would become a select of both and hash the whole buffer at every phase. If
exactly `replay_capacity` transitions arrived since the last phase none is counted (the ring
pointer cannot tell), which the trainer never does.
"""

from typing import NamedTuple

import jax
import jax.numpy as jnp

from amf_jax import arrays, networks, running_stats
from amf_jax.intrinsic import common


class HashState(NamedTuple):
    """projection: [k, O] A; multipliers: [R, k] int32; counts: [R, B] int32;
    last_insert: [] the replay insert pointer at the last count; meta: [] placeholder."""

    projection: jax.Array
    multipliers: jax.Array
    counts: jax.Array
    last_insert: jax.Array
    meta: jax.Array


def buckets(state: HashState, s: jax.Array) -> jax.Array:
    """Count-min bucket of each normalised state in every row. s [N, O] -> [N, R] int32."""
    bits = (s @ state.projection.T > 0).astype(jnp.int32)  # [N, k]
    return (bits @ state.multipliers.T) % state.counts.shape[1]


def add_counts(state: HashState, s: jax.Array, weight: jax.Array) -> HashState:
    """counts[r, bucket_r(s_n)] += weight_n. s [N, O], weight [N] int32."""
    b = buckets(state, s)  # [N, R]
    rows = jnp.broadcast_to(jnp.arange(b.shape[1]), b.shape)
    return state._replace(counts=state.counts.at[rows, b].add(weight[:, None]))


def counts_with_batch(state: HashState, s: jax.Array) -> jax.Array:
    """n(φ(s_n)) after adding the batch s itself: min over rows of table + in-batch count.

    s [N, O] -> [N] int32, each >= 1.
    """
    b = buckets(state, s)  # [N, R]
    table = state.counts[jnp.arange(b.shape[1])[None, :], b]  # counts[r, b[n, r]] -> [N, R]
    in_batch = jnp.sum(b[:, None, :] == b[None, :, :], axis=1)  # [N, R]
    return jnp.min(table + in_batch, axis=1)


def make(cfg, obs_size: int, action_size: int) -> dict:
    del action_size
    m = cfg.method
    rollout = cfg.batch_size

    def init(key):
        key_a, key_m = jax.random.split(key)
        return HashState(
            projection=jax.random.normal(key_a, (m.hash_bits, obs_size)),
            multipliers=jax.random.randint(key_m, (m.hash_tables, m.hash_bits), 0, m.hash_buckets),
            counts=jnp.zeros((m.hash_tables, m.hash_buckets), jnp.int32),
            last_insert=jnp.zeros((), jnp.int32),
            meta=jnp.zeros(()),
        )

    def update(state, replay_state, obs_stats, key):
        del key
        capacity = replay_state.obs.shape[0]
        new = (replay_state.insert - state.last_insert) % capacity

        def count_window(j, st):
            # Window j holds the transitions of ages j·L .. (j+1)·L − 1 (age 0 the newest);
            # those younger than `new` count. Every counted age is below capacity (new is),
            # so no slot counts twice.
            age = j * rollout + jnp.arange(rollout)
            idx = (replay_state.insert - 1 - age) % capacity
            s = running_stats.normalize(obs_stats, replay_state.next_obs[idx])
            return add_counts(st, s, (age < new).astype(jnp.int32))

        state = jax.lax.fori_loop(0, (new + rollout - 1) // rollout, count_window, state)
        state = state._replace(last_insert=replay_state.insert)
        return state, {"hash/counted": new.astype(jnp.float32)}

    def reward_input(state, traj, obs_stats):
        lead = traj.reward.shape
        s = running_stats.normalize(obs_stats, arrays.merge_leading(traj.raw_next_obs, len(lead)))
        n = counts_with_batch(state, s)
        bonus = 1.0 / jnp.sqrt(n.astype(networks.default_float()))
        return jax.lax.stop_gradient(bonus.reshape((1,) + lead))

    return common.bonus_method(init, update, reward_input)
