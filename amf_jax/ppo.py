"""PPO pieces (LIRPG/baselines style, paper App. D): GAE, clipped losses, minibatch indices.

All math is written for one stream or one minibatch; callers batch it with `vmap`.
"""

from collections.abc import Callable

import jax
import jax.numpy as jnp
import optax

from amf_jax import networks


def gae(
    r_t: jax.Array,
    v_t: jax.Array,
    v_tp1: jax.Array,
    termination_t: jax.Array,
    truncation_t: jax.Array,
    gamma: float,
    lam: float,
) -> jax.Array:
    """Generalised advantage estimation for one stream of T steps. All [T] -> [T].

    δ_t = r_t + γ (1 − term_t) V(s'_t) − V(s_t), with s'_t the *true* next observation, so a
    time-limit truncation bootstraps from the value of its last observation and a termination
    does not. The trace is cut at either end of an episode:
    A_t = δ_t + γλ (1 − done_t) A_{t+1}, done_t = max(term_t, trunc_t).

    Solved as a linear recurrence with `lax.associative_scan` (depth log T), so it stays cheap
    when differentiated inside the meta-objective on an accelerator.
    """
    delta = r_t + gamma * (1.0 - termination_t) * v_tp1 - v_t
    done = jnp.maximum(termination_t, truncation_t)
    c = gamma * lam * (1.0 - done)

    def compose(later, earlier):
        # Each element is the affine map x -> d + c·x; A_t = f_t(A_{t+1}).
        c_l, d_l = later
        c_e, d_e = earlier
        return c_e * c_l, d_e + c_e * d_l

    _, adv = jax.lax.associative_scan(compose, (c, delta), reverse=True)
    return adv


def batched_gae(
    r_t: jax.Array,
    v_t: jax.Array,
    v_tp1: jax.Array,
    termination_t: jax.Array,
    truncation_t: jax.Array,
    gamma: float,
    lam: float,
) -> jax.Array:
    """:func:`gae` of E streams side by side, time-major: vmapped over axis 1. [T, E] -> [T, E]."""
    gae_e = jax.vmap(gae, in_axes=(1, 1, 1, 1, 1, None, None), out_axes=1)
    return gae_e(r_t, v_t, v_tp1, termination_t, truncation_t, gamma, lam)


def standardize(x: jax.Array, eps: float = 1e-8) -> jax.Array:
    return (x - jnp.mean(x)) / (jnp.std(x) + eps)


def policy_log_prob(
    policy_apply: Callable, params: networks.Params, obs: jax.Array, action: jax.Array
) -> tuple[jax.Array, jax.Array]:
    """log π(a|s) [...] and the per-sample entropy [...] of the Gaussian policy."""
    mean, log_std = policy_apply(params, obs)
    return networks.gaussian_log_prob(mean, log_std, action), networks.gaussian_entropy(log_std)


def clipped_surrogate(
    log_prob: jax.Array, behaviour_log_prob: jax.Array, advantage: jax.Array, clip: float
) -> jax.Array:
    """PPO's clipped surrogate E[min(ρA, clip(ρ, 1±ε)A)] (to maximise). All [B] -> []."""
    ratio = jnp.exp(log_prob - behaviour_log_prob)
    clipped = jnp.clip(ratio, 1.0 - clip, 1.0 + clip)
    return jnp.mean(jnp.minimum(ratio * advantage, clipped * advantage))


def policy_loss(
    params: networks.Params,
    policy_apply: Callable,
    obs: jax.Array,
    action: jax.Array,
    behaviour_log_prob: jax.Array,
    advantage: jax.Array,
    clip: float,
    ent_coef: float,
) -> tuple[jax.Array, dict]:
    """Negative clipped surrogate minus the entropy bonus on one minibatch [B, ...] -> []."""
    log_prob, entropy = policy_log_prob(policy_apply, params, obs, action)
    surrogate = clipped_surrogate(log_prob, behaviour_log_prob, advantage, clip)
    loss = -surrogate - ent_coef * jnp.mean(entropy)
    log_ratio = log_prob - behaviour_log_prob
    metrics = {
        "ppo/policy_loss": -surrogate,
        "ppo/entropy": jnp.mean(entropy),
        "ppo/approx_kl": jnp.mean(jnp.expm1(log_ratio) - log_ratio),
        "ppo/clip_frac": jnp.mean((jnp.abs(jnp.exp(log_ratio) - 1.0) > clip).astype(jnp.float32)),
    }
    return loss, metrics


def value_loss(
    params: networks.Params,
    value_apply: Callable,
    obs: jax.Array,
    target: jax.Array,
    old_value: jax.Array,
    clip: float,
    coef: float,
) -> jax.Array:
    """coef · ½ E[max((V − R)², (V_clip − R)²)], V_clip = V_old + clip(V − V_old, ±ε). [B] -> []."""
    v = value_apply(params, obs)
    v_clipped = old_value + jnp.clip(v - old_value, -clip, clip)
    return coef * 0.5 * jnp.mean(jnp.maximum((v - target) ** 2, (v_clipped - target) ** 2))


def make_optimizer(
    lr: float, max_grad_norm: float, total_updates: int
) -> optax.GradientTransformation:
    """Adam (ε = 1e-5) with global-norm clipping, lr decaying linearly to 0 over the run."""
    schedule = optax.linear_schedule(lr, 0.0, max(int(total_updates), 1))
    return optax.chain(optax.clip_by_global_norm(max_grad_norm), optax.adam(schedule, eps=1e-5))


def minibatch_indices(key: jax.Array, batch: int, minibatch: int, epochs: int) -> jax.Array:
    """A fresh permutation of range(batch) per epoch, cut into minibatches.

    Returns int32 [epochs · batch/minibatch, minibatch]; batch must be divisible by minibatch.
    """
    if batch % minibatch:
        raise ValueError(f"batch {batch} is not divisible by minibatch {minibatch}")
    keys = jax.random.split(key, epochs)
    perms = jax.vmap(lambda k: jax.random.permutation(k, batch))(keys)
    return perms.reshape(epochs * (batch // minibatch), minibatch).astype(jnp.int32)
