"""Adaptive multi-model fusion (the paper's method, §3.4 and App. C).

K Gaussian dynamics models with EM mixing weights q, trained by a trust-region step from the
replay buffer; the intrinsic inputs are the 1-step log-likelihood ratios of eq. 15,
r^j = log Σ_i q_i P_φi^(l)(s'|s,a) − log P_φj^(l−1)(s'|s,a), fused by the α-mean.
"""

from typing import NamedTuple

import jax
import jax.numpy as jnp

from amf_jax import dynamics, fusion, replay, running_stats


class AMFState(NamedTuple):
    """models: φ^(l); prev_models: φ^(l−1) (the 1-step snapshot); q: [K]; alpha: []."""

    models: dynamics.EnsembleParams
    prev_models: dynamics.EnsembleParams
    q: jax.Array
    alpha: jax.Array


def model_io(obs, action, next_obs, stats: running_stats.RunningStats, target: str):
    """Model input [normalised s; a] and target (normalised s', or Δs / std). Leaves [..., ·]."""
    s = running_stats.normalize(stats, obs)
    x = jnp.concatenate([s, action], axis=-1)
    if target == "next":
        y = running_stats.normalize(stats, next_obs)
    else:
        y = (next_obs - obs) / running_stats.std(stats)
    return x, y


def make(cfg, obs_size: int, action_size: int) -> dict:
    mcfg = cfg.method.model
    k = cfg.method.num_models
    mcfg = type(mcfg)(**{**mcfg.__dict__, "num_models": k})
    target = cfg.method.model_target
    fuse_name = cfg.method.fusion

    def init(key):
        models = dynamics.init(key, obs_size + action_size, obs_size, mcfg)
        return AMFState(models, models, jnp.full((k,), 1.0 / k), jnp.asarray(cfg.method.alpha_init))

    def update(state, replay_state, obs_stats, key):
        key_sample, key_fit = jax.random.split(key)
        keys = jax.random.split(key_sample, k)
        batch = jax.vmap(lambda kk: replay.sample(replay_state, kk, mcfg.batch_size))(keys)
        x, y = model_io(batch.obs, batch.action, batch.next_obs, obs_stats, target)
        models, q, metrics = dynamics.update(state.models, state.q, x, y, key_fit, mcfg)
        return state._replace(models=models, prev_models=state.models, q=q), metrics

    def reward_input(state, traj, obs_stats):
        lead = traj.reward.shape
        flat = lambda a: a.reshape((-1,) + a.shape[len(lead) :])  # noqa: E731
        x, y = model_io(
            flat(traj.raw_obs), flat(traj.env_action), flat(traj.raw_next_obs), obs_stats, target
        )
        log_p = dynamics.log_probs(state.models, x, y)
        mixture = dynamics.mixture_log_likelihood(log_p, state.q)
        log_p_prev = dynamics.log_probs(state.prev_models, x, y)
        r_j = mixture[None] - log_p_prev
        return jax.lax.stop_gradient(r_j.reshape((k,) + lead))

    def fuse(alpha, inputs):
        if fuse_name in ("alpha", "fixed"):
            return fusion.alpha_fuse(inputs, alpha, axis=0)
        return fusion.STATIC_FUSIONS[fuse_name](inputs, axis=0)

    return dict(
        init=init,
        update=update,
        reward_input=reward_input,
        fuse=fuse,
        meta_params=lambda state: state.alpha,
        with_meta_params=lambda state, p: state._replace(alpha=p),
        learns_meta=fuse_name == "alpha",
    )
