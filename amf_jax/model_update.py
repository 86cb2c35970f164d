"""The model phase of one PPO iteration (Alg. 1 line 8; paper eq. 10–11).

One call of :func:`update` runs N' epochs over each model's own batch D'_i in minibatches,
one `lax.scan`. Every model takes trust-region steps (:mod:`amf_jax.trust_region`) on its
share of eq. 10, and q takes EM steps (eq. 11). `cfg.schedule` says against which values of
the other models and q: ``"phase"`` (default, the authors' code) holds them at iteration l − 1
for the whole phase and installs the new models and q together; ``"step"`` moves them at
every step. The choices the paper leaves open (init, the log q floor, the closed-form Fisher,
the line search) are listed in docs/design.md §1.1.
"""

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp
import optax

from amf_jax import arrays, dynamics, trust_region
from amf_jax import config as config_lib

_LOG_Q_FLOOR = -69.0  # log(1e-30)


class StepContext(NamedTuple):
    """What every model sees of the others at one step, from the start-of-step values."""

    log_q: jax.Array  # [K] floored log mixing weights
    log_others: jax.Array  # [K, M] log Σ_{j≠i} q_j P_j(y_b|x_b) on model i's minibatch
    q_new: jax.Array  # [K] EM update (eq. 11) on the union of the minibatches
    nll: jax.Array  # [] mean negative mixture log-likelihood on that union


def _cross_log_probs(params: dynamics.EnsembleParams, x: jax.Array, y: jax.Array) -> jax.Array:
    """Every model on every model's batch. x [K, M, I], y [K, M, O] -> [K (model j), K (batch
    i), M]."""
    k, m = x.shape[:2]
    flat_x, flat_y = arrays.merge_leading(x), arrays.merge_leading(y)
    return dynamics.log_probs(params, flat_x, flat_y).reshape(k, k, m)


def _log_others(log_p: jax.Array, log_q: jax.Array) -> jax.Array:
    """log Σ_{j≠i} q_j P_j(y_b|x_b) on model i's batch. log_p [K, K, M], log_q [K] -> [K, M]
    (−inf when K = 1)."""
    k = log_q.shape[0]
    weighted = log_q[:, None, None] + log_p
    self_term = jnp.eye(k, dtype=bool)[:, :, None]
    return jax.nn.logsumexp(jnp.where(self_term, -jnp.inf, weighted), axis=0)


def floored_log_q(q: jax.Array) -> jax.Array:
    """log q, floored at log(1e-30) so an underflowed weight keeps a finite gradient. [K]."""
    return jnp.maximum(jnp.log(q), _LOG_Q_FLOOR)


def step_context(
    params: dynamics.EnsembleParams, q: jax.Array, x: jax.Array, y: jax.Array
) -> StepContext:
    """Start-of-step quantities shared by the simultaneous model and EM updates
    (``schedule="step"``).

    Args:
      params: the K models at the start of the step.
      q: [K] mixing weights at the start of the step.
      x: [K, M, I], y: [K, M, O]: model i's minibatch in row i.

    Returns:
      StepContext (log_others [K, M] excludes model i from row i).
    """
    k, m = x.shape[:2]
    log_p = _cross_log_probs(params, x, y)
    log_q = floored_log_q(q)
    flat = log_p.reshape(k, k * m)
    return StepContext(
        log_q=log_q,
        log_others=_log_others(log_p, log_q),
        q_new=dynamics.em_update(flat, q),
        nll=-jnp.mean(dynamics.mixture_log_likelihood(flat, q)),
    )


def em_phase(
    params: dynamics.EnsembleParams, q: jax.Array, x: jax.Array, y: jax.Array, idx: jax.Array
) -> jax.Array:
    """EM for the mixing weights (eq. 11) under fixed models: one step per minibatch.

    q ← mean over minibatch b of the responsibilities q_i P_i / Σ_j q_j P_j, iterated over
    the minibatches in order (the authors' code: N' epochs of L'/L'_mini minibatches).

    Args:
      params: the K models (held fixed, those of iteration l − 1 under ``schedule="phase"``).
      q: [K] the weights to start from.
      x: [N, I], y: [N, O] the EM batch; idx: [S, M] minibatch indices into it.

    Returns:
      [K] the new weights.
    """
    log_p = dynamics.log_probs(params, x, y)  # [K, N], once: the models do not move

    def step(q_t, i):
        return dynamics.em_update(log_p[:, i], q_t), None

    return jax.lax.scan(step, q, idx)[0]


def _minibatch_indices(key: jax.Array, cfg: config_lib.DynamicsConfig) -> jax.Array:
    """Shuffled minibatch indices, one permutation per model and epoch. -> [S, K, M].

    Not `ppo.minibatch_indices` vmapped over K: that splits the key in another order and
    draws other shuffles.
    """
    n, m, k = cfg.batch_size, cfg.minibatch_size, cfg.num_models
    keys = jax.random.split(key, (cfg.epochs, k))
    perms = jax.vmap(jax.vmap(lambda kk: jax.random.permutation(kk, n)))(keys)  # [E, K, N]
    idx = perms.reshape(cfg.epochs, k, n // m, m).transpose(0, 2, 1, 3)
    return idx.reshape(cfg.epochs * (n // m), k, m)


def _model_steps(params, q, x, y, idx, cfg: config_lib.DynamicsConfig):
    """The scan of model steps of one phase. idx [S, K, M]. -> (params, q, infos).

    ``schedule="phase"``: the others and q are those of the phase's start for every step, q is
    returned unchanged (EM follows in :func:`update`). ``"step"``: they are the step's own,
    and q takes the EM step of :func:`step_context` at every step.
    """
    use_adam = cfg.optimizer == "adam"
    opt_state = jax.vmap(optax.adam(cfg.adam_lr).init)(params) if use_adam else ()
    tr_step = jax.vmap(trust_region.trust_region_step, in_axes=(0, 0, 0, 0, 0, None))
    gather = jax.vmap(lambda a, i: a[i])
    if cfg.schedule == "phase":
        log_q0 = floored_log_q(q)
        others0 = _log_others(_cross_log_probs(params, x, y), log_q0)  # [K, N], held

    def step(carry, i):
        p, q_t, s = carry
        x_mb, y_mb = gather(x, i), gather(y, i)
        if cfg.schedule == "phase":
            ctx = StepContext(log_q0, gather(others0, i), q_t, jnp.zeros(()))
        else:
            ctx = step_context(p, q_t, x_mb, y_mb)
        if use_adam:
            p, s, info = trust_region.adam_step(p, s, x_mb, y_mb, ctx.log_q, ctx.log_others, cfg)
        else:
            p, info = tr_step(p, x_mb, y_mb, ctx.log_q, ctx.log_others, cfg)
        return (p, ctx.q_new, s), info

    (new_params, new_q, _), infos = jax.lax.scan(step, (params, q, opt_state), idx)
    return new_params, new_q, infos


def update(
    params: dynamics.EnsembleParams,
    q: jax.Array,
    x: jax.Array,
    y: jax.Array,
    key: jax.Array,
    cfg: config_lib.DynamicsConfig,
    em_batch: tuple[jax.Array, jax.Array] | None = None,
) -> tuple[dynamics.EnsembleParams, jax.Array, dict[str, jax.Array]]:
    """The model phase of one PPO iteration (Alg. 1 line 8; eq. 10–11).

    `cfg.epochs` epochs over each model's own batch, reshuffled per model and epoch, in
    minibatches of `cfg.minibatch_size`: one `lax.scan` of epochs·N/M steps, every model a
    trust-region step (or an Adam step) per step on its own minibatch. ``cfg.schedule``
    (module docstring) says against which values of the other models and q: ``"phase"``
    holds them at the phase's start, then runs :func:`em_phase` on `em_batch` under the
    start models and installs models and q together; ``"step"`` moves q by EM at every step.
    Pure; jit at the call site with `cfg` static; vmappable over seeds.

    Args:
      params: the K models at the start of the phase (those of iteration l − 1).
      q: [K] mixing weights (on the simplex).
      x: [K, N, I] model i's batch D'_i of normalised inputs in row i (N = cfg.batch_size).
      y: [K, N, O] the matching targets.
      key: PRNG key for the shuffles.
      cfg: the configuration, checked by `config.validate`.
      em_batch: (x [N, I], y [N, O]), the fresh batch of the EM step; required by
        ``schedule="phase"``, unused by ``"step"``.

    Returns:
      (params, q, metrics). metrics is a flat dict: "model/kl" (mean over models of
      E KL(P_final ‖ P_start) on its own batch) and "model/kl_max", "model/accept_rate",
      "model/step_kl" (mean minibatch KL of accepted steps) and "model/step_kl_max",
      "model/improvement" (mean objective gain per step), "model/nll_start" and "model/nll"
      (mean negative mixture log-likelihood on the union of the K batches before and after
      the phase), "model/q" [K] and "model/param_norm_sq" [K] (‖φ_j‖² after the phase, every
      leaf, as in eq. 10's L_reg). All scalars except the [K] ones.

    Raises:
      ValueError: x is not [K, N, I], or em_batch is missing under ``schedule="phase"``
        (checks of the arguments, made when traced; `cfg`'s values are taken as given).
    """
    if x.shape[:2] != (cfg.num_models, cfg.batch_size):
        raise ValueError(
            f"x must be [K={cfg.num_models}, N={cfg.batch_size}, I], got shape {x.shape}"
        )
    if cfg.schedule == "phase" and em_batch is None:
        raise ValueError('schedule="phase" needs em_batch, the fresh batch of the EM step')
    # The EM shuffle's key is folded off `key`, so the model shuffles do not depend on the
    # schedule.
    key_em = jax.random.fold_in(key, 1)
    idx = _minibatch_indices(key, cfg)
    new_params, new_q, infos = _model_steps(params, q, x, y, idx, cfg)
    if cfg.schedule == "phase":
        em_idx = _minibatch_indices(key_em, dataclasses.replace(cfg, num_models=1))[:, 0]
        new_q = em_phase(params, q, em_batch[0], em_batch[1], em_idx)

    flat_x, flat_y = arrays.merge_leading(x), arrays.merge_leading(y)
    nll_start = -jnp.mean(
        dynamics.mixture_log_likelihood(dynamics.log_probs(params, flat_x, flat_y), q)
    )
    nll = -jnp.mean(
        dynamics.mixture_log_likelihood(dynamics.log_probs(new_params, flat_x, flat_y), new_q)
    )
    phase_kl = trust_region.mean_kl(new_params, params, x)
    accepted = infos.accepted.astype(jnp.float32)
    metrics = {
        "model/kl": jnp.mean(phase_kl),
        "model/kl_max": jnp.max(phase_kl),
        "model/accept_rate": jnp.mean(accepted),
        "model/step_kl": jnp.sum(infos.kl) / jnp.maximum(jnp.sum(accepted), 1.0),
        "model/step_kl_max": jnp.max(infos.kl),
        "model/improvement": jnp.mean(infos.improvement),
        "model/nll_start": nll_start,
        "model/nll": nll,
        "model/q": new_q,
        "model/param_norm_sq": jax.vmap(dynamics.l2_norm_sq)(new_params),
    }
    return new_params, new_q, metrics
