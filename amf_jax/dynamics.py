"""K Gaussian dynamics models as one ensemble (paper §3.4, eq. 10–11): parameters, log-probs,
the mixture likelihood, EM weights, KL and each model's share of eq. 10.

Each model P_φi(y|x) is a fully factorised Gaussian: mean = MLP(64, 64, tanh) of the caller's
already-normalised input x = [s; a], and a free log-std vector initialised to 0 (variance 1,
App. D). The K models are one base network whose init and apply are vmapped over a leading
member axis: every leaf of :class:`EnsembleParams` has a leading K axis, and the math below is
written for one model and batched with `vmap`. The model phase that trains them is
:mod:`amf_jax.model_update`; one model's constrained step is :mod:`amf_jax.trust_region`;
their configuration is `config.DynamicsConfig`.
"""

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from amf_jax import config as config_lib
from amf_jax import networks


class EnsembleParams(NamedTuple):
    """Parameters of K Gaussian models (or of one, without the K axis).

    Attributes:
      mlp: tuple of {"w": [K, in, out], "b": [K, out]} dicts, one per dense layer.
      log_std: [K, O] the state-independent log standard deviations.
    """

    mlp: Any
    log_std: jax.Array


def _init_member(
    key: jax.Array, sizes: tuple[int, ...], cfg: config_lib.DynamicsConfig
) -> EnsembleParams:
    """One model's parameters; sizes = (in, *hidden, out)."""
    n_layers = len(sizes) - 1
    inits = None  # networks.mlp_init's default: Glorot-uniform
    if cfg.init == "orthogonal":
        scales = [jnp.sqrt(2.0)] * (n_layers - 1) + [cfg.out_init_scale]
        # networks.orthogonal draws jax.nn.initializers.orthogonal's matrix without its
        # LAPACK QR: vmapped QR calls can deadlock XLA:CPU's thread pool (two pool threads
        # waiting for each other inside lapack_sgeqrf).
        inits = [networks.orthogonal(scale) for scale in scales]
    mlp = networks.mlp_init(key, sizes, inits)
    return EnsembleParams(mlp=mlp, log_std=jnp.zeros((sizes[-1],)))


def init(
    key: jax.Array, in_size: int, out_size: int, cfg: config_lib.DynamicsConfig
) -> EnsembleParams:
    """K independently initialised models, stacked on a leading K axis.

    Args:
      key: PRNG key; split into one key per model.
      in_size: I, size of the (normalised) input [s; a].
      out_size: O, size of the target.
      cfg: the ensemble's configuration (num_models, hidden), checked by `config.validate`.

    Returns:
      EnsembleParams with mlp leaves [K, ...] and log_std [K, O] = 0.
    """
    sizes = (in_size, *cfg.hidden, out_size)
    keys = jax.random.split(key, cfg.num_models)
    return jax.vmap(lambda k: _init_member(k, sizes, cfg))(keys)


def member(params: EnsembleParams, k) -> EnsembleParams:
    """Model k of the ensemble, without the K axis."""
    return jax.tree_util.tree_map(lambda a: a[k], params)


def apply_member(params: EnsembleParams, x: jax.Array) -> jax.Array:
    """Predicted mean of one model (no K axis). x [..., I] -> [..., O]."""
    return networks.mlp_apply(params.mlp, x)


def predict(params: EnsembleParams, x: jax.Array) -> jax.Array:
    """Predicted means of all K models on the same inputs. x [B, I] -> [K, B, O]."""
    return jax.vmap(apply_member, in_axes=(0, None))(params, x)


def gaussian_log_prob(mean: jax.Array, log_std: jax.Array, y: jax.Array) -> jax.Array:
    """log N(y; mean, diag(exp(2·log_std))), full normalising constant. [O],[O],[O] -> [].

    The policy's `networks.gaussian_log_prob` is the same density summed in another order;
    the two may round apart in the last bit, so each keeps its own.
    """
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
