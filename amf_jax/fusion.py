"""Fusion of K values into one: Amari's α-mean and the static fusions (paper §3.3, App. B, E).

* :func:`alpha_mean` is the α-mean of positive values (eq. 4–5), a power mean with exponent
  p = (1 − α)/2 (p = 0, α = 1: the geometric mean). α → −∞ gives max x, α → +∞ gives min x.
* :func:`alpha_fuse` is the form the method uses on intrinsic rewards that may be negative
  (footnote 1, App. E): f_α(r) = −log α-mean(exp(−r)) = −(1/c)[logsumexp(−c·r) − log K] with
  c = (1 − α)/2, and f_α(r) = mean(r) at c = 0. Because of the decreasing input map
  exp(−r), α → +∞ gives max r and α → −∞ gives min r (docs/design.md §1.3).

Both share one core, evaluated through logs centred on their mean (u = log x, μ = mean(u),
d = u − μ): log M_p(x) = μ + (1/p) [logsumexp(p·d) − log K]. Where |p|·max|d| is small the
bracket cancels, and the cumulant expansion μ + p·κ₂/2 + p²·κ₃/6 (κ₂ = mean d², κ₃ = mean d³)
takes over (:func:`_switch_point`). A double `jnp.where` joins the branches, so the unused one
never divides by p = 0, and value and gradient (w.r.t. α and the inputs) stay finite for every
α, including α = 1 exactly and |α| ≥ 1e4.
"""

from collections.abc import Callable

import jax
import jax.numpy as jnp


def _switch_point(dtype) -> float:
    """τ: below |p|·max|d| < τ the cumulant expansion is more accurate than the exact form.

    τ = (24·ε)^(1/5) of the dtype's machine epsilon ε balances the round-off of the exact
    branch (ε/τ² in the α-gradient) against the truncation of the expansion (τ³/24), whose
    α-derivative at α = 1 is exact: τ ≈ 0.076 in float32, 1.4e-3 in float64, where the two
    branches agree to about 1e-5 (float32) of the natural scale.
    """
    return float((24.0 * jnp.finfo(dtype).eps) ** 0.2)


def _log_power_mean(u: jax.Array, p: jax.Array, axis: int) -> jax.Array:
    """log of the power mean with exponent p of exp(u) along `axis`.

    Args:
      u: [..., K, ...] logs of the values (any finite reals).
      p: [] exponent.
      axis: the axis of the K values.

    Returns:
      [...] with `axis` removed: (1/p) log mean exp(p·u), and mean(u) at p = 0.
    """
    dtype = jnp.result_type(u, p, jnp.float32)
    u = jnp.asarray(u, dtype)
    p = jnp.asarray(p, dtype)
    k = u.shape[axis]
    mu = jnp.mean(u, axis=axis, keepdims=True)
    d = u - mu
    # The branch choice is a boolean; its inputs need no gradient.
    spread = jax.lax.stop_gradient(jnp.max(jnp.abs(d), axis=axis))
    small = jnp.abs(jax.lax.stop_gradient(p)) * spread < _switch_point(dtype)
    # Double where: the exact branch sees p = 1 wherever it is not used, never p ≈ 0.
    p_safe = jnp.where(small, jnp.ones_like(p), p)
    p_b = jnp.expand_dims(p_safe, axis) if p_safe.ndim else p_safe
    exact = (jax.nn.logsumexp(p_b * d, axis=axis) - jnp.log(k).astype(dtype)) / p_safe
    kappa2 = jnp.mean(d**2, axis=axis)
    kappa3 = jnp.mean(d**3, axis=axis)
    p_small = jnp.where(small, p, jnp.zeros_like(p))
    taylor = p_small * kappa2 / 2 + p_small**2 * kappa3 / 6
    return jnp.squeeze(mu, axis) + jnp.where(small, taylor, exact)


def alpha_mean(x: jax.Array, alpha: jax.Array, axis: int = 0) -> jax.Array:
    """Amari's α-mean of positive values (paper eq. 4–5, App. B).

    f_α(x) = h⁻¹(mean_i h(x_i)) with h(x) = x^((1−α)/2) for α ≠ 1 and h = log at α = 1, i.e.
    the power mean with p = (1 − α)/2: α = −1 arithmetic, 1 geometric, 3 harmonic,
    −∞ max, +∞ min. Scale-free: f_α(c·x) = c·f_α(x) for c > 0 (Condition 2, eq. 3).

    Args:
      x: [..., K, ...] positive values; K along `axis`.
      alpha: [] the fusion parameter α.
      axis: axis of the K values.

    Returns:
      [...] (`axis` removed), the α-mean. Value and gradients finite for every α.
    """
    return jnp.exp(_log_power_mean(jnp.log(x), (1.0 - jnp.asarray(alpha)) / 2.0, axis))


def alpha_fuse(r: jax.Array, alpha: jax.Array, axis: int = 0) -> jax.Array:
    """α-fusion of K real values through exp(−r) (paper footnote 1, App. E; docs/design.md §1.3).

    f_α(r) = −log α-mean(exp(−r)) = −(1/c)·[logsumexp_j(−c·r_j) − log K], c = (1 − α)/2,
    with f_1(r) = mean_j r_j. α → +∞ gives max_j r_j, α → −∞ gives min_j r_j, and f_α is
    non-decreasing in α. Shift-equivariant: f_α(r + b) = f_α(r) + b.

    Args:
      r: [..., K, ...] the K intrinsic rewards r^j (eq. 15), K along `axis`.
      alpha: [] the fusion parameter α.
      axis: axis of the K values.

    Returns:
      [...] (`axis` removed), the fused reward. Value and gradients (w.r.t. α and r) finite
      for every α, including α = 1 exactly and |α| ≥ 1e4.
    """
    r = jnp.asarray(r)
    return -_log_power_mean(-r, (1.0 - jnp.asarray(alpha)) / 2.0, axis)


def fuse_min(r: jax.Array, axis: int = 0) -> jax.Array:
    """Static fusion min_j r_j (paper §4.2.1, Fig. 3b). [..., K, ...] -> [...]."""
    return jnp.min(r, axis=axis)


def fuse_mean(r: jax.Array, axis: int = 0) -> jax.Array:
    """Static fusion mean_j r_j, i.e. alpha_fuse at α = 1. [..., K, ...] -> [...]."""
    return jnp.mean(r, axis=axis)


def fuse_max(r: jax.Array, axis: int = 0) -> jax.Array:
    """Static fusion max_j r_j (paper §4.2.1, Fig. 3b). [..., K, ...] -> [...]."""
    return jnp.max(r, axis=axis)


STATIC_FUSIONS: dict[str, Callable[..., jax.Array]] = {
    "min": fuse_min,
    "mean": fuse_mean,
    "max": fuse_max,
}
