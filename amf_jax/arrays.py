"""Array helpers shared by the compiled core."""

import jax


def merge_leading(x: jax.Array, n: int = 2) -> jax.Array:
    """The first n axes merged into one: [d_1, …, d_n, ...] -> [d_1·…·d_n, ...].

    A rollout's [T, E, ...] becomes [T·E, ...]; an ensemble's [K, M, ...] becomes [K·M, ...].
    """
    return x.reshape((-1,) + x.shape[n:])
