"""`method=curiosity` (ICM, Pathak et al. 2017) and `method=infogain` (de Abril & Kanai 2018).

ICM: an encoder φ(s) (MLP of `method.model.hidden`, tanh, linear output of
`method.feature_size`), an inverse model g(φ(s), φ(s')) -> â and a forward model
f(φ(s), a) -> φ̂(s'), all MLP(64, 64, tanh), trained jointly by Adam on
(1 − w)·L_inv + w·L_fwd with w = `method.forward_weight` (ICM's β = 0.2), L_inv = ½‖â − a‖²
(continuous actions) and L_fwd = ½‖f(φ(s), a) − φ(s')‖², gradients of both into φ as in
ICM's joint objective. Curiosity's intrinsic reward is the per-sample forward error e_f.

Information gain with homeostasis adds an action-free forward model m(φ(s)) -> φ̂(s') (same
sizes, trained by ½‖m(φ(s)) − sg[φ(s')]‖², so it learns E_π[φ(s')|s] without shaping φ)
and rewards r = e_f + h·(e_m − e_f), e_m = ½‖m(φ(s)) − φ(s')‖². Decision (our reading of
de Abril & Kanai): with unit-variance Gaussian predictors e_m − e_f estimates
log p(s'|s,a) − log p(s'|s), the information the action carries about the next state (the
local term of their information-gain Bellman equation); weighted by h (Table 1) it
regulates the plain curiosity e_f, which alone is drawn to unpredictable noise.

Both run without a replay buffer in the paper: each model phase fits on the newest
L' = `method.model.batch_size` transitions (at the paper's sizes the previous rollout), N'
epochs of minibatches of L'_mini, Adam at `method.model.adam_lr`; the Adam moments persist.
"""

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import optax

from amf_jax import networks, running_stats
from amf_jax.intrinsic import common


class ICMState(NamedTuple):
    """params: {"encoder", "forward", "inverse", "marginal"} MLPs; opt_state: Adam; meta: []."""

    params: Any
    opt_state: Any
    meta: jax.Array


class ICMBatch(NamedTuple):
    """s, s_next: [N, O] normalised states; a: [N, A] actions (as the env saw them)."""

    s: jax.Array
    a: jax.Array
    s_next: jax.Array


def init_params(key: jax.Array, obs_size: int, action_size: int, hidden, features: int) -> dict:
    k_enc, k_fwd, k_inv, k_marg = jax.random.split(key, 4)
    return {
        "encoder": networks.mlp_init(k_enc, (obs_size, *hidden, features)),
        "forward": networks.mlp_init(k_fwd, (features + action_size, *hidden, features)),
        "inverse": networks.mlp_init(k_inv, (2 * features, *hidden, action_size)),
        "marginal": networks.mlp_init(k_marg, (features, *hidden, features)),
    }


def errors(params: dict, s: jax.Array, a: jax.Array, s_next: jax.Array) -> dict:
    """Per-sample ICM quantities. s, s_next [..., O], a [..., A] -> each [...].

    forward: e_f = ½‖f(φ(s), a) − φ(s')‖²; marginal: e_m = ½‖m(φ(s)) − sg φ(s')‖²;
    inverse: ½‖g(φ(s), φ(s')) − a‖².
    """
    phi = networks.mlp_apply(params["encoder"], s)
    phi_next = networks.mlp_apply(params["encoder"], s_next)
    pred = networks.mlp_apply(params["forward"], jnp.concatenate([phi, a], axis=-1))
    marg = networks.mlp_apply(params["marginal"], jax.lax.stop_gradient(phi))
    a_hat = networks.mlp_apply(params["inverse"], jnp.concatenate([phi, phi_next], axis=-1))
    half_sq = lambda d: 0.5 * jnp.sum(d**2, axis=-1)  # noqa: E731
    return {
        "forward": half_sq(pred - phi_next),
        "marginal": half_sq(marg - jax.lax.stop_gradient(phi_next)),
        "inverse": half_sq(a_hat - a),
    }


def _make(cfg, obs_size: int, action_size: int, h: float | None) -> dict:
    mcfg = cfg.method.model
    w = cfg.method.forward_weight
    tx = optax.adam(mcfg.adam_lr)

    def init(key):
        params = init_params(key, obs_size, action_size, mcfg.hidden, cfg.method.feature_size)
        return ICMState(params, tx.init(params), jnp.zeros(()))

    def loss(params, mb: ICMBatch):
        e = errors(params, mb.s, mb.a, mb.s_next)
        total = (1.0 - w) * e["inverse"] + w * e["forward"]
        if h is not None:  # the action-free model, only where infogain reads it
            total = total + w * e["marginal"]
        return jnp.mean(total)

    def update(state, replay_state, obs_stats, key):
        t = common.newest(replay_state, mcfg.batch_size)
        norm = lambda x: running_stats.normalize(obs_stats, x)  # noqa: E731
        data = ICMBatch(norm(t.obs), t.action, norm(t.next_obs))
        params, opt_state, mean_loss = common.fit(
            state.params, state.opt_state, tx, loss, data, key, mcfg.epochs, mcfg.minibatch_size
        )
        e = errors(params, data.s, data.a, data.s_next)
        metrics = {
            "icm/loss": mean_loss,
            "icm/forward": jnp.mean(e["forward"]),
            "icm/inverse": jnp.mean(e["inverse"]),
        }
        return state._replace(params=params, opt_state=opt_state), metrics

    def reward_input(state, traj, obs_stats):
        s = running_stats.normalize(obs_stats, traj.raw_obs)
        s_next = running_stats.normalize(obs_stats, traj.raw_next_obs)
        e = errors(state.params, s, traj.env_action, s_next)
        r = e["forward"] if h is None else e["forward"] + h * (e["marginal"] - e["forward"])
        return jax.lax.stop_gradient(r[None])

    return {**common.bonus_method(init, update, reward_input), "replay_window": mcfg.batch_size}


def make_curiosity(cfg, obs_size: int, action_size: int) -> dict:
    return _make(cfg, obs_size, action_size, None)


def make_infogain(cfg, obs_size: int, action_size: int) -> dict:
    return _make(cfg, obs_size, action_size, float(cfg.method.h))
