"""K Gaussian dynamics models as one ensemble, and their model phase (paper §3.4, eq. 10–11).

Each model P_φi(y|x) is a fully factorised Gaussian: mean = MLP(64, 64, tanh) of the caller's
already-normalised input x = [s; a], and a free log-std vector initialised to 0 (variance 1,
App. D). The K models are one base network whose init and apply are vmapped over a leading
member axis: every leaf of :class:`EnsembleParams` has a leading K axis, and the math below is
written for one model and batched with `vmap`.

One call of :func:`update` is the whole model phase of one PPO iteration (Alg. 1 line 8):
N' epochs over each model's own batch D'_i in minibatches, one `lax.scan`. Every model takes
TRPO steps on its share of eq. 10 under E[KL(P_new ‖ P_old)] ≤ κ, and q takes EM steps
(eq. 11). `cfg.schedule` says against which values of the other models and q: ``"phase"``
(default, the authors' code) holds them at iteration l − 1 for the whole phase and installs
the new models and q together; ``"step"`` moves them at every step. The choices the paper
leaves open (init, the log q floor, the closed-form Fisher, the line search) are listed in
docs/design.md §1.1.
"""

import dataclasses
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import optax
from jax.flatten_util import ravel_pytree

from amf_jax import networks

_OPTIMIZERS = ("trust_region", "adam")
SCHEDULES = ("phase", "step")
INITS = ("orthogonal", "glorot")
_LOG_Q_FLOOR = -69.0  # log(1e-30)


@dataclasses.dataclass(frozen=True)
class DynamicsConfig:
    """Static configuration of the dynamics ensemble and its model phase (App. D)."""

    num_models: int = 2  # K
    hidden: tuple[int, ...] = (64, 64)
    kappa: float = 1e-3  # trust region: E[KL(P_new||P_old)] <= kappa
    c_reg: float = 0.01  # L2 coefficient on all of a model's parameters (eq. 10)
    cg_iters: int = 10
    cg_damping: float = 0.01
    backtrack_iters: int = 10
    backtrack_ratio: float = 0.5
    accept_ratio: float = 1.5  # accept when KL <= accept_ratio * kappa and objective improved
    batch_size: int = 2048  # L': each model's own batch D'_i from the replay buffer
    minibatch_size: int = 64  # L'_mini
    epochs: int = 4  # N'
    optimizer: str = "trust_region"  # or "adam" (an option for speed, never the default)
    adam_lr: float = 1e-3
    schedule: str = "phase"  # "phase": others and q held at l-1 for the phase | "step"
    init: str = "orthogonal"  # "orthogonal" (hidden sqrt(2), output out_init_scale) | "glorot"
    out_init_scale: float = 0.01
    # Speed options of the trust-region step (trust_region_step's docstring):
    line_search: str = "auto"  # "parallel" (all candidates at once) | "sequential" | "auto"
    fisher_every: int = 1  # Fisher-vector products on every n-th sample (authors' code: 5)


class EnsembleParams(NamedTuple):
    """Parameters of K Gaussian models (or of one, without the K axis).

    Attributes:
      mlp: tuple of {"w": [K, in, out], "b": [K, out]} dicts, one per dense layer.
      log_std: [K, O] the state-independent log standard deviations.
    """

    mlp: Any
    log_std: jax.Array


class TrustRegionInfo(NamedTuple):
    """Diagnostics of one trust-region step of one model. All []."""

    accepted: jax.Array  # bool: a candidate passed the line search
    kl: jax.Array  # mean KL(P_new || P_old) on the minibatch (0 when rejected)
    improvement: jax.Array  # objective gain (0 when rejected)


class StepContext(NamedTuple):
    """What every model sees of the others at one step, from the start-of-step values."""

    log_q: jax.Array  # [K] floored log mixing weights
    log_others: jax.Array  # [K, M] log Σ_{j≠i} q_j P_j(y_b|x_b) on model i's minibatch
    q_new: jax.Array  # [K] EM update (eq. 11) on the union of the minibatches
    nll: jax.Array  # [] mean negative mixture log-likelihood on that union


def validate(cfg: DynamicsConfig) -> None:
    """Raises ValueError, with the numbers, if `cfg` cannot run."""
    if cfg.num_models < 1:
        raise ValueError(f"num_models must be >= 1, got {cfg.num_models}")
    if cfg.minibatch_size < 1 or cfg.batch_size % cfg.minibatch_size != 0:
        raise ValueError(
            f"batch_size ({cfg.batch_size}) must be a positive multiple of minibatch_size "
            f"({cfg.minibatch_size})"
        )
    if cfg.epochs < 1:
        raise ValueError(f"epochs must be >= 1, got {cfg.epochs}")
    # A tracer is a value swept by amf_jax.sweep, checked concretely before it was traced.
    if not isinstance(cfg.kappa, jax.core.Tracer) and not cfg.kappa > 0:
        raise ValueError(f"kappa must be > 0, got {cfg.kappa}")
    if cfg.optimizer not in _OPTIMIZERS:
        raise ValueError(f"optimizer must be one of {_OPTIMIZERS}, got {cfg.optimizer!r}")
    if cfg.schedule not in SCHEDULES:
        raise ValueError(f"schedule must be one of {SCHEDULES}, got {cfg.schedule!r}")
    if cfg.init not in INITS:
        raise ValueError(f"init must be one of {INITS}, got {cfg.init!r}")
    if cfg.optimizer == "trust_region" and (cfg.cg_iters < 1 or cfg.backtrack_iters < 1):
        raise ValueError(
            f"cg_iters ({cfg.cg_iters}) and backtrack_iters ({cfg.backtrack_iters}) must be >= 1"
        )


def _init_member(key: jax.Array, sizes: tuple[int, ...], cfg: DynamicsConfig) -> EnsembleParams:
    """One model's parameters; sizes = (in, *hidden, out)."""
    n_layers = len(sizes) - 1
    keys = jax.random.split(key, n_layers)
    if cfg.init == "orthogonal":
        scales = [jnp.sqrt(2.0)] * (n_layers - 1) + [cfg.out_init_scale]
        # networks.orthogonal draws jax.nn.initializers.orthogonal's matrix without its
        # LAPACK QR: vmapped QR calls can deadlock XLA:CPU's thread pool (two pool threads
        # waiting for each other inside lapack_sgeqrf).
        inits = [networks.orthogonal(scale) for scale in scales]
    else:
        inits = [jax.nn.initializers.glorot_uniform()] * n_layers
    dtype = networks.default_float()
    mlp = tuple(
        {"w": w_init(k, (n_in, n_out), dtype), "b": jnp.zeros((n_out,))}
        for w_init, k, n_in, n_out in zip(inits, keys, sizes[:-1], sizes[1:], strict=True)
    )
    return EnsembleParams(mlp=mlp, log_std=jnp.zeros((sizes[-1],)))


def init(key: jax.Array, in_size: int, out_size: int, cfg: DynamicsConfig) -> EnsembleParams:
    """K independently initialised models, stacked on a leading K axis.

    Args:
      key: PRNG key; split into one key per model.
      in_size: I, size of the (normalised) input [s; a].
      out_size: O, size of the target.
      cfg: the ensemble's configuration (num_models, hidden).

    Returns:
      EnsembleParams with mlp leaves [K, ...] and log_std [K, O] = 0.
    """
    validate(cfg)
    sizes = (in_size, *cfg.hidden, out_size)
    keys = jax.random.split(key, cfg.num_models)
    return jax.vmap(lambda k: _init_member(k, sizes, cfg))(keys)


def member(params: EnsembleParams, k) -> EnsembleParams:
    """Model k of the ensemble, without the K axis."""
    return jax.tree_util.tree_map(lambda a: a[k], params)


def apply_member(params: EnsembleParams, x: jax.Array) -> jax.Array:
    """Predicted mean of one model (no K axis). x [..., I] -> [..., O]."""
    h = x
    for layer in params.mlp[:-1]:
        h = jnp.tanh(h @ layer["w"] + layer["b"])
    return h @ params.mlp[-1]["w"] + params.mlp[-1]["b"]


def predict(params: EnsembleParams, x: jax.Array) -> jax.Array:
    """Predicted means of all K models on the same inputs. x [B, I] -> [K, B, O]."""
    return jax.vmap(apply_member, in_axes=(0, None))(params, x)


def gaussian_log_prob(mean: jax.Array, log_std: jax.Array, y: jax.Array) -> jax.Array:
    """log N(y; mean, diag(exp(2·log_std))), full normalising constant. [O],[O],[O] -> []."""
    z = (y - mean) * jnp.exp(-log_std)
    return -0.5 * jnp.sum(z**2 + 2.0 * log_std + jnp.log(2.0 * jnp.pi), axis=-1)


def log_probs(params: EnsembleParams, x: jax.Array, y: jax.Array) -> jax.Array:
    """log P_φi(y_b|x_b) of every model on the same data. x [B, I], y [B, O] -> [K, B]."""
    mean = predict(params, x)
    per_model = jax.vmap(gaussian_log_prob, in_axes=(0, None, 0))  # over b
    return jax.vmap(per_model, in_axes=(0, 0, None))(mean, params.log_std, y)


def mixture_log_likelihood(log_p: jax.Array, q: jax.Array) -> jax.Array:
    """log Σ_i q_i P_i(y_b|x_b) by logsumexp (eq. 10). log_p [K, B], q [K] -> [B]."""
    return jax.nn.logsumexp(log_p, axis=0, b=q[:, None])


def responsibilities(log_p: jax.Array, q: jax.Array) -> jax.Array:
    """Posterior of the model given each sample, q_i P_i / Σ_j q_j P_j. [K, B],[K] -> [K, B]."""
    return jax.nn.softmax(log_p + jnp.log(q)[:, None], axis=0)


def em_update(log_p: jax.Array, q: jax.Array) -> jax.Array:
    """EM step for the mixing weights (eq. 11): batch mean of the responsibilities. -> [K]."""
    return jnp.mean(responsibilities(log_p, q), axis=1)


def gaussian_kl(
    mean_p: jax.Array, log_std_p: jax.Array, mean_q: jax.Array, log_std_q: jax.Array
) -> jax.Array:
    """KL(P ‖ Q) of two diagonal Gaussians. [O] x 4 -> [].

    Σ_o [log σ_q − log σ_p + (σ_p² + (μ_p − μ_q)²) / (2σ_q²) − 1/2], evaluated as
    Σ_o ½[(e^{2δ} − 1 − 2δ) + ((μ_p − μ_q)/σ_q)²] with δ = log σ_p − log σ_q and expm1, so
    the tiny KLs of the line search's short steps keep their relative precision (the
    textbook form loses them to cancellation in float32, even to 0 or below).
    """
    two_delta = 2.0 * (log_std_p - log_std_q)
    mahalanobis = ((mean_p - mean_q) * jnp.exp(-log_std_q)) ** 2
    return 0.5 * jnp.sum(jnp.expm1(two_delta) - two_delta + mahalanobis, axis=-1)


def _member_mean_kl(new: EnsembleParams, old: EnsembleParams, x: jax.Array) -> jax.Array:
    """E_x KL(P_new(.|x) ‖ P_old(.|x)) of one model. x [B, I] -> []."""
    kl = jax.vmap(gaussian_kl, in_axes=(0, None, 0, None))
    return jnp.mean(kl(apply_member(new, x), new.log_std, apply_member(old, x), old.log_std))


def mean_kl(params_new: EnsembleParams, params_old: EnsembleParams, x: jax.Array) -> jax.Array:
    """Per model E_x KL(P_new(.|x) ‖ P_old(.|x)), the trust-region quantity of eq. 10.

    Args:
      params_new, params_old: ensembles with a leading K axis.
      x: [B, I] inputs shared by all models, or [K, B, I] each model's own inputs.

    Returns:
      [K].
    """
    x_axis = 0 if x.ndim == 3 else None
    return jax.vmap(_member_mean_kl, in_axes=(0, 0, x_axis))(params_new, params_old, x)


def l2_norm_sq(params: EnsembleParams) -> jax.Array:
    """‖φ‖² over every leaf of one model (no K axis). -> []."""
    return sum(jnp.sum(leaf**2) for leaf in jax.tree_util.tree_leaves(params))


def member_objective(
    params: EnsembleParams,
    x: jax.Array,
    y: jax.Array,
    log_q: jax.Array,
    log_others: jax.Array,
    c_reg: float,
) -> jax.Array:
    """Model i's share of eq. 10 on its minibatch, the other models frozen.

    mean_b log(q_i P_i(y_b|x_b) + Σ_{j≠i} q_j P_j(y_b|x_b)) − c_reg ‖φi‖².

    Args:
      params: model i (no K axis).
      x: [M, I] inputs; y: [M, O] targets.
      log_q: [] log q_i.
      log_others: [M] log Σ_{j≠i} q_j P_j(y_b|x_b) (−inf when K = 1), held constant.

    Returns:
      [] the objective, to maximise.
    """
    log_p = jax.vmap(gaussian_log_prob, in_axes=(0, None, 0))(
        apply_member(params, x), params.log_std, y
    )
    mixture = jnp.logaddexp(log_q + log_p, jax.lax.stop_gradient(log_others))
    return jnp.mean(mixture) - c_reg * l2_norm_sq(params)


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


def _kl_fisher(params: EnsembleParams, x: jax.Array, unravel):
    """v ↦ H v, H the Hessian at φ_old of the minibatch mean KL(P_φ ‖ P_φold), in closed form.

    At φ = φ_old the KL's Hessian is block diagonal: (1/M) Σ_b J_bᵀ diag(σ⁻²) J_b for the
    mean network (J_b its Jacobian at x_b) and 2·I for the log-stds; one linearised forward
    and one transposed pass per product.
    """
    m = x.shape[0]
    mean_of = lambda mlp: apply_member(EnsembleParams(mlp, params.log_std), x)
    _, jvp = jax.linearize(mean_of, params.mlp)
    vjp = jax.linear_transpose(jvp, params.mlp)
    precision = jnp.exp(-2.0 * params.log_std) / m

    def fvp(v):
        tangent = unravel(v)
        (mlp_out,) = vjp(jvp(tangent.mlp) * precision)
        return ravel_pytree(EnsembleParams(mlp_out, 2.0 * tangent.log_std))[0]

    return fvp


LINE_SEARCHES = ("auto", "parallel", "sequential")


def _backtrack_parallel(objective, kl, flat0, obj0, full_step, direction, cfg: DynamicsConfig):
    """Every candidate flat0 + (r^n·full_step)·direction, n < backtrack_iters, at once (a
    vmap); the first acceptable one. -> (accepted [], params [P], kl [], objective [])."""
    fractions = cfg.backtrack_ratio ** jnp.arange(cfg.backtrack_iters, dtype=flat0.dtype)
    candidates = flat0 + (fractions * full_step)[:, None] * direction
    objs = jax.vmap(objective)(candidates)
    kls = jax.vmap(kl)(candidates)
    ok = (kls <= cfg.accept_ratio * cfg.kappa) & (objs > obj0) & jnp.isfinite(objs + kls)
    first = jnp.argmax(ok)
    return jnp.any(ok), candidates[first], kls[first], objs[first]


def _backtrack_sequential(objective, kl, flat0, obj0, full_step, direction, cfg: DynamicsConfig):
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
    params: EnsembleParams,
    x: jax.Array,
    y: jax.Array,
    log_q: jax.Array,
    log_others: jax.Array,
    cfg: DynamicsConfig,
) -> tuple[EnsembleParams, TrustRegionInfo]:
    """One TRPO step of one model on :func:`member_objective` under E KL(P_new‖P_old) ≤ κ.

    Natural-gradient direction s ≈ (F + λI)⁻¹ g by conjugate gradient, F the Hessian of the
    minibatch mean KL at the old parameters (= the Fisher), applied in closed form by
    `_kl_fisher` (equal to autodiff's Hessian-vector product of the KL, and cheaper: one
    linearised forward and one transposed pass per CG iteration); full step
    s·√(2κ / sᵀ(F + λI)s);
    backtracking by `backtrack_ratio`; the first candidate with KL ≤ accept_ratio·κ and a
    strictly larger objective is taken, else the old parameters are kept.

    Speed options (the same math unless said): ``cfg.line_search="parallel"`` evaluates all
    `backtrack_iters` candidates at once (a vmap; a fixed cost that suits a GPU),
    ``"sequential"`` one after the other in a `lax.while_loop` until one is accepted (at
    κ = 0.001 the first one is nearly always taken, so on a CPU that is one evaluation instead
    of `backtrack_iters`; the candidates are the same numbers, their objective and KL may
    differ from the batched evaluation in the last bit), ``"auto"`` (default) sequential on
    CPU, parallel elsewhere. ``cfg.fisher_every = n > 1`` takes F (in CG and in sᵀFs) on every
    n-th sample of the minibatch only, as the authors' TRPO code did with n = 5: a different,
    cheaper estimate of the same Fisher, not the default.

    Args:
      params: model i (no K axis); x [M, I], y [M, O]; log_q []; log_others [M].
      cfg: kappa, c_reg, cg_iters, cg_damping, backtrack_iters, backtrack_ratio, accept_ratio,
        line_search, fisher_every.

    Returns:
      (new model i, TrustRegionInfo).
    """
    if cfg.line_search not in LINE_SEARCHES or cfg.fisher_every < 1:
        raise ValueError(
            f"line_search must be one of {LINE_SEARCHES} (got {cfg.line_search!r}) and "
            f"fisher_every >= 1 (got {cfg.fisher_every})"
        )
    flat0, unravel = ravel_pytree(params)
    old = jax.lax.stop_gradient(params)
    objective = lambda f: member_objective(unravel(f), x, y, log_q, log_others, cfg.c_reg)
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


def _cross_log_probs(params: EnsembleParams, x: jax.Array, y: jax.Array) -> jax.Array:
    """Every model on every model's batch. x [K, M, I], y [K, M, O] -> [K (model j), K (batch
    i), M]."""
    k, m = x.shape[:2]
    return log_probs(params, x.reshape(k * m, -1), y.reshape(k * m, -1)).reshape(k, k, m)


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


def step_context(params: EnsembleParams, q: jax.Array, x: jax.Array, y: jax.Array) -> StepContext:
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
        q_new=em_update(flat, q),
        nll=-jnp.mean(mixture_log_likelihood(flat, q)),
    )


def em_phase(
    params: EnsembleParams, q: jax.Array, x: jax.Array, y: jax.Array, idx: jax.Array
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
    log_p = log_probs(params, x, y)  # [K, N], once: the models do not move

    def step(q_t, i):
        return em_update(log_p[:, i], q_t), None

    return jax.lax.scan(step, q, idx)[0]


def _minibatch_indices(key: jax.Array, cfg: DynamicsConfig) -> jax.Array:
    """Shuffled minibatch indices, one permutation per model and epoch. -> [S, K, M]."""
    n, m, k = cfg.batch_size, cfg.minibatch_size, cfg.num_models
    keys = jax.random.split(key, (cfg.epochs, k))
    perms = jax.vmap(jax.vmap(lambda kk: jax.random.permutation(kk, n)))(keys)  # [E, K, N]
    idx = perms.reshape(cfg.epochs, k, n // m, m).transpose(0, 2, 1, 3)
    return idx.reshape(cfg.epochs * (n // m), k, m)


def _adam_step(params, opt_state, x, y, ctx: StepContext, cfg: DynamicsConfig):
    """One Adam step of every model on its own objective (the `optimizer="adam"` option)."""
    opt = optax.adam(cfg.adam_lr)

    def one(p, s, xi, yi, lq, lo):
        obj = lambda pp: member_objective(pp, xi, yi, lq, lo, cfg.c_reg)
        obj0, g = jax.value_and_grad(obj)(p)
        updates, s = opt.update(jax.tree_util.tree_map(jnp.negative, g), s, p)
        new = optax.apply_updates(p, updates)
        info = TrustRegionInfo(
            accepted=jnp.array(True),
            kl=_member_mean_kl(new, p, xi),
            improvement=obj(new) - obj0,
        )
        return new, s, info

    return jax.vmap(one)(params, opt_state, x, y, ctx.log_q, ctx.log_others)


def _model_steps(params, q, x, y, idx, cfg: DynamicsConfig):
    """The scan of model steps of one phase. idx [S, K, M]. -> (params, q, infos).

    ``schedule="phase"``: the others and q are those of the phase's start for every step, q is
    returned unchanged (EM follows in :func:`update`). ``"step"``: they are the step's own,
    and q takes the EM step of :func:`step_context` at every step.
    """
    use_adam = cfg.optimizer == "adam"
    opt_state = jax.vmap(optax.adam(cfg.adam_lr).init)(params) if use_adam else ()
    tr_step = jax.vmap(trust_region_step, in_axes=(0, 0, 0, 0, 0, None))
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
            p, s, info = _adam_step(p, s, x_mb, y_mb, ctx, cfg)
        else:
            p, info = tr_step(p, x_mb, y_mb, ctx.log_q, ctx.log_others, cfg)
        return (p, ctx.q_new, s), info

    (new_params, new_q, _), infos = jax.lax.scan(step, (params, q, opt_state), idx)
    return new_params, new_q, infos


def update(
    params: EnsembleParams,
    q: jax.Array,
    x: jax.Array,
    y: jax.Array,
    key: jax.Array,
    cfg: DynamicsConfig,
    em_batch: tuple[jax.Array, jax.Array] | None = None,
) -> tuple[EnsembleParams, jax.Array, dict[str, jax.Array]]:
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
      cfg: the configuration (validated here).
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
    """
    validate(cfg)
    if x.shape[:2] != (cfg.num_models, cfg.batch_size):
        raise ValueError(
            f"x must be [K={cfg.num_models}, N={cfg.batch_size}, I], got shape {x.shape}"
        )
    if cfg.schedule == "phase" and em_batch is None:
        raise ValueError('schedule="phase" needs em_batch, the fresh batch of the EM step')
    k = cfg.num_models
    # The EM shuffle's key is folded off `key`, so the model shuffles do not depend on the
    # schedule.
    key_em = jax.random.fold_in(key, 1)
    idx = _minibatch_indices(key, cfg)
    new_params, new_q, infos = _model_steps(params, q, x, y, idx, cfg)
    if cfg.schedule == "phase":
        em_idx = _minibatch_indices(key_em, dataclasses.replace(cfg, num_models=1))[:, 0]
        new_q = em_phase(params, q, em_batch[0], em_batch[1], em_idx)

    flat_x = x.reshape(k * cfg.batch_size, -1)
    flat_y = y.reshape(k * cfg.batch_size, -1)
    nll_start = -jnp.mean(mixture_log_likelihood(log_probs(params, flat_x, flat_y), q))
    nll = -jnp.mean(mixture_log_likelihood(log_probs(new_params, flat_x, flat_y), new_q))
    phase_kl = mean_kl(new_params, params, x)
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
        "model/param_norm_sq": jax.vmap(l2_norm_sq)(new_params),
    }
    return new_params, new_q, metrics
