"""`method=disagreement` (Pathak, Gandhi & Gupta 2019): variance of K deterministic models.

`method.num_models` (5 in the paper, configs/method/disagreement.yaml) next-state models of
the normalised [s; a], differently initialised. The paper runs this method without a replay
buffer, so every model phase fits them on the newest L' = `method.model.batch_size`
transitions (at the paper's sizes exactly the previous rollout, 2048 = L), each model with its
own shuffle (N' epochs, minibatches of L'_mini, Adam). The intrinsic reward is the variance
across the K models of the predicted next state, averaged over the state dimensions:
r = mean_o Var_j ŷ_j,o(s, a) — it does not look at the true s'.
"""

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from amf_jax.intrinsic import amf, common, deterministic


class DisagreementState(NamedTuple):
    """models: K MLPs (leaves [K, ...]); opt_state: their Adam state; meta: [] placeholder."""

    models: Any
    opt_state: Any
    meta: jax.Array


def variance(pred: jax.Array) -> jax.Array:
    """mean_o Var_j pred[j, ..., o], population variance over K. [K, ..., O] -> [...]."""
    return jnp.mean(jnp.var(pred, axis=0), axis=-1)


def make(cfg, obs_size: int, action_size: int) -> dict:
    k = cfg.method.num_models
    mcfg = cfg.method.model
    target = cfg.method.model_target
    ens = deterministic.make(cfg, obs_size + action_size, obs_size, k)

    def init(key):
        models, opt_state = ens.init(key)
        return DisagreementState(models, opt_state, jnp.zeros(()))

    def update(state, replay_state, obs_stats, key):
        batch = common.newest(replay_state, mcfg.batch_size)
        x, y = amf.model_io(batch.obs, batch.action, batch.next_obs, obs_stats, target)
        tile = lambda a: jnp.broadcast_to(a, (k,) + a.shape)  # noqa: E731
        models, opt_state, loss = ens.fit(state.models, state.opt_state, tile(x), tile(y), key)
        return state._replace(models=models, opt_state=opt_state), {"model/mse": loss}

    def reward_input(state, traj, obs_stats):
        x, _ = amf.traj_io(traj, obs_stats, target)
        r = variance(ens.predict(state.models, x))
        return jax.lax.stop_gradient(r.reshape((1,) + traj.reward.shape))

    return {**common.bonus_method(init, update, reward_input), "replay_window": mcfg.batch_size}
