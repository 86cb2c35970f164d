"""The α meta-objective (paper §3.3.1, eq. 6–8; docs/design.md §1.5) and the α step built on it.

θ̃(α) is one inner policy step on the PPO loss of the total reward r_ext + β·r_int(α); the
meta-objective J(α) is the PPO clipped surrogate of the *extrinsic* advantage at θ̃(α). The
gradient flows from α through the fusion, the normalisation (eq. 16; through its denominator
too unless `MetaSpec.normalizer="hold"`), the total reward and GAE into θ̃;
`jax.grad(meta_objective)` is the meta-gradient ∇_α η(π_θ̃) of eq. 8.
"""

import dataclasses
from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax

from amf_jax import arrays, ppo

MetaParams = Any


class MetaBatch(NamedTuple):
    """One iteration's on-policy batch, time-major. T steps of E envs.

    obs: [T, E, O] observations as the policy saw them (normalised).
    action: [T, E, A] sampled (unclipped) actions. log_prob: [T, E] behaviour log π(a|s).
    reward: [T, E] delayed extrinsic reward. termination, truncation: [T, E] episode ends.
    value, next_value: [T, E] total-reward critic at s_t and at the true s'_t.
    ext_advantage: [T, E] GAE of the extrinsic reward under the extrinsic critic V_ζ.
    intrinsic_input: what the module's fuse(meta_params, ·) takes: [K, T, E] for AMF (the r^j
      of eq. 15), any pytree for other methods (e.g. obs and actions for the LIRPG module).
    """

    obs: jax.Array
    action: jax.Array
    log_prob: jax.Array
    reward: jax.Array
    termination: jax.Array
    truncation: jax.Array
    value: jax.Array
    next_value: jax.Array
    ext_advantage: jax.Array
    intrinsic_input: Any


class PolicyState(NamedTuple):
    """The policy parameters and its optimiser's state (Adam moments, step count)."""

    params: Any
    opt_state: Any


@dataclasses.dataclass(frozen=True)
class MetaSpec:
    """Static pieces of the meta-objective.

    fuse(meta_params, intrinsic_input) -> [T, E] is the fusion f_α before eq. 16 (meta_params
    and intrinsic_input may be any pytrees the module's fuse understands).
    r_total = ext_coef·r_ext + beta·r_int (eq. 12; ext_coef < 1 only for the LIRPG module's
    "Module 0"/"Module 0.01"); normalize=False skips eq. 16 (the module's r_η ∈ [−1, 1]).
    inner = "adam" simulates one step of the policy's own optimiser (clipping, Adam moments,
    current learning rate), as LIRPG does; "sgd" takes θ − inner_lr·∇θ.
    normalizer = "differentiate": the gradient flows through eq. 16's denominator
    max(|mean f|, 1); "hold": that denominator is a constant (stop-gradient), so while
    |mean f| > 1 the meta-gradient still sees the bonus's level, not only its shape.
    center = c ∈ [0, 1] (`method.center`, beyond the paper; 0 is eq. 16): the numerator is
    f − c·mean f, its mean differentiated under either normalizer (`normalize_intrinsic`).
    The trainer builds it from a config that `config.validate` checked (inner, normalizer:
    method.meta_inner, method.meta_normalizer); a spec built by hand is taken as given.
    """

    policy_apply: Callable
    policy_tx: optax.GradientTransformation
    fuse: Callable[[MetaParams, Any], jax.Array]
    beta: float
    ext_coef: float = 1.0
    normalize: bool = True
    gamma: float = 0.99
    lam: float = 0.95
    clip: float = 0.2
    ent_coef: float = 0.0
    inner: str = "adam"
    inner_lr: float = 3e-4
    normalizer: str = "differentiate"  # the trainer passes method.meta_normalizer (default hold)
    center: float = 0.0  # the trainer passes method.center (default 0: eq. 16 as published)


def normalize_intrinsic(f: jax.Array, hold: bool = False, center: Any = 0.0) -> jax.Array:
    """Eq. 16: r_int = f / max(|mean over the batch of f|, 1). [T, E] -> [T, E].

    hold: no gradient through the denominator (its value is unchanged).
    center: c (a float, or a tracer in a sweep): r_int = (f − c·mean f) / max(|mean f|, 1),
    so that at c = 1 the bonus has batch mean 0 and pays nothing for the length of an episode
    (beyond the paper). The mean in the numerator is differentiated under `hold`
    too: only the denominator is held. A Python 0 (the default) is eq. 16's code exactly.
    """
    mean = jnp.mean(f)
    denominator = jnp.maximum(jnp.abs(mean), 1.0)
    numerator = f if _is_zero(center) else f - center * mean
    return numerator / (jax.lax.stop_gradient(denominator) if hold else denominator)


def _is_zero(x: Any) -> bool:
    """Whether x is a Python (or NumPy) number equal to 0; a tracer is not."""
    return isinstance(x, int | float | np.number) and x == 0


def normalized(f: jax.Array, spec: MetaSpec) -> jax.Array:
    """The fused reward f [T, E] after eq. 16 as `spec` says (normalize, normalizer, center)."""
    if not spec.normalize:
        return f
    return normalize_intrinsic(f, hold=spec.normalizer == "hold", center=spec.center)


def intrinsic_reward(meta_params: MetaParams, batch: MetaBatch, spec: MetaSpec) -> jax.Array:
    """Normalised (eq. 16, if spec.normalize) fused intrinsic reward r_int(α), [T, E]."""
    return normalized(spec.fuse(meta_params, batch.intrinsic_input), spec)


def total_reward(meta_params: MetaParams, batch: MetaBatch, spec: MetaSpec) -> jax.Array:
    """r_total = ext_coef·r_ext + β·r_int(α) (eq. 12). [T, E]."""
    return spec.ext_coef * batch.reward + spec.beta * intrinsic_reward(meta_params, batch, spec)


def total_advantage(meta_params: MetaParams, batch: MetaBatch, spec: MetaSpec) -> jax.Array:
    """GAE of r_total = r_ext + β·r_int(α) (eq. 12) under the total-reward critic. [T, E]."""
    r_total = total_reward(meta_params, batch, spec)
    return ppo.batched_gae(
        r_total,
        batch.value,
        batch.next_value,
        batch.termination,
        batch.truncation,
        spec.gamma,
        spec.lam,
    )


NU_FLOOR = 1e-20  # the inner Adam step's least second moment (see _floor_second_moments)


def _floor_second_moments(opt_state: Any, grads: Any) -> Any:
    """The policy's Adam state with NU_FLOOR for each second moment that is exactly 0 where
    this step's gradient is exactly 0 too.

    Such a moment belongs to a weight that has never had a gradient (fed by an observation
    entry that never changes, as some of Humanoid's do); its first moment is 0 as well. With
    its gradient 0 again, the step's √v̂ has an infinite derivative times a zero one, which
    makes ∇_α J NaN. Raised, that weight's step is still exactly 0 (its first moment and
    gradient are), and the step's derivative in its gradient is finite: the bias-corrected
    (1 − β₁) over √v̂ + ε, with √v̂ ≤ 3e-9 against ε = 1e-5. 1e-20 stays a normal float32
    through Adam's decay (the smallest normal one would not, and XLA flushes subnormals to 0).
    Every other moment is kept bit for bit, so every other step is too."""

    def raise_dead(v, g):
        return jnp.where((v > 0) | (g != 0), v, jnp.asarray(NU_FLOOR, v.dtype))

    def floor(state):
        if not isinstance(state, optax.ScaleByAdamState):
            return state
        return state._replace(nu=jax.tree.map(raise_dead, state.nu, grads))

    is_adam = lambda x: isinstance(x, optax.ScaleByAdamState)  # noqa: E731
    return jax.tree.map(floor, opt_state, is_leaf=is_adam)


def inner_step(
    policy: PolicyState, batch: MetaBatch, idx: jax.Array, advantage: jax.Array, spec: MetaSpec
) -> Any:
    """θ̃ = one policy step on the total-reward PPO loss of minibatch idx [M] (eq. 6)."""
    obs, action, log_prob = (
        arrays.merge_leading(x)[idx] for x in (batch.obs, batch.action, batch.log_prob)
    )
    adv = ppo.standardize(arrays.merge_leading(advantage)[idx])

    def loss(params):
        return ppo.policy_loss(
            params, spec.policy_apply, obs, action, log_prob, adv, spec.clip, spec.ent_coef
        )[0]

    grads = jax.grad(loss)(policy.params)
    if spec.inner == "sgd":
        updates = jax.tree.map(lambda g: -spec.inner_lr * g, grads)
    else:  # "adam"
        opt_state = _floor_second_moments(policy.opt_state, grads)
        updates, _ = spec.policy_tx.update(grads, opt_state, policy.params)
    return optax.apply_updates(policy.params, updates)


def meta_objective(
    meta_params: MetaParams,
    policy: PolicyState,
    batch: MetaBatch,
    idx: jax.Array,
    spec: MetaSpec,
) -> jax.Array:
    """J(α): extrinsic clipped surrogate at θ̃(α) on minibatch idx [M] (eq. 7–8). -> [].

    The ratio is taken against the behaviour policy; the extrinsic advantage is standardised
    over the minibatch. To be maximised: `jax.grad(meta_objective)(alpha, ...)` is ∇_α J.
    """
    advantage = total_advantage(meta_params, batch, spec)
    params_tilde = inner_step(policy, batch, idx, advantage, spec)
    obs, action, log_prob = (
        arrays.merge_leading(x)[idx] for x in (batch.obs, batch.action, batch.log_prob)
    )
    ext_adv = ppo.standardize(jax.lax.stop_gradient(arrays.merge_leading(batch.ext_advantage)[idx]))
    new_log_prob, _ = ppo.policy_log_prob(spec.policy_apply, params_tilde, obs, action)
    return ppo.clipped_surrogate(new_log_prob, log_prob, ext_adv, spec.clip)


def make_meta_optimizer(
    lr: float, total_updates: int, eps: float = 1e-5, clip: float = 0.5
) -> optax.GradientTransformation:
    """Adam on the meta-parameters, lr decaying linearly to 0 over the run (App. D), after a
    global-norm clip of the gradient; ε = 1e-5 and clip 0.5 are LIRPG's meta-optimiser (the
    machinery the paper reuses). |∇_α J| is tiny (docs/design.md §1.5), so with optax's
    default ε = 1e-8 Adam would turn noise into steps of the full learning rate. clip <= 0: no
    clip.
    """
    adam = optax.adam(optax.linear_schedule(lr, 0.0, max(int(total_updates), 1)), eps=eps)
    return optax.chain(optax.clip_by_global_norm(clip), adam) if clip > 0 else adam


def meta_step(
    meta_params: MetaParams,
    meta_opt_state: Any,
    policy: PolicyState,
    batch: MetaBatch,
    idx: jax.Array,
    spec: MetaSpec,
    meta_tx: optax.GradientTransformation,
) -> tuple[MetaParams, Any, dict]:
    """α ← α + δ_α ∇_α J (Adam ascent). A non-finite gradient skips the step and is counted."""
    objective, grads = jax.value_and_grad(meta_objective)(meta_params, policy, batch, idx, spec)
    finite = jnp.all(jnp.stack([jnp.all(jnp.isfinite(g)) for g in jax.tree.leaves(grads)]))
    safe = jax.tree.map(lambda g: jnp.where(finite, g, 0.0), grads)
    updates, new_opt_state = meta_tx.update(jax.tree.map(jnp.negative, safe), meta_opt_state)
    new_params = optax.apply_updates(meta_params, updates)
    keep = lambda new, old: jnp.where(finite, new, old)  # noqa: E731
    metrics = {
        "meta/objective": objective,
        "meta/grad_norm": optax.tree.norm(safe),
        "meta/skipped": 1.0 - finite.astype(jnp.float32),
    }
    return (
        jax.tree.map(keep, new_params, meta_params),
        jax.tree.map(keep, new_opt_state, meta_opt_state),
        metrics,
    )
