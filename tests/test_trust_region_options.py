"""The trust-region step's speed options (`config.DynamicsConfig.line_search`, `fisher_every`)
against the other search and against a dense Fisher on the subsample. The checks of their
values are config.validate's (tests/test_config.py)."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.flatten_util import ravel_pytree

from amf_jax import config as config_lib
from amf_jax import dynamics, model_update, trust_region

pytestmark = pytest.mark.compile_bound  # conftest.fast_compile: XLA's optimisations off

CFG = config_lib.DynamicsConfig(hidden=(16, 16), batch_size=128, minibatch_size=32, epochs=2)
step_jit = jax.jit(trust_region.trust_region_step, static_argnames="cfg")


def _problem(cfg, seed=0, n=32):
    params = dynamics.init(jax.random.PRNGKey(seed), 3, 2, cfg)
    w = jax.random.normal(jax.random.PRNGKey(42), (3, 2))
    x = jax.random.normal(jax.random.PRNGKey(seed + 1), (cfg.num_models, n, 3))
    y = jnp.sin(x @ w) + 0.1 * jax.random.normal(jax.random.PRNGKey(seed + 2), x.shape[:2] + (2,))
    ctx = model_update.step_context(params, jnp.full((cfg.num_models,), 1.0 / cfg.num_models), x, y)
    one = dynamics.member(params, 0)
    return one, (x[0], y[0], ctx.log_q[0], ctx.log_others[0])


@pytest.mark.parametrize("accept_ratio", [1.5, 0.1, 0.0])
def test_sequential_and_parallel_line_search_take_the_same_candidate(accept_ratio):
    # 1.5: the first candidate; 0.1: KL ~ kappa r^2n needs n = 2 halvings; 0: none, rejected.
    cfg = dataclasses.replace(CFG, accept_ratio=accept_ratio)
    one, args = _problem(cfg)
    new_p, info_p = step_jit(one, *args, cfg=dataclasses.replace(cfg, line_search="parallel"))
    new_s, info_s = step_jit(one, *args, cfg=dataclasses.replace(cfg, line_search="sequential"))
    assert bool(info_p.accepted) == bool(info_s.accepted) == (accept_ratio > 0)
    for a, b in zip(jax.tree.leaves(new_p), jax.tree.leaves(new_s), strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-6, atol=1e-7)
    np.testing.assert_allclose(info_s.kl, info_p.kl, rtol=1e-5)
    np.testing.assert_allclose(info_s.improvement, info_p.improvement, rtol=1e-4, atol=1e-9)
    if accept_ratio == 0.1:
        # The taken candidate is acceptable and the one before it (twice the step) is not.
        flat0, unravel = ravel_pytree(one)
        step = ravel_pytree(new_s)[0] - flat0
        kl = lambda f: trust_region._member_mean_kl(unravel(f), one, args[0])
        assert kl(flat0 + step) <= cfg.accept_ratio * cfg.kappa < kl(flat0 + 2 * step)


def test_fisher_every_is_the_natural_gradient_step_of_the_subsample_fisher():
    # Dense reference: the Hessian of the KL on every 3rd sample, solved exactly.
    cfg = dataclasses.replace(CFG, hidden=(4,), cg_iters=60, num_models=1, fisher_every=3)
    one, args = _problem(cfg, seed=10)
    flat, unravel = ravel_pytree(one)
    x_sub = args[0][::3]
    kl = lambda f: trust_region._member_mean_kl(unravel(f), one, x_sub)
    obj = lambda f: dynamics.member_objective(unravel(f), *args, cfg.c_reg)
    fisher = np.asarray(jax.hessian(kl)(flat), np.float64) + cfg.cg_damping * np.eye(flat.size)
    s = np.linalg.solve(fisher, np.asarray(jax.grad(obj)(flat), np.float64))
    expected = np.asarray(flat) + np.sqrt(2 * cfg.kappa / (s @ fisher @ s)) * s
    new, info = step_jit(one, *args, cfg=cfg)
    assert bool(info.accepted)
    np.testing.assert_allclose(ravel_pytree(new)[0], expected, rtol=1e-3, atol=2e-5)
    # ... and not the full-minibatch step.
    full, _ = step_jit(one, *args, cfg=dataclasses.replace(cfg, fisher_every=1))
    assert np.max(np.abs(ravel_pytree(full)[0] - ravel_pytree(new)[0])) > 1e-4
