"""K deterministic next-state models (MLP(64, 64, tanh) of the normalised [s; a]), each fitted
by Adam on squared error over its own batch; shared by `amf_mse` and `disagreement`.

The models are one base network's parameters stacked on a leading K axis (independent
initialisation per model); the fit is `common.fit` vmapped over K. The Adam moments persist
across iterations (they are part of the method's state).
"""

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import optax

from amf_jax import networks
from amf_jax.intrinsic import common


class Ensemble(NamedTuple):
    init: Any  # key -> (params [K, ...], opt_state)
    fit: Any  # (params, opt_state, x [K, N, I], y [K, N, O], key) -> (params, opt_state, loss)
    predict: Any  # (params, x [B, I]) -> [K, B, O]


def squared_error(pred: jax.Array, y: jax.Array) -> jax.Array:
    """Mean over the O state dimensions of (pred − y)². [..., O] -> [...]."""
    return jnp.mean((pred - y) ** 2, axis=-1)


def make(cfg, in_size: int, out_size: int, k: int) -> Ensemble:
    mcfg = cfg.method.model
    sizes = (in_size, *mcfg.hidden, out_size)
    tx = optax.adam(mcfg.adam_lr)

    def init(key):
        params = jax.vmap(lambda kk: networks.mlp_init(kk, sizes))(jax.random.split(key, k))
        return params, jax.vmap(tx.init)(params)

    def loss(p, mb):
        x, y = mb
        return jnp.mean(squared_error(networks.mlp_apply(p, x), y))

    def fit(params, opt_state, x, y, key):
        one = lambda p, s, xi, yi, kk: common.fit(  # noqa: E731
            p, s, tx, loss, (xi, yi), kk, mcfg.epochs, mcfg.minibatch_size
        )
        params, opt_state, losses = jax.vmap(one)(params, opt_state, x, y, jax.random.split(key, k))
        return params, opt_state, jnp.mean(losses)

    def predict(params, x):
        return jax.vmap(networks.mlp_apply, in_axes=(0, None))(params, x)

    return Ensemble(init, fit, predict)
