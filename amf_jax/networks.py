"""Policy and critics (paper App. D): MLPs of two hidden layers of 64 with tanh; the plain MLP
that the dynamics ensemble and the intrinsic modules vmap; the LAPACK-free orthogonal init.

Each network is a `Network(init, apply)` pair of pure functions over a flax params pytree.
"""

from collections.abc import Callable, Sequence
from typing import Any, NamedTuple

import flax.linen as nn
import jax
import jax.numpy as jnp

Params = Any


class Network(NamedTuple):
    """A pure network: `init(key) -> params`, `apply(params, x) -> outputs`."""

    init: Callable[[jax.Array], Params]
    apply: Callable[..., Any]


def _gram_schmidt_q(a: jax.Array) -> jax.Array:
    """Q of the thin QR of a [m, n] (m >= n) with a positive diagonal of R.

    Classical Gram–Schmidt applied twice per column (CGS2), in plain jnp ops: under `vmap`
    (seeds side by side) a LAPACK QR becomes a batched FFI call, and several of those running
    at once can deadlock XLA's CPU thread pool.
    """
    m, n = a.shape
    cols = jnp.arange(n)

    def column(j, q):
        v = a[:, j]
        for _ in range(2):  # re-orthogonalise once: CGS2 is as accurate as Householder here
            mask = (cols < j).astype(a.dtype)
            v = v - q @ (mask * (q.T @ v))
        return q.at[:, j].set(v / jnp.linalg.norm(v))

    return jax.lax.fori_loop(0, n, column, jnp.zeros((m, n), a.dtype))


def orthogonal(scale: float = 1.0):
    """Orthogonal initialiser for [fan_in, fan_out] kernels, as `jax.nn.initializers.orthogonal`
    draws it (same Gaussian matrix, same sign convention), without a LAPACK call."""

    def init(key, shape, dtype=jnp.float32):
        n_rows, n_cols = shape
        tall = (n_cols, n_rows) if n_rows < n_cols else (n_rows, n_cols)
        q = _gram_schmidt_q(jax.random.normal(key, tall, dtype))
        if n_rows < n_cols:
            q = q.T
        return scale * q

    return init


def default_float():
    """JAX's default float at trace time: float32, or float64 under `jax_enable_x64` (which a
    notebook may turn on after importing amf_jax)."""
    return jax.dtypes.canonicalize_dtype(jnp.float64)


def mlp_init(key: jax.Array, sizes: Sequence[int], w_inits: Sequence | None = None) -> tuple:
    """A plain MLP's parameters: one {"w": [in, out], "b": [out]} dict per dense layer.

    sizes = (in, *hidden, out); weights from `w_inits`, one initialiser per layer (default
    Glorot-uniform), in JAX's default float; biases zero. A tuple of arrays, so an ensemble is
    `vmap(mlp_init)` over keys.
    """
    n_layers = len(sizes) - 1
    keys = jax.random.split(key, n_layers)
    if w_inits is None:
        w_inits = [jax.nn.initializers.glorot_uniform()] * n_layers
    dtype = default_float()
    return tuple(
        {"w": w_init(k, (n_in, n_out), dtype), "b": jnp.zeros((n_out,))}
        for w_init, k, n_in, n_out in zip(w_inits, keys, sizes[:-1], sizes[1:], strict=True)
    )


def mlp_apply(params: tuple, x: jax.Array, activation: Callable = jnp.tanh) -> jax.Array:
    """Dense layers of :func:`mlp_init` with `activation` between them, linear output.

    x [..., in] -> [..., out].
    """
    h = x
    for layer in params[:-1]:
        h = activation(h @ layer["w"] + layer["b"])
    return h @ params[-1]["w"] + params[-1]["b"]


class MLP(nn.Module):
    """Dense layers with tanh between them and a linear output layer (policy and critics).

    Kept beside :func:`mlp_init`: flax derives each layer's key from its name and nests the
    params in a dict, so one key draws other numbers (and checkpoints another tree) here.
    """

    hidden: Sequence[int]
    out: int
    out_scale: float = 1.0

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        dtype = default_float()  # flax's own param_dtype stays float32 even under x64
        for width in self.hidden:
            layer = nn.Dense(width, kernel_init=orthogonal(jnp.sqrt(2.0)), param_dtype=dtype)
            x = jnp.tanh(layer(x))
        return nn.Dense(self.out, kernel_init=orthogonal(self.out_scale), param_dtype=dtype)(x)


class _GaussianPolicy(nn.Module):
    action_size: int
    hidden: Sequence[int]

    @nn.compact
    def __call__(self, obs: jax.Array) -> tuple[jax.Array, jax.Array]:
        mean = MLP(self.hidden, self.action_size, out_scale=0.01)(obs)
        log_std = self.param("log_std", nn.initializers.zeros, (self.action_size,))
        return mean, jnp.broadcast_to(log_std, mean.shape)


def make_policy(obs_size: int, action_size: int, hidden: Sequence[int] = (64, 64)) -> Network:
    """Gaussian policy with a state-independent log-std initialised to 0 (docs/design.md §1.4).

    `apply(params, obs [..., O]) -> (mean [..., A], log_std [..., A])`.
    """
    module = _GaussianPolicy(action_size, tuple(hidden))
    return Network(
        init=lambda key: module.init(key, jnp.zeros((obs_size,))),
        apply=module.apply,
    )


def make_value(obs_size: int, hidden: Sequence[int] = (64, 64)) -> Network:
    """State-value critic. `apply(params, obs [..., O]) -> [...]`."""
    module = MLP(tuple(hidden), 1)
    return Network(
        init=lambda key: module.init(key, jnp.zeros((obs_size,))),
        apply=lambda params, obs: module.apply(params, obs)[..., 0],
    )


def gaussian_log_prob(mean: jax.Array, log_std: jax.Array, x: jax.Array) -> jax.Array:
    """log N(x; mean, diag(exp(log_std)^2)) summed over the last axis. [..., A] -> [...]."""
    z = (x - mean) * jnp.exp(-log_std)
    return jnp.sum(-0.5 * z**2 - log_std - 0.5 * jnp.log(2.0 * jnp.pi), axis=-1)


def gaussian_entropy(log_std: jax.Array) -> jax.Array:
    """Entropy of a diagonal Gaussian. [..., A] -> [...]."""
    return jnp.sum(log_std + 0.5 * jnp.log(2.0 * jnp.pi * jnp.e), axis=-1)
