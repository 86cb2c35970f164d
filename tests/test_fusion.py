"""Tests of amf_jax.fusion against SciPy, App. B closed forms, limits and finite differences."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy import stats

from amf_jax import fusion

pytestmark = pytest.mark.compile_bound  # conftest.fast_compile: XLA's optimisations off

ALPHAS = (-7.0, -3.0, -1.0, -0.5, 0.0, 0.5, 0.999, 1.0, 1.001, 2.0, 3.0, 6.0)
EXTREME_ALPHAS = (1.0, 1.0 - 1e-7, 1.0 + 1e-7, 1e4, -1e4, 1e3, -1e3, 0.0)


def _scipy_alpha_mean(x, alpha, axis=0):
    if alpha == 1.0:
        return stats.gmean(x, axis=axis)
    return stats.pmean(x, (1.0 - alpha) / 2.0, axis=axis)


@pytest.mark.parametrize("alpha", ALPHAS)
def test_alpha_mean_matches_scipy(alpha):
    rng = np.random.default_rng(0)
    x = rng.uniform(0.1, 10.0, size=(5, 7))
    expected = _scipy_alpha_mean(x, alpha, axis=0)
    got = fusion.alpha_mean(jnp.asarray(x, jnp.float32), alpha, axis=0)
    np.testing.assert_allclose(got, expected, rtol=2e-5)
    got_last = fusion.alpha_mean(jnp.asarray(x.T, jnp.float32), alpha, axis=-1)
    np.testing.assert_allclose(got_last, expected, rtol=2e-5)


def test_alpha_mean_appendix_b_closed_forms():
    x = jnp.array([1.0, 5.0])
    np.testing.assert_allclose(fusion.alpha_mean(x, -1.0), 3.0, rtol=1e-6)  # arithmetic
    np.testing.assert_allclose(fusion.alpha_mean(x, 1.0), np.sqrt(5.0), rtol=1e-6)  # geometric
    np.testing.assert_allclose(fusion.alpha_mean(x, 3.0), 2.0 / (1.0 + 0.2), rtol=1e-6)
    np.testing.assert_allclose(fusion.alpha_mean(x, -1e4), 5.0, rtol=2e-4)  # α → −∞: max
    np.testing.assert_allclose(fusion.alpha_mean(x, 1e4), 1.0, rtol=2e-4)  # α → +∞: min


def test_alpha_fuse_limits_and_mean():
    r = jnp.array([[-3.0, 0.5, 2.0], [7.0, 0.5, -90.0]])  # K = 2 along axis 0
    np.testing.assert_allclose(fusion.alpha_fuse(r, 1e4), [7.0, 0.5, 2.0], atol=1e-3)
    np.testing.assert_allclose(fusion.alpha_fuse(r, -1e4), [-3.0, 0.5, -90.0], atol=1e-3)
    np.testing.assert_allclose(fusion.alpha_fuse(r, 1.0), [2.0, 0.5, -44.0], rtol=1e-6)
    # Appendix E's closed form for K = 2.
    a, c = 2.5, (1.0 - 2.5) / 2.0
    closed = -(1.0 / c) * np.log((np.exp(-c * r[0]) + np.exp(-c * r[1])) / 2.0)
    np.testing.assert_allclose(fusion.alpha_fuse(r, a), closed, rtol=1e-5, atol=1e-4)


@pytest.mark.parametrize("alpha", ALPHAS)
def test_alpha_fuse_is_minus_log_pmean_of_exp(alpha):
    rng = np.random.default_rng(1)
    r = rng.normal(0.0, 2.0, size=(3, 11))
    expected = -np.log(_scipy_alpha_mean(np.exp(-r), alpha, axis=0))
    got = fusion.alpha_fuse(jnp.asarray(r, jnp.float32), alpha)
    np.testing.assert_allclose(got, expected, rtol=1e-5, atol=1e-5)


def test_alpha_fuse_extreme_alpha_values_stay_near_limits():
    r = jnp.array([[-100.0, 100.0, 0.0, 50.0], [100.0, -100.0, 1e-3, 50.0]])
    np.testing.assert_allclose(fusion.alpha_fuse(r, 1e4), jnp.max(r, axis=0), atol=1e-3)
    np.testing.assert_allclose(fusion.alpha_fuse(r, -1e4), jnp.min(r, axis=0), atol=1e-3)


@pytest.mark.parametrize("alpha", EXTREME_ALPHAS)
def test_gradients_finite_everywhere(alpha):
    r = jnp.array([[-100.0, 100.0, 0.0, 3.0, 2.0], [100.0, -100.0, 1e-3, 3.0, -1.0]])
    value, (g_r, g_a) = jax.value_and_grad(
        lambda rr, aa: jnp.sum(fusion.alpha_fuse(rr, aa)), argnums=(0, 1)
    )(r, jnp.float32(alpha))
    assert np.isfinite(value) and np.isfinite(g_a) and np.all(np.isfinite(g_r))
    # ∂f/∂r_j are the weights of a quasi-arithmetic mean: in [0, 1], summing to 1 per column.
    np.testing.assert_allclose(jnp.sum(g_r, axis=0), 1.0, atol=1e-4)
    assert np.all(g_r >= -1e-6) and np.all(g_r <= 1.0 + 1e-6)

    x = jnp.exp(-r / 30.0)
    value, (g_x, g_a) = jax.value_and_grad(
        lambda xx, aa: jnp.sum(fusion.alpha_mean(xx, aa)), argnums=(0, 1)
    )(x, jnp.float32(alpha))
    assert np.isfinite(value) and np.isfinite(g_a) and np.all(np.isfinite(g_x))


def test_alpha_gradient_at_one_is_minus_var_over_four_times_minus_one():
    # f = mean − c/2·var + O(c²) with c = (1 − α)/2, so ∂f/∂α at α = 1 is var/4 (population var).
    r = jnp.array([-100.0, 100.0])
    g = jax.grad(lambda a: fusion.alpha_fuse(r, a))(1.0)
    np.testing.assert_allclose(g, 10000.0 / 4.0, rtol=1e-5)


@pytest.mark.parametrize("alpha0", (1.0, 1.0 - 1e-7, 1.0 + 1e-7, 1.0 + 1e-3, 1.0 - 2e-3, 0.9, 1.2))
def test_alpha_gradient_matches_central_differences_float64(x64, alpha0):
    rng = np.random.default_rng(2)
    r = jnp.asarray(rng.normal(0.0, 3.0, size=(4, 6)), jnp.float64)
    x = jnp.asarray(rng.uniform(0.2, 4.0, size=(4, 6)), jnp.float64)
    for fn, arg in ((fusion.alpha_fuse, r), (fusion.alpha_mean, x)):
        f = lambda a, fn=fn, arg=arg: jnp.sum(fn(arg, a))
        a = jnp.float64(alpha0)
        assert f(a).dtype == jnp.float64
        h = 1e-5
        fd = (f(a + h) - f(a - h)) / (2 * h)
        np.testing.assert_allclose(jax.grad(f)(a), fd, rtol=1e-6, atol=1e-8)


def test_input_gradient_matches_central_differences_float64(x64):
    rng = np.random.default_rng(3)
    r = jnp.asarray(rng.normal(0.0, 3.0, size=(3,)), jnp.float64)
    for alpha in (1.0, 1.0 + 1e-6, -2.0, 4.0):
        g = jax.grad(lambda rr, a=alpha: fusion.alpha_fuse(rr, a))(r)
        for j in range(3):
            e = jnp.zeros(3).at[j].set(1e-6)
            fd = (fusion.alpha_fuse(r + e, alpha) - fusion.alpha_fuse(r - e, alpha)) / 2e-6
            np.testing.assert_allclose(g[j], fd, rtol=1e-6, atol=1e-7)


def test_monotone_in_alpha():
    rng = np.random.default_rng(4)
    r = jnp.asarray(rng.normal(0.0, 2.0, size=(3, 8)), jnp.float32)
    alphas = jnp.linspace(-30.0, 30.0, 241)
    fused = jax.vmap(lambda a: fusion.alpha_fuse(r, a))(alphas)  # [A, 8]
    assert np.all(np.diff(fused, axis=0) >= -1e-5)  # non-decreasing: min at −∞, max at +∞
    means = jax.vmap(lambda a: fusion.alpha_mean(jnp.exp(-r), a))(alphas)
    assert np.all(np.diff(means, axis=0) <= 1e-5)  # α-mean: max at −∞, min at +∞
    assert np.all(fused[0] >= jnp.min(r, axis=0) - 1e-5)
    assert np.all(fused[-1] <= jnp.max(r, axis=0) + 1e-5)


@pytest.mark.parametrize("alpha", (-1e4, -3.0, 0.0, 1.0, 1.0 + 1e-7, 2.0, 5.0, 1e4))
def test_scale_free_and_shift_equivariant(alpha):
    rng = np.random.default_rng(5)
    x = jnp.asarray(rng.uniform(0.5, 3.0, size=(4, 5)), jnp.float32)
    for c in (0.01, 3.0, 250.0):
        np.testing.assert_allclose(
            fusion.alpha_mean(c * x, alpha), c * fusion.alpha_mean(x, alpha), rtol=1e-5
        )
    r = -jnp.log(x)
    np.testing.assert_allclose(
        fusion.alpha_fuse(r + 7.0, alpha), fusion.alpha_fuse(r, alpha) + 7.0, rtol=1e-5, atol=1e-5
    )


def test_permutation_invariant_and_equal_inputs():
    r = jnp.array([[0.3, -2.0], [1.7, 4.0], [-0.4, 4.0]])
    for alpha in (-5.0, 1.0, 2.0):
        np.testing.assert_allclose(
            fusion.alpha_fuse(r, alpha), fusion.alpha_fuse(r[::-1], alpha), rtol=1e-6
        )
    same = jnp.full((3, 2), 2.5)
    for alpha in (-1e4, 0.0, 1.0, 1e4):
        np.testing.assert_allclose(fusion.alpha_fuse(same, alpha), 2.5, rtol=1e-6)
        np.testing.assert_allclose(fusion.alpha_mean(same, alpha), 2.5, rtol=1e-6)


def test_jit_and_vmap_paths():
    rng = np.random.default_rng(6)
    r = jnp.asarray(rng.normal(size=(10, 2, 7)), jnp.float32)  # [batch, K, T]
    alphas = jnp.array([-4.0, 0.0, 1.0, 1.0 + 1e-7, 3.0, 1e4, -1e4, 2.0, 0.5, -1.0])
    eager = jnp.stack([fusion.alpha_fuse(r[i], alphas[i]) for i in range(10)])
    vmapped = jax.jit(jax.vmap(fusion.alpha_fuse))(r, alphas)
    np.testing.assert_allclose(vmapped, eager, rtol=1e-6, atol=1e-6)
    grads = jax.jit(jax.vmap(jax.grad(lambda rr, a: jnp.sum(fusion.alpha_fuse(rr, a)), 1)))(
        r, alphas
    )
    assert grads.shape == (10,) and np.all(np.isfinite(grads))
    # K along the last axis under jit.
    np.testing.assert_allclose(
        jax.jit(fusion.alpha_fuse, static_argnames="axis")(r[0].T, 3.0, axis=-1),
        fusion.alpha_fuse(r[0], 3.0),
        rtol=1e-6,
    )


def test_static_fusions():
    r = jnp.array([[1.0, -2.0], [3.0, 5.0], [-1.0, 0.0]])
    np.testing.assert_allclose(fusion.STATIC_FUSIONS["min"](r), [-1.0, -2.0])
    np.testing.assert_allclose(fusion.STATIC_FUSIONS["mean"](r), [1.0, 1.0])
    np.testing.assert_allclose(fusion.STATIC_FUSIONS["max"](r), [3.0, 5.0])
    np.testing.assert_allclose(fusion.fuse_max(r.T, axis=-1), [3.0, 5.0])
    assert set(fusion.STATIC_FUSIONS) == {"min", "mean", "max"}
    np.testing.assert_allclose(fusion.fuse_mean(r), fusion.alpha_fuse(r, 1.0), rtol=1e-6)


def test_float32_agrees_with_float64_across_the_branch_switch(x64):
    # α from 1 − 1 to 1 + 1 on a log grid crosses the cumulant/exact switch for every column.
    rng = np.random.default_rng(7)
    r = rng.normal(0.0, 3.0, size=(3, 50))
    offsets = np.logspace(-6, 0, 60)
    alphas = np.concatenate([1.0 - offsets, 1.0 + offsets])

    def run(dtype):
        rr = jnp.asarray(r, dtype)
        a = jnp.asarray(alphas, dtype)
        value = jax.jit(jax.vmap(lambda al: fusion.alpha_fuse(rr, al)))(a)
        grad = jax.jit(jax.vmap(jax.grad(lambda al: jnp.sum(fusion.alpha_fuse(rr, al)))))(a)
        return np.asarray(value, np.float64), np.asarray(grad, np.float64)

    v32, g32 = run(jnp.float32)
    v64, g64 = run(jnp.float64)
    np.testing.assert_allclose(v32, v64, atol=2e-4)
    np.testing.assert_allclose(g32, g64, rtol=2e-3)
