"""Adaptive multi-model fusion (the paper's method, §3.4 and App. C).

K Gaussian dynamics models with EM mixing weights q, trained by a trust-region step from the
replay buffer; the intrinsic inputs are the 1-step log-likelihood ratios of eq. 15,
r^j = log Σ_i q_i P_φi^(l)(s'|s,a) − log P_φj^(l−1)(s'|s,a), fused by the α-mean.

`method.fusion`: "alpha" (α meta-learned), "fixed" (α held at `method.alpha_init`), or the
static "min", "mean", "max" of the r^j (Fig. 3b). The ensemble part (:func:`kld_ensemble`)
is shared with `surprise` (K = 1) and `amf_nn` (a fusion network instead of the α-mean).

`method.ensemble_weight` w ∈ [0, 1] (beyond the paper) weighs the first part of
r^j = w·[log q_j − log γ_j] + [log P_φj^(l) − log P_φj^(l−1)] (:func:`weighted_inputs`);
w = 1 is eq. 15, w = 0 fuses the K models' learning progress alone.
"""

from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from amf_jax import arrays, dynamics, fusion, model_update, networks, replay, running_stats


class AMFState(NamedTuple):
    """models: φ^(l); prev_models: φ^(l−1) (the 1-step snapshot); q: [K]; alpha: []."""

    models: dynamics.EnsembleParams
    prev_models: dynamics.EnsembleParams
    q: jax.Array
    alpha: jax.Array


class KLDEnsemble(NamedTuple):
    """init(key) -> (models, q); update, reward_input and diagnostics act on any state with
    the fields models, prev_models and q (AMFState, amf_nn's state)."""

    init: Callable
    update: Callable
    reward_input: Callable
    diagnostics: Callable


def model_io(obs, action, next_obs, stats: running_stats.RunningStats, target: str):
    """Model input [normalised s; a] and target (normalised s', or Δs / std). Leaves [..., ·]."""
    s = running_stats.normalize(stats, obs)
    x = jnp.concatenate([s, action], axis=-1)
    if target == "next":
        y = running_stats.normalize(stats, next_obs)
    else:
        y = (next_obs - obs) / running_stats.std(stats)
    return x, y


def traj_io(traj, stats: running_stats.RunningStats, target: str):
    """model_io of a rollout, flattened: x [T·E, O + A], y [T·E, O]."""
    f = lambda a: arrays.merge_leading(a, traj.reward.ndim)  # noqa: E731
    return model_io(f(traj.raw_obs), f(traj.env_action), f(traj.raw_next_obs), stats, target)


def weighted_inputs(mixture: jax.Array, log_p: jax.Array, log_p_prev: jax.Array, w) -> jax.Array:
    """r^j = w·[log q_j − log γ_j] + [log P_φj^(l) − log P_φj^(l−1)], [K, B].

    mixture: log P_K^(l) [B]; log_p, log_p_prev: log P_φj^(l), log P_φj^(l−1) [K, B]; w: a
    float or a tracer (a sweep's lane). log q_j − log γ_j = log P_K^(l) − log P_φj^(l), so at
    w = 1 this is eq. 15's log P_K^(l) − log P_φj^(l−1), computed as eq. 15 is (bit for bit:
    a Python 1 returns it, a traced 1 selects it).
    """
    r_j = mixture[None] - log_p_prev
    if isinstance(w, int | float | np.number) and w == 1:
        return r_j
    parts = w * (mixture[None] - log_p) + (log_p - log_p_prev)
    return jnp.where(w == 1, r_j, parts)


def kld_ensemble(cfg, obs_size: int, action_size: int, k: int) -> KLDEnsemble:
    """The K-model Gaussian ensemble of eq. 10–11 and the r^j of eq. 15 (with the ensemble
    term weighted by `method.ensemble_weight`, :func:`weighted_inputs`)."""
    mcfg = cfg.method.model
    mcfg = type(mcfg)(**{**mcfg.__dict__, "num_models": k})
    target = cfg.method.model_target
    weight = cfg.method.ensemble_weight

    def init(key):
        # q strongly typed in JAX's default float (float64 under jax_enable_x64): a weak type
        # would differ from the iteration's output and compile the iteration twice.
        q = jnp.full((k,), 1.0 / k, dtype=networks.default_float())
        return dynamics.init(key, obs_size + action_size, obs_size, mcfg), q

    def update(state, replay_state, obs_stats, key):
        key_sample, key_fit = jax.random.split(key)
        keys = jax.random.split(key_sample, k)
        batch = jax.vmap(lambda kk: replay.sample(replay_state, kk, mcfg.batch_size))(keys)
        x, y = model_io(batch.obs, batch.action, batch.next_obs, obs_stats, target)
        em_batch = None
        if mcfg.schedule == "phase":
            # A fresh batch of its own for EM (the authors' code); the key is folded off so
            # the models' batches are those of schedule="step".
            fresh = replay.sample(replay_state, jax.random.fold_in(key_sample, k), mcfg.batch_size)
            em_batch = model_io(fresh.obs, fresh.action, fresh.next_obs, obs_stats, target)
        models, q, metrics = model_update.update(
            state.models, state.q, x, y, key_fit, mcfg, em_batch=em_batch
        )
        return state._replace(models=models, prev_models=state.models, q=q), metrics

    def log_likelihoods(state, traj, obs_stats):
        """log P_φj^(l) [K, B], log P_K^(l) [B] and log P_φj^(l−1) [K, B] on the rollout."""
        x, y = traj_io(traj, obs_stats, target)
        log_p = dynamics.log_probs(state.models, x, y)
        mixture = dynamics.mixture_log_likelihood(log_p, state.q)
        return log_p, mixture, dynamics.log_probs(state.prev_models, x, y)

    def reward_input(state, traj, obs_stats):
        log_p, mixture, log_p_prev = log_likelihoods(state, traj, obs_stats)
        r_j = weighted_inputs(mixture, log_p, log_p_prev, weight)
        return jax.lax.stop_gradient(r_j.reshape((k,) + traj.reward.shape))

    def diagnostics(state, traj, obs_stats):
        """What drives the bonus: r^j (eq. 15) = [log q_j − log γ_j] + [log P_φj^(l) −
        log P_φj^(l−1)], γ_j = q_j P_φj^(l) / P_K^(l) the responsibility of model j; the
        first part says how much of the batch model j loses to the mixture, the second its
        learning progress. Batch means, [K] each (unweighted by `method.ensemble_weight`), and
        the fraction of steps on which r^j (weighted, as fused) is the largest of the K."""
        log_p, mixture, log_p_prev = log_likelihoods(state, traj, obs_stats)
        ensemble_term = mixture[None] - log_p  # = log q_j − log γ_j
        progress = log_p - log_p_prev
        r_j = weighted_inputs(mixture, log_p, log_p_prev, weight)
        largest = jax.nn.one_hot(jnp.argmax(r_j, axis=0), k, axis=0)
        return jax.lax.stop_gradient(
            {
                "intrinsic/ensemble_term": jnp.mean(ensemble_term, axis=1),
                "intrinsic/progress": jnp.mean(progress, axis=1),
                "intrinsic/largest_fraction": jnp.mean(largest, axis=1),
            }
        )

    return KLDEnsemble(init, update, reward_input, diagnostics)


def make(cfg, obs_size: int, action_size: int) -> dict:
    k = cfg.method.num_models
    fuse_name = cfg.method.fusion
    ensemble = kld_ensemble(cfg, obs_size, action_size, k)

    def init(key):
        models, q = ensemble.init(key)
        return AMFState(models, models, q, jnp.asarray(cfg.method.alpha_init, q.dtype))

    def fuse(alpha, inputs):
        if fuse_name in ("alpha", "fixed"):
            return fusion.alpha_fuse(inputs, alpha, axis=0)
        return fusion.STATIC_FUSIONS[fuse_name](inputs, axis=0)

    def metrics(state, inputs):
        return {
            "amf/alpha": state.alpha,
            "amf/q": state.q,
            "intrinsic/input_mean": jnp.mean(inputs, axis=(1, 2)),
        }

    return dict(
        init=init,
        update=ensemble.update,
        reward_input=ensemble.reward_input,
        diagnostics=ensemble.diagnostics,
        fuse=fuse,
        meta_params=lambda state: state.alpha,
        with_meta_params=lambda state, p: state._replace(alpha=p),
        metrics=metrics,
        learns_meta=fuse_name == "alpha",
    )
