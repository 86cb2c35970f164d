"""`method=amf_mse`: AMF with squared-error inputs (paper App. F).

`method.num_models` (10 in the paper, configs/method/amf_mse.yaml) deterministic next-state
models, differently initialised and each trained on its own batch D'_i of L' transitions from
the replay buffer (N' epochs of minibatches, Adam at `method.model.adam_lr`). The K inputs are
the squared errors e^j = mean_o (ŷ_j − y)² of the batch's true next states (normalised, or Δs
with `method.model_target=delta`), fused by the α-mean of positive values (eq. 4–5; α → −∞
is the max, +∞ the min); α is meta-learned as in AMF, then eq. 16 normalises.

Decision: e^j is floored at 1e-12 before the α-mean, whose log-domain form needs e > 0.
"""

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from amf_jax import fusion, networks, replay
from amf_jax.intrinsic import amf, deterministic

_FLOOR = 1e-12


class MSEState(NamedTuple):
    """models: K deterministic MLPs (leaves [K, ...]); opt_state: their Adam state; alpha: []."""

    models: Any
    opt_state: Any
    alpha: jax.Array


def make(cfg, obs_size: int, action_size: int) -> dict:
    k = cfg.method.num_models
    mcfg = cfg.method.model
    target = cfg.method.model_target
    ens = deterministic.make(cfg, obs_size + action_size, obs_size, k)

    def init(key):
        models, opt_state = ens.init(key)
        return MSEState(
            models, opt_state, jnp.asarray(cfg.method.alpha_init, networks.default_float())
        )

    def update(state, replay_state, obs_stats, key):
        key_sample, key_fit = jax.random.split(key)
        keys = jax.random.split(key_sample, k)
        batch = jax.vmap(lambda kk: replay.sample(replay_state, kk, mcfg.batch_size))(keys)
        x, y = amf.model_io(batch.obs, batch.action, batch.next_obs, obs_stats, target)
        models, opt_state, loss = ens.fit(state.models, state.opt_state, x, y, key_fit)
        return state._replace(models=models, opt_state=opt_state), {"model/mse": loss}

    def reward_input(state, traj, obs_stats):
        x, y = amf.traj_io(traj, obs_stats, target)
        err = deterministic.squared_error(ens.predict(state.models, x), y[None])  # [K, N]
        return jax.lax.stop_gradient(err.reshape((k,) + traj.reward.shape))

    def fuse(alpha, inputs):
        return fusion.alpha_mean(jnp.maximum(inputs, _FLOOR), alpha, axis=0)

    def metrics(state, inputs):
        return {"amf/alpha": state.alpha, "intrinsic/input_mean": jnp.mean(inputs, axis=(1, 2))}

    return dict(
        init=init,
        update=update,
        reward_input=reward_input,
        fuse=fuse,
        meta_params=lambda state: state.alpha,
        with_meta_params=lambda state, p: state._replace(alpha=p),
        metrics=metrics,
        learns_meta=True,
    )
