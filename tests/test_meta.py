"""The α meta-gradient against central finite differences of the meta-objective (float64)."""

import dataclasses

import jax
import jax.numpy as jnp
import meta_problem
import numpy as np
import pytest

from amf_jax import meta

pytestmark = pytest.mark.compile_bound  # conftest.fast_compile: XLA's optimisations off


def _problem(inner: str, seed: int = 0, dead_input: bool = False):
    return meta_problem.make(seed, dead_input, inner=inner, inner_lr=0.05)


@pytest.mark.parametrize("inner", ["adam", "sgd"])
@pytest.mark.parametrize("alpha", [0.0, 1.0, 0.7, -2.5, 4.0])
def test_meta_gradient_matches_central_finite_differences(x64, inner, alpha):
    policy, batch, idx, spec = _problem(inner)
    f = lambda a: meta_problem.objective(a, policy, batch, idx, spec)  # noqa: E731
    grad = float(meta_problem.grad(jnp.asarray(alpha), policy, batch, idx, spec))
    h = 1e-5
    fd = (float(f(jnp.asarray(alpha + h))) - float(f(jnp.asarray(alpha - h)))) / (2 * h)
    assert np.isfinite(grad)
    assert abs(grad) > 1e-9, "the meta-gradient should not vanish on this problem"
    assert grad == pytest.approx(fd, rel=1e-4, abs=1e-10)


@pytest.mark.parametrize("alpha", [0.0, -2.5])
def test_meta_gradient_through_adam_is_finite_with_an_input_that_never_moves(x64, alpha):
    """Humanoid's observation has entries that never change, so weights fed by them never get
    a gradient and the policy's Adam holds second moments of exactly 0 there. The inner Adam
    step's √v̂ then has an infinite derivative times a zero one: ∇_α J was NaN at every
    minibatch and `meta/skipped` counted all 320 of each iteration (humanoid_amf_1m, before
    the mend). The gradient must be finite and match central finite differences."""
    policy, batch, idx, spec = _problem("adam", dead_input=True)
    nu = [s.nu for s in jax.tree.leaves(policy.opt_state, is_leaf=lambda x: hasattr(x, "nu"))
          if hasattr(s, "nu")]  # fmt: skip
    assert any(bool(jnp.any(v == 0.0)) for v in jax.tree.leaves(nu))
    f = lambda a: meta_problem.objective(a, policy, batch, idx, spec)  # noqa: E731
    grad = float(meta_problem.grad(jnp.asarray(alpha), policy, batch, idx, spec))
    h = 1e-5
    fd = (float(f(jnp.asarray(alpha + h))) - float(f(jnp.asarray(alpha - h)))) / (2 * h)
    assert np.isfinite(grad) and abs(grad) > 1e-9
    assert grad == pytest.approx(fd, rel=1e-4, abs=1e-10)
    # In float32, as the trainer runs, where the least normal float would flush to zero.
    f32 = lambda tree: jax.tree.map(  # noqa: E731
        lambda x: x.astype(jnp.float32) if getattr(x, "dtype", None) == jnp.float64 else x, tree
    )
    g32 = meta_problem.grad(jnp.asarray(alpha, jnp.float32), f32(policy), f32(batch), idx, spec)
    assert np.isfinite(float(g32)) and float(g32) == pytest.approx(grad, rel=0.05)


def test_meta_objective_depends_on_alpha_only_through_the_inner_step(x64):
    policy, batch, idx, spec = _problem("sgd")
    # With β = 0 the total reward has no intrinsic part, so J does not depend on α.
    spec0 = meta.MetaSpec(**{**spec.__dict__, "beta": 0.0})
    g = meta_problem.grad(jnp.asarray(0.3), policy, batch, idx, spec0)
    assert float(g) == 0.0


def test_normalisation_eq16():
    f = jnp.array([[0.5, -0.1], [0.2, 0.0]])
    np.testing.assert_allclose(meta.normalize_intrinsic(f), f)  # |mean| < 1: unchanged
    g = f + 3.0
    np.testing.assert_allclose(meta.normalize_intrinsic(g), g / np.abs(np.mean(g)), rtol=1e-6)


def test_meta_step_ascends_and_skips_non_finite(x64):
    policy, batch, idx, spec = _problem("sgd")
    tx = meta.make_meta_optimizer(0.01, 100, eps=1e-8, clip=0.0)  # plain Adam
    alpha = jnp.asarray(0.0)
    step = jax.jit(meta.meta_step, static_argnums=(5, 6))
    new, _, m = step(alpha, tx.init(alpha), policy, batch, idx, spec, tx)
    g = meta_problem.grad(alpha, policy, batch, idx, spec)
    # Adam's first step is lr·g/(|g| + ε) ≈ lr·sign(g) upward.
    assert float(new) == pytest.approx(0.01 * np.sign(float(g)), rel=1e-3)
    assert float(m["meta/skipped"]) == 0.0
    bad = batch._replace(intrinsic_input=batch.intrinsic_input.at[0, 0, 0].set(jnp.nan))
    new, _, m = step(alpha, tx.init(alpha), policy, bad, idx, spec, tx)
    assert float(new) == 0.0 and float(m["meta/skipped"]) == 1.0


@pytest.mark.parametrize("g", [3.0, 2e-4, -1e-7, 1e-12])
def test_meta_optimizer_is_lirpgs_clipped_adam(x64, g):
    """Default: global-norm clip 0.5, then Adam with ε = 1e-5; two steps by hand (bias-corrected
    moments, lr decaying linearly from 0.01 over 100 updates)."""
    tx = meta.make_meta_optimizer(0.01, 100)
    alpha = jnp.asarray(0.0)
    state = tx.init(alpha)
    b1, b2, eps = 0.9, 0.999, 1e-5
    m = v = 0.0
    expected = 0.0
    for t in (1, 2):
        grad = g * min(1.0, 0.5 / abs(g))
        m, v = b1 * m + (1 - b1) * grad, b2 * v + (1 - b2) * grad**2
        lr = 0.01 * (1 - (t - 1) / 100)
        expected -= lr * (m / (1 - b1**t)) / (np.sqrt(v / (1 - b2**t)) + eps)
        updates, state = tx.update(jnp.asarray(g), state)
        alpha = alpha + updates
        np.testing.assert_allclose(float(alpha), expected, rtol=1e-6)  # lr schedule in f32
    if abs(g) <= 1e-7:  # noise-sized gradients make steps far below the learning rate
        assert abs(float(alpha)) < 0.01 * 2 * abs(g) / 1e-5 + 1e-12


def test_normalizer_hold_stops_only_the_denominators_gradient(x64):
    policy, batch, idx, spec = _problem("sgd")
    shifted = batch._replace(intrinsic_input=batch.intrinsic_input + 3.0)  # |mean f| > 1
    hold = dataclasses.replace(spec, normalizer="hold")
    alpha, h = 0.7, 1e-5
    fused = jax.jit(lambda a, b: spec.fuse(a, b.intrinsic_input))
    reward = jax.jit(meta.intrinsic_reward, static_argnums=2)
    slope = jax.jit(jax.jacfwd(meta.intrinsic_reward), static_argnums=2)
    for b in (shifted, batch):
        r_diff = reward(alpha, b, spec)
        r_hold = reward(alpha, b, hold)
        np.testing.assert_allclose(r_hold, r_diff, rtol=1e-12)  # the same value
        # d r_int / dα with the denominator held = (df/dα) / max(|mean f|, 1), by differences.
        denominator = max(abs(float(jnp.mean(fused(alpha, b)))), 1.0)
        df = (fused(alpha + h, b) - fused(alpha - h, b)) / (2 * h)
        got = slope(alpha, b, hold)
        np.testing.assert_allclose(got, df / denominator, rtol=1e-6, atol=1e-9)
    g = lambda b, s: meta_problem.grad(jnp.asarray(alpha), policy, b, idx, s)  # noqa: E731
    assert float(g(shifted, hold)) != pytest.approx(float(g(shifted, spec)), rel=1e-3)
    np.testing.assert_allclose(float(g(batch, hold)), float(g(batch, spec)), rtol=1e-10)
