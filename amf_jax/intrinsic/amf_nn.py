"""`method=amf_nn`: AMF's K Gaussian models with a fusion network f_ξ (paper §4.2.1, App. E).

f_ξ(r^1..r^K) = w₂ᵀ act(W₁ r + b₁) + b₂: one hidden layer of 2K units (`method.fusion_hidden`
overrides the width), `method.activation` tanh or linear, on the same r^j (eq. 15) that AMF
fuses. ξ is meta-learned by the same meta-step as α (meta.meta_step), with Adam at
`method.meta_lr` (default env.alpha_lr, the paper's δ_α), through eq. 16 as for α.

Decision (the paper is silent): ξ starts from Glorot-uniform weights and zero biases, so the
initial fusion is a random (for tanh, near-linear) combination of the r^j, not their mean.
"""

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from amf_jax import dynamics, networks
from amf_jax.intrinsic import amf

ACTIVATIONS = {"tanh": jnp.tanh, "linear": lambda x: x}


class AMFNNState(NamedTuple):
    """models, prev_models: φ^(l), φ^(l−1); q: [K]; net: ξ, ({"w": [K, H], "b": [H]},
    {"w": [H, 1], "b": [1]})."""

    models: dynamics.EnsembleParams
    prev_models: dynamics.EnsembleParams
    q: jax.Array
    net: Any


def fusion_net(net: Any, r: jax.Array, activation: str) -> jax.Array:
    """f_ξ over the leading K axis. r [K, ...] -> [...]."""
    x = jnp.moveaxis(r, 0, -1)
    return networks.mlp_apply(net, x, ACTIVATIONS[activation])[..., 0]


def make(cfg, obs_size: int, action_size: int) -> dict:
    k = cfg.method.num_models
    hidden = cfg.method.fusion_hidden or 2 * k
    activation = cfg.method.activation
    ensemble = amf.kld_ensemble(cfg, obs_size, action_size, k)

    def init(key):
        key_models, key_net = jax.random.split(key)
        models, q = ensemble.init(key_models)
        return AMFNNState(models, models, q, networks.mlp_init(key_net, (k, hidden, 1)))

    def metrics(state, inputs):
        return {
            "amf/q": state.q,
            "amf_nn/net_norm": jnp.sqrt(sum(jnp.sum(x**2) for x in jax.tree.leaves(state.net))),
            "intrinsic/input_mean": jnp.mean(inputs, axis=(1, 2)),
        }

    return dict(
        init=init,
        update=ensemble.update,
        reward_input=ensemble.reward_input,
        diagnostics=ensemble.diagnostics,
        fuse=lambda net, inputs: fusion_net(net, inputs, activation),
        meta_params=lambda state: state.net,
        with_meta_params=lambda state, p: state._replace(net=p),
        metrics=metrics,
        learns_meta=True,
    )
