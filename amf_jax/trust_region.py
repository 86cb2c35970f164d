"""One model's step on its share of eq. 10 under the trust region E[KL(P_new ‖ P_old)] ≤ κ.

:func:`trust_region_step` is the TRPO step (conjugate gradient with Fisher-vector products of
the KL, a full step to KL = κ, a backtracking line search); :func:`adam_step` is the Adam
option of `config.DynamicsConfig.optimizer`, vmapped over the K models. Both report a
:class:`TrustRegionInfo` per model.
"""

from typing import NamedTuple

import jax
import jax.numpy as jnp
import optax
from jax.flatten_util import ravel_pytree

from amf_jax import config as config_lib
from amf_jax import dynamics


class TrustRegionInfo(NamedTuple):
    """Diagnostics of one trust-region step of one model. All []."""

    accepted: jax.Array  # bool: a candidate passed the line search
    kl: jax.Array  # mean KL(P_new || P_old) on the minibatch (0 when rejected)
    improvement: jax.Array  # objective gain (0 when rejected)


def _member_mean_kl(
    new: dynamics.EnsembleParams, old: dynamics.EnsembleParams, x: jax.Array
) -> jax.Array:
    """E_x KL(P_new(.|x) ‖ P_old(.|x)) of one model. x [B, I] -> []."""
    kl = jax.vmap(dynamics.gaussian_kl, in_axes=(0, None, 0, None))
    apply = dynamics.apply_member
    return jnp.mean(kl(apply(new, x), new.log_std, apply(old, x), old.log_std))


def mean_kl(
    params_new: dynamics.EnsembleParams, params_old: dynamics.EnsembleParams, x: jax.Array
) -> jax.Array:
    """Per model E_x KL(P_new(.|x) ‖ P_old(.|x)), the trust-region quantity of eq. 10.

    Args:
      params_new, params_old: ensembles with a leading K axis.
      x: [B, I] inputs shared by all models, or [K, B, I] each model's own inputs.

    Returns:
      [K].
    """
    x_axis = 0 if x.ndim == 3 else None
    return jax.vmap(_member_mean_kl, in_axes=(0, 0, x_axis))(params_new, params_old, x)


def _conjugate_gradient(avp, b: jax.Array, iters: int) -> jax.Array:
    """Approximate solution of A s = b by `iters` CG iterations from s = 0. b [P] -> [P].

    Once the squared residual falls below 1e-10 (or a curvature p·Ap is not positive) the
    iterate is frozen, so no step divides by a vanishing number.
    """

    def body(_, carry):
        s, r, p, rr = carry
        ap = avp(p)
        pap = p @ ap
        live = (rr > 1e-10) & (pap > 1e-30)
        step = jnp.where(live, rr / jnp.where(live, pap, 1.0), 0.0)
        s = s + step * p
        r_new = r - step * ap
        rr_new = r_new @ r_new
        beta = jnp.where(live, rr_new / jnp.where(live, rr, 1.0), 0.0)
        p_new = jnp.where(live, r_new + beta * p, p)
        return s, jnp.where(live, r_new, r), p_new, jnp.where(live, rr_new, 0.0)

    init = (jnp.zeros_like(b), b, b, b @ b)
    return jax.lax.fori_loop(0, iters, body, init)[0]


def _kl_fisher(params: dynamics.EnsembleParams, x: jax.Array, unravel):
    """v ↦ H v, H the Hessian at φ_old of the minibatch mean KL(P_φ ‖ P_φold), in closed form.

    At φ = φ_old the KL's Hessian is block diagonal: (1/M) Σ_b J_bᵀ diag(σ⁻²) J_b for the
    mean network (J_b its Jacobian at x_b) and 2·I for the log-stds; one linearised forward
    and one transposed pass per product.
    """
    m = x.shape[0]
    mean_of = lambda mlp: dynamics.apply_member(dynamics.EnsembleParams(mlp, params.log_std), x)
    _, jvp = jax.linearize(mean_of, params.mlp)
    vjp = jax.linear_transpose(jvp, params.mlp)
    precision = jnp.exp(-2.0 * params.log_std) / m

    def fvp(v):
        tangent = unravel(v)
        (mlp_out,) = vjp(jvp(tangent.mlp) * precision)
        return ravel_pytree(dynamics.EnsembleParams(mlp_out, 2.0 * tangent.log_std))[0]

    return fvp


def _backtrack_parallel(
    objective, kl, flat0, obj0, full_step, direction, cfg: config_lib.DynamicsConfig
):
    """Every candidate flat0 + (r^n·full_step)·direction, n < backtrack_iters, at once (a
    vmap); the first acceptable one. -> (accepted [], params [P], kl [], objective [])."""
    fractions = cfg.backtrack_ratio ** jnp.arange(cfg.backtrack_iters, dtype=flat0.dtype)
    candidates = flat0 + (fractions * full_step)[:, None] * direction
    objs = jax.vmap(objective)(candidates)
    kls = jax.vmap(kl)(candidates)
    ok = (kls <= cfg.accept_ratio * cfg.kappa) & (objs > obj0) & jnp.isfinite(objs + kls)
    first = jnp.argmax(ok)
    return jnp.any(ok), candidates[first], kls[first], objs[first]


def _backtrack_sequential(
    objective, kl, flat0, obj0, full_step, direction, cfg: config_lib.DynamicsConfig
):
    """The same search as :func:`_backtrack_parallel` as a `lax.while_loop` that stops at the
    first acceptable candidate: on a CPU that is one evaluation where the first is taken."""

    def cond(carry):
        n, accepted = carry[:2]
        return (n < cfg.backtrack_iters) & ~accepted

    def body(carry):
        n = carry[0]
        fraction = cfg.backtrack_ratio ** n.astype(flat0.dtype)
        candidate = flat0 + (fraction * full_step) * direction
        obj, kl_n = objective(candidate), kl(candidate)
        ok = (kl_n <= cfg.accept_ratio * cfg.kappa) & (obj > obj0) & jnp.isfinite(obj + kl_n)
        return n + 1, ok, candidate, kl_n, obj

    init = (jnp.zeros((), jnp.int32), jnp.zeros((), bool), flat0, obj0 * 0.0, obj0)
    _, accepted, candidate, kl_n, obj = jax.lax.while_loop(cond, body, init)
    return accepted, candidate, kl_n, obj


def trust_region_step(
    params: dynamics.EnsembleParams,
    x: jax.Array,
    y: jax.Array,
    log_q: jax.Array,
    log_others: jax.Array,
    cfg: config_lib.DynamicsConfig,
) -> tuple[dynamics.EnsembleParams, TrustRegionInfo]:
    """One TRPO step of one model on `dynamics.member_objective` under E KL(P_new‖P_old) ≤ κ.

    Natural-gradient direction s ≈ (F + λI)⁻¹ g by conjugate gradient, F the Hessian of the
    minibatch mean KL at the old parameters (= the Fisher), applied in closed form by
    `_kl_fisher`; full step s·√(2κ / sᵀ(F + λI)s); backtracking by `backtrack_ratio`; the
    first candidate with KL ≤ accept_ratio·κ and a strictly larger objective is taken, else
    the old parameters are kept.

    ``cfg.line_search``: ``"parallel"`` evaluates all `backtrack_iters` candidates at once (a
    vmap), ``"sequential"`` one after the other in a `lax.while_loop` until one is accepted
    (the same candidates; their objective and KL may round apart from the batched evaluation
    in the last bit), ``"auto"`` sequential on CPU, parallel elsewhere. ``cfg.fisher_every =
    n > 1`` takes F (in CG and in sᵀFs) on every n-th sample of the minibatch only, as the
    authors' TRPO code did with n = 5.

    Args:
      params: model i (no K axis); x [M, I], y [M, O]; log_q []; log_others [M].
      cfg: kappa, c_reg, cg_iters, cg_damping, backtrack_iters, backtrack_ratio, accept_ratio,
        line_search, fisher_every (checked by `config.validate`).

    Returns:
      (new model i, TrustRegionInfo).
    """
    flat0, unravel = ravel_pytree(params)
    old = jax.lax.stop_gradient(params)
    objective = lambda f: dynamics.member_objective(unravel(f), x, y, log_q, log_others, cfg.c_reg)
    kl = lambda f: _member_mean_kl(unravel(f), old, x)

    obj0, grad = jax.value_and_grad(objective)(flat0)
    fisher = _kl_fisher(old, x[:: cfg.fisher_every], unravel)
    fvp = lambda v: fisher(v) + cfg.cg_damping * v
    direction = _conjugate_gradient(fvp, grad, cfg.cg_iters)
    shs = direction @ fvp(direction)
    ok_shs = shs > 1e-20
    full_step = jnp.where(ok_shs, jnp.sqrt(2.0 * cfg.kappa / jnp.where(ok_shs, shs, 1.0)), 0.0)

    sequential = cfg.line_search == "sequential" or (
        cfg.line_search == "auto" and jax.default_backend() == "cpu"
    )
    search = _backtrack_sequential if sequential else _backtrack_parallel
    accepted, new_flat, kl_new, obj_new = search(
        objective, kl, flat0, obj0, full_step, direction, cfg
    )
    info = TrustRegionInfo(
        accepted=accepted,
        kl=jnp.where(accepted, kl_new, 0.0),
        improvement=jnp.where(accepted, obj_new - obj0, 0.0),
    )
    return unravel(jnp.where(accepted, new_flat, flat0)), info


def adam_step(params, opt_state, x, y, log_q, log_others, cfg: config_lib.DynamicsConfig):
    """One Adam step of every model on its own objective (the `optimizer="adam"` option).

    Args are those of :func:`trust_region_step` with a leading K axis, and the K models'
    Adam states. Returns (new models, new Adam states, TrustRegionInfo [K]).
    """
    opt = optax.adam(cfg.adam_lr)

    def one(p, s, xi, yi, lq, lo):
        obj = lambda pp: dynamics.member_objective(pp, xi, yi, lq, lo, cfg.c_reg)
        obj0, g = jax.value_and_grad(obj)(p)
        updates, s = opt.update(jax.tree_util.tree_map(jnp.negative, g), s, p)
        new = optax.apply_updates(p, updates)
        info = TrustRegionInfo(
            accepted=jnp.array(True),
            kl=_member_mean_kl(new, p, xi),
            improvement=obj(new) - obj0,
        )
        return new, s, info

    return jax.vmap(one)(params, opt_state, x, y, log_q, log_others)
