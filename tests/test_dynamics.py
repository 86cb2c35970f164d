"""Tests of amf_jax.dynamics against SciPy, NumPy loops and dense linear algebra."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.flatten_util import ravel_pytree
from scipy import integrate, stats

from amf_jax import config as config_lib
from amf_jax import dynamics, model_update, trust_region

pytestmark = pytest.mark.compile_bound  # conftest.fast_compile: XLA's optimisations off

I_SIZE, O_SIZE = 3, 2
CFG = config_lib.DynamicsConfig(hidden=(16, 16), batch_size=128, minibatch_size=32, epochs=2)
STEP_CFG = dataclasses.replace(CFG, schedule="step")
update_jit = jax.jit(model_update.update, static_argnames="cfg")
step_jit = jax.jit(trust_region.trust_region_step, static_argnames="cfg")
context_jit = jax.jit(model_update.step_context)
init_jit = jax.jit(dynamics.init, static_argnums=(1, 2, 3))
log_probs_jit = jax.jit(dynamics.log_probs)
mean_kl_jit = jax.jit(trust_region.mean_kl)


def _synthetic(key, k, n, noise=0.1):
    """y = sin(x W) + noise, the same W for every call; x, y [k, n, ·]."""
    w = jax.random.normal(jax.random.PRNGKey(42), (I_SIZE, O_SIZE))
    key_x, key_n = jax.random.split(key)
    x = jax.random.normal(key_x, (k, n, I_SIZE))
    y = jnp.sin(x @ w) + noise * jax.random.normal(key_n, (k, n, O_SIZE))
    return x, y


def _numpy_mean(params, k, x):
    """Independent forward pass of model k in NumPy."""
    h = np.asarray(x, np.float64)
    layers = params.mlp
    for j, layer in enumerate(layers):
        h = h @ np.asarray(layer["w"][k]) + np.asarray(layer["b"][k])
        if j < len(layers) - 1:
            h = np.tanh(h)
    return h


def test_gaussian_log_prob_matches_scipy():
    rng = np.random.default_rng(0)
    mean, log_std, y = rng.normal(size=(3, 5))
    expected = np.sum(stats.norm.logpdf(y, loc=mean, scale=np.exp(log_std)))
    got = dynamics.gaussian_log_prob(jnp.array(mean), jnp.array(log_std), jnp.array(y))
    np.testing.assert_allclose(got, expected, rtol=1e-5)


def test_gaussian_kl_matches_closed_form_and_integration():
    rng = np.random.default_rng(1)
    mp, lsp, mq, lsq = rng.normal(scale=0.7, size=(4, 3))
    sp, sq = np.exp(lsp), np.exp(lsq)
    closed = np.sum(np.log(sq / sp) + (sp**2 + (mp - mq) ** 2) / (2 * sq**2) - 0.5)
    numeric = 0.0
    for o in range(3):  # factorised: KL is the sum of the 1-D KLs
        p = stats.norm(mp[o], sp[o])
        q = stats.norm(mq[o], sq[o])
        integrand = lambda t, p=p, q=q: p.pdf(t) * (p.logpdf(t) - q.logpdf(t))
        numeric += integrate.quad(integrand, -30, 30, limit=200)[0]
    got = dynamics.gaussian_kl(*(jnp.array(a) for a in (mp, lsp, mq, lsq)))
    np.testing.assert_allclose(got, closed, rtol=1e-5)
    np.testing.assert_allclose(got, numeric, rtol=1e-5)
    same = dynamics.gaussian_kl(jnp.array(mp), jnp.array(lsp), jnp.array(mp), jnp.array(lsp))
    np.testing.assert_allclose(same, 0.0, atol=1e-7)
    # Tiny KLs (short line-search steps) keep their relative precision in float32.
    tiny = dynamics.gaussian_kl(
        jnp.array(mp, jnp.float32) + 1e-4,
        jnp.array(lsp, jnp.float32) + 1e-4,
        jnp.array(mp, jnp.float32),
        jnp.array(lsp, jnp.float32),
    )
    expected_tiny = np.sum(0.5 * (np.expm1(2e-4) - 2e-4) + 0.5 * (1e-4 / sp) ** 2)
    np.testing.assert_allclose(tiny, expected_tiny, rtol=1e-2)


def test_mixture_log_likelihood_responsibilities_and_em_match_numpy_loops():
    rng = np.random.default_rng(2)
    k, b = 3, 7
    log_p = rng.normal(-2.0, 1.5, size=(k, b))
    q = np.array([0.2, 0.5, 0.3])
    ll = np.zeros(b)
    resp = np.zeros((k, b))
    for j in range(b):
        total = np.sum(q * np.exp(log_p[:, j]))
        ll[j] = np.log(total)
        for i in range(k):
            resp[i, j] = q[i] * np.exp(log_p[i, j]) / total
    q_new = resp.mean(axis=1)
    lp, qq = jnp.array(log_p), jnp.array(q)
    np.testing.assert_allclose(dynamics.mixture_log_likelihood(lp, qq), ll, rtol=1e-5)
    np.testing.assert_allclose(dynamics.responsibilities(lp, qq), resp, rtol=1e-5)
    np.testing.assert_allclose(dynamics.em_update(lp, qq), q_new, rtol=1e-5)
    # logsumexp keeps very negative log-likelihoods finite; the shift drops out of EM.
    np.testing.assert_allclose(
        dynamics.mixture_log_likelihood(lp - 1000.0, qq), ll - 1000.0, rtol=1e-5
    )
    np.testing.assert_allclose(dynamics.em_update(lp - 1000.0, qq), q_new, rtol=1e-5)


def test_init_gives_independent_models_with_unit_variance():
    params = init_jit(jax.random.PRNGKey(0), I_SIZE, O_SIZE, CFG)
    assert params.log_std.shape == (2, O_SIZE)
    np.testing.assert_array_equal(params.log_std, 0.0)
    shapes = [leaf["w"].shape for leaf in params.mlp]
    assert shapes == [(2, I_SIZE, 16), (2, 16, 16), (2, 16, O_SIZE)]
    for layer in params.mlp:
        assert not np.allclose(layer["w"][0], layer["w"][1])
    other = init_jit(jax.random.PRNGKey(1), I_SIZE, O_SIZE, CFG)
    assert not np.allclose(other.mlp[0]["w"], params.mlp[0]["w"])


def test_log_probs_shape_and_member_equals_single_model():
    cfg = dataclasses.replace(CFG, num_models=3)
    params = init_jit(jax.random.PRNGKey(3), I_SIZE, O_SIZE, cfg)
    params = params._replace(log_std=jnp.array([[0.1, -0.2], [0.0, 0.3], [-0.5, 0.2]]))
    x, y = _synthetic(jax.random.PRNGKey(4), 1, 9)
    x, y = x[0], y[0]
    log_p = log_probs_jit(params, x, y)
    assert log_p.shape == (3, 9)
    for k in range(3):
        one = dynamics.member(params, k)
        mean = dynamics.apply_member(one, x)
        np.testing.assert_allclose(mean, _numpy_mean(params, k, x), rtol=1e-4, atol=1e-5)
        expected = stats.norm.logpdf(
            np.asarray(y), loc=np.asarray(mean), scale=np.exp(np.asarray(one.log_std))
        ).sum(-1)
        np.testing.assert_allclose(log_p[k], expected, rtol=1e-5)


def test_mean_kl_shared_and_own_inputs():
    params = init_jit(jax.random.PRNGKey(5), I_SIZE, O_SIZE, CFG)
    moved = jax.tree_util.tree_map(lambda a: a + 0.05, params)
    x, _ = _synthetic(jax.random.PRNGKey(6), 2, 11)
    own = mean_kl_jit(moved, params, x)
    assert own.shape == (2,)
    for k in range(2):
        pk, mk = dynamics.member(params, k), dynamics.member(moved, k)
        kls = [
            dynamics.gaussian_kl(
                dynamics.apply_member(mk, x[k, b]),
                mk.log_std,
                dynamics.apply_member(pk, x[k, b]),
                pk.log_std,
            )
            for b in range(11)
        ]
        np.testing.assert_allclose(own[k], np.mean(kls), rtol=1e-5)
    shared = mean_kl_jit(moved, params, x[0])
    np.testing.assert_allclose(shared[0], own[0], rtol=1e-6)
    np.testing.assert_allclose(mean_kl_jit(params, params, x), 0.0, atol=1e-7)


def test_conjugate_gradient_solves_spd_system():
    rng = np.random.default_rng(7)
    a = rng.normal(size=(6, 6))
    a = a @ a.T + 0.5 * np.eye(6)
    b = rng.normal(size=6)
    got = trust_region._conjugate_gradient(lambda v: jnp.array(a) @ v, jnp.array(b), 12)
    np.testing.assert_allclose(got, np.linalg.solve(a, b), rtol=1e-3, atol=1e-4)
    zero = trust_region._conjugate_gradient(lambda v: jnp.array(a) @ v, jnp.zeros(6), 5)
    np.testing.assert_array_equal(zero, 0.0)  # no 0/0 on a zero right-hand side


def _one_model_problem(cfg, seed=8, n=32):
    params = init_jit(jax.random.PRNGKey(seed), I_SIZE, O_SIZE, cfg)
    x, y = _synthetic(jax.random.PRNGKey(seed + 1), cfg.num_models, n)
    q = jnp.full((cfg.num_models,), 1.0 / cfg.num_models)
    ctx = context_jit(params, q, x, y)
    return params, x, y, ctx


def test_trust_region_step_respects_kl_and_improves():
    params, x, y, ctx = _one_model_problem(CFG)
    one = dynamics.member(params, 0)
    args = (x[0], y[0], ctx.log_q[0], ctx.log_others[0])
    new, info = step_jit(one, *args, cfg=CFG)
    obj = lambda p: dynamics.member_objective(p, *args, CFG.c_reg)
    kl = trust_region._member_mean_kl(new, one, x[0])
    assert bool(info.accepted)
    assert 0.0 < kl <= CFG.accept_ratio * CFG.kappa
    np.testing.assert_allclose(info.kl, kl, rtol=1e-5)
    assert obj(new) > obj(one)
    np.testing.assert_allclose(info.improvement, obj(new) - obj(one), rtol=1e-3)


def test_closed_form_fisher_equals_autodiff_hessian_vector_product():
    params, x, _, _ = _one_model_problem(CFG)
    one = dynamics.member(params, 0)._replace(log_std=jnp.array([0.3, -0.4]))
    flat, unravel = ravel_pytree(one)
    kl = lambda f: trust_region._member_mean_kl(unravel(f), one, x[0])
    _, hvp = jax.linearize(jax.grad(kl), flat)
    fvp = trust_region._kl_fisher(one, x[0], unravel)
    for seed in range(3):
        v = jax.random.normal(jax.random.PRNGKey(seed), flat.shape)
        np.testing.assert_allclose(fvp(v), hvp(v), rtol=1e-4, atol=1e-5)


def test_trust_region_step_is_the_natural_gradient_step():
    # Tiny model: compare with a dense Fisher (Hessian of the KL), solve and scaling.
    cfg = dataclasses.replace(CFG, hidden=(4,), cg_iters=40, num_models=1)
    params, x, y, ctx = _one_model_problem(cfg, seed=10)
    one = dynamics.member(params, 0)
    args = (x[0], y[0], ctx.log_q[0], ctx.log_others[0])
    assert np.all(np.isneginf(ctx.log_others))  # K = 1: no other models
    flat, unravel = ravel_pytree(one)

    @jax.jit
    def dense(f):
        kl = lambda ff: trust_region._member_mean_kl(unravel(ff), one, x[0])
        obj = lambda ff: dynamics.member_objective(unravel(ff), *args, cfg.c_reg)
        return jax.hessian(kl)(f), jax.grad(obj)(f)

    hess, g = dense(flat)
    fisher = np.asarray(hess, np.float64) + cfg.cg_damping * np.eye(flat.size)
    s = np.linalg.solve(fisher, np.asarray(g, np.float64))
    expected = np.asarray(flat) + np.sqrt(2 * cfg.kappa / (s @ fisher @ s)) * s
    new, info = step_jit(one, *args, cfg=cfg)
    assert bool(info.accepted)
    np.testing.assert_allclose(ravel_pytree(new)[0], expected, rtol=1e-3, atol=2e-5)


def test_trust_region_step_rejects_and_keeps_old_params():
    cfg = dataclasses.replace(CFG, accept_ratio=0.0)  # no positive KL is acceptable
    params, x, y, ctx = _one_model_problem(cfg)
    one = dynamics.member(params, 1)
    new, info = step_jit(one, x[1], y[1], ctx.log_q[1], ctx.log_others[1], cfg=cfg)
    assert not bool(info.accepted)
    assert float(info.kl) == 0.0 and float(info.improvement) == 0.0
    for a, b in zip(jax.tree_util.tree_leaves(new), jax.tree_util.tree_leaves(one), strict=True):
        np.testing.assert_array_equal(a, b)


def test_step_context_matches_numpy():
    cfg = dataclasses.replace(CFG, num_models=3)
    params, x, y, _ = _one_model_problem(cfg, n=5)
    q = jnp.array([0.5, 0.3, 0.2])
    ctx = context_jit(params, q, x, y)
    lp = np.stack([np.asarray(log_probs_jit(params, x[i], y[i])) for i in range(3)], 1)
    for i in range(3):  # lp[j, i, b]: model j on minibatch i
        others = [j for j in range(3) if j != i]
        expected = np.log(sum(q[j] * np.exp(lp[j, i]) for j in others))
        np.testing.assert_allclose(ctx.log_others[i], expected, rtol=1e-5)
    union = lp.reshape(3, 15)
    np.testing.assert_allclose(ctx.q_new, dynamics.em_update(jnp.array(union), q), rtol=1e-5)
    np.testing.assert_allclose(np.sum(ctx.q_new), 1.0, rtol=1e-6)


def test_update_single_step_is_simultaneous_from_the_start_point():
    # One epoch of one minibatch: every model steps from the same start, q takes one EM step.
    # In float64: in float32 the conjugate-gradient step of the vmapped update and of the lone
    # step round apart by up to 3e-4 of the step (the XLA:CPU of 2026-12-17's CI), as far as a
    # sequential update would be; in float64 they agree to 1e-13 and the sequential one is 5e-5 off.
    with jax.enable_x64(True):
        cfg = dataclasses.replace(STEP_CFG, batch_size=32, minibatch_size=32, epochs=1)
        params, x, y, _ = _one_model_problem(cfg, seed=12)
        q = jnp.array([0.7, 0.3])
        new, q_new, metrics = update_jit(params, q, x, y, jax.random.PRNGKey(0), cfg=cfg)
        assert ravel_pytree(new)[0].dtype == jnp.float64
        ctx = context_jit(params, q, x, y)  # the objective is a mean: order-free
        np.testing.assert_allclose(q_new, ctx.q_new, rtol=1e-10)
        for i in range(2):
            ref, _ = step_jit(
                dynamics.member(params, i), x[i], y[i], ctx.log_q[i], ctx.log_others[i], cfg=cfg
            )
            np.testing.assert_allclose(
                ravel_pytree(dynamics.member(new, i))[0],
                ravel_pytree(ref)[0],
                rtol=1e-9,
                atol=1e-11,
            )
        np.testing.assert_allclose(metrics["model/q"], q_new)


def test_update_raises_likelihood_over_phases_and_keeps_q_on_simplex():
    params = init_jit(jax.random.PRNGKey(20), I_SIZE, O_SIZE, CFG)
    q = jnp.array([0.5, 0.5])
    key = jax.random.PRNGKey(21)
    x_eval, y_eval = _synthetic(jax.random.PRNGKey(99), 1, 512)

    def eval_ll(p, qq):
        return float(
            jnp.mean(dynamics.mixture_log_likelihood(log_probs_jit(p, x_eval[0], y_eval[0]), qq))
        )

    lls = [eval_ll(params, q)]
    for _ in range(4):
        key_data, key_update, key = jax.random.split(key, 3)
        x, y = _synthetic(key_data, 3, CFG.batch_size)  # row 2: the fresh EM batch
        start = params
        params, q, m = update_jit(
            params, q, x[:2], y[:2], key_update, cfg=CFG, em_batch=(x[2], y[2])
        )
        lls.append(eval_ll(params, q))
        assert np.all(q >= 0.0) and abs(float(jnp.sum(q)) - 1.0) < 1e-5
        assert float(m["model/nll"]) < float(m["model/nll_start"])
        assert 0.0 < float(m["model/accept_rate"]) <= 1.0
        assert float(m["model/step_kl_max"]) <= CFG.accept_ratio * CFG.kappa
        np.testing.assert_allclose(
            m["model/kl"], jnp.mean(mean_kl_jit(params, start, x[:2])), rtol=1e-5
        )
        assert all(np.all(np.isfinite(v)) for v in m.values())
    assert np.all(np.diff(lls) > 0.0), lls


def test_adam_option_runs_and_learns():
    cfg = dataclasses.replace(CFG, optimizer="adam", adam_lr=3e-3)
    params = init_jit(jax.random.PRNGKey(30), I_SIZE, O_SIZE, cfg)
    x, y = _synthetic(jax.random.PRNGKey(31), 3, cfg.batch_size)
    q0 = jnp.array([0.5, 0.5])
    new, q, m = update_jit(
        params, q0, x[:2], y[:2], jax.random.PRNGKey(32), cfg=cfg, em_batch=(x[2], y[2])
    )
    assert float(m["model/nll"]) < float(m["model/nll_start"]) - 0.05
    assert float(m["model/accept_rate"]) == 1.0
    assert abs(float(jnp.sum(q)) - 1.0) < 1e-5


def test_jit_vmap_over_seeds_matches_single_runs_and_does_not_retrace():
    keys = jax.random.split(jax.random.PRNGKey(40), 3)
    params = jax.vmap(lambda k: dynamics.init(k, I_SIZE, O_SIZE, CFG))(keys[:2])
    x, y = jax.vmap(lambda k: _synthetic(k, 3, CFG.batch_size))(keys[1:])
    em = (x[:, 2], y[:, 2])
    x, y = x[:, :2], y[:, :2]
    q = jnp.array([[0.5, 0.5], [0.7, 0.3]])
    update_keys = jax.random.split(keys[2], 2)
    batched = jax.jit(
        jax.vmap(model_update.update, in_axes=(0, 0, 0, 0, 0, None, 0)), static_argnums=5
    )(params, q, x, y, update_keys, CFG, em)
    size = update_jit._cache_size()
    for s in range(2):
        single = update_jit(
            dynamics.member(params, s),
            q[s],
            x[s],
            y[s],
            update_keys[s],
            cfg=CFG,
            em_batch=(em[0][s], em[1][s]),
        )
        for a, b in zip(
            jax.tree_util.tree_leaves(single), jax.tree_util.tree_leaves(batched), strict=True
        ):
            np.testing.assert_allclose(a, b[s], rtol=2e-4, atol=2e-5)
    # Fresh values of the same shapes reuse the compiled update.
    assert update_jit._cache_size() == max(size, 1)


def test_update_rejects_wrong_batch_shape():
    params = init_jit(jax.random.PRNGKey(0), I_SIZE, O_SIZE, CFG)
    x, y = _synthetic(jax.random.PRNGKey(1), 2, 64)
    with pytest.raises(ValueError, match="128"):
        model_update.update(params, jnp.array([0.5, 0.5]), x, y, jax.random.PRNGKey(2), CFG)


def _numpy_log_probs(params, k, x, y):
    """log P_k(y_b|x_b) [B] by scipy, on the NumPy forward pass."""
    mean = _numpy_mean(params, k, x)
    std = np.exp(np.asarray(params.log_std[k], np.float64))
    return stats.norm.logpdf(np.asarray(y, np.float64), loc=mean, scale=std).sum(-1)


def test_phase_schedule_matches_a_plain_loop(x64):
    """schedule="phase": each model's steps see the other model and q of the phase's start
    (iteration l − 1) at every step; EM then iterates over the fresh batch's minibatches
    under the start models; both are installed at the end. Reference: a Python loop over
    models and steps (the others' terms in NumPy) and a NumPy EM loop. In float64 (the x64
    fixture), as the single-step test above: in float32 the vmapped phase and the loop of lone
    steps round apart by up to 1 % of an output weight's update on some XLA:CPU targets (an
    AVX-512 EPYC), beyond any tolerance that would still catch a wrong schedule."""
    cfg = dataclasses.replace(CFG, batch_size=64, minibatch_size=32, epochs=2)
    params = init_jit(jax.random.PRNGKey(50), I_SIZE, O_SIZE, cfg)
    assert ravel_pytree(params)[0].dtype == jnp.float64
    x, y = _synthetic(jax.random.PRNGKey(51), 3, cfg.batch_size)
    em = (x[2], y[2])
    x, y = x[:2], y[:2]
    q0 = np.array([0.6, 0.4])
    key = jax.random.PRNGKey(52)
    new, q_new, _ = update_jit(params, jnp.asarray(q0), x, y, key, cfg=cfg, em_batch=em)

    idx = np.asarray(model_update._minibatch_indices(key, cfg))  # [S, K, M], the shuffles
    for i in range(2):
        j = 1 - i
        model = dynamics.member(params, i)
        for s in range(idx.shape[0]):
            b = idx[s, i]
            others = np.log(q0[j]) + _numpy_log_probs(params, j, x[i][b], y[i][b])  # start φ_j
            model, _ = step_jit(
                model, x[i][b], y[i][b], jnp.log(q0[i]), jnp.asarray(others), cfg=cfg
            )
        np.testing.assert_allclose(
            ravel_pytree(dynamics.member(new, i))[0],
            ravel_pytree(model)[0],
            rtol=1e-9,
            atol=1e-11,
        )

    em_cfg = dataclasses.replace(cfg, num_models=1)
    em_key = jax.random.fold_in(key, 1)
    em_idx = np.asarray(model_update._minibatch_indices(em_key, em_cfg))[:, 0]
    log_p = np.stack([_numpy_log_probs(params, k, em[0], em[1]) for k in range(2)])
    q = q0.copy()
    for b in em_idx:
        w = q[:, None] * np.exp(log_p[:, b])
        q = np.mean(w / w.sum(0), axis=1)
    np.testing.assert_allclose(q_new, q, rtol=1e-10)
    assert not np.allclose(q, q0)  # EM moved


def test_init_orthogonal_with_small_output_layer_and_the_glorot_option():
    params = init_jit(jax.random.PRNGKey(60), I_SIZE, O_SIZE, CFG)
    for k in range(2):
        hidden = np.asarray(params.mlp[1]["w"][k])  # [16, 16]: square, so W^T W = 2 I
        np.testing.assert_allclose(hidden.T @ hidden, 2.0 * np.eye(16), atol=1e-4)
        out = np.asarray(params.mlp[2]["w"][k])  # [16, O]: orthonormal columns, scale 0.01
        np.testing.assert_allclose(out.T @ out, 1e-4 * np.eye(O_SIZE), atol=1e-9)
    # Every model starts near N(0, I): predicted means are O(0.01).
    x, _ = _synthetic(jax.random.PRNGKey(61), 1, 50)
    assert float(jnp.max(jnp.abs(dynamics.predict(params, x[0])))) < 0.1
    glorot = init_jit(
        jax.random.PRNGKey(60), I_SIZE, O_SIZE, dataclasses.replace(CFG, init="glorot")
    )
    limit = np.sqrt(6.0 / (16 + O_SIZE))  # Glorot-uniform bound of the output layer
    w = np.asarray(glorot.mlp[2]["w"])
    assert np.all(np.abs(w) <= limit) and np.max(np.abs(w)) > 0.5 * limit


def test_phase_schedule_needs_an_em_batch():
    params = init_jit(jax.random.PRNGKey(0), I_SIZE, O_SIZE, CFG)
    x, y = _synthetic(jax.random.PRNGKey(1), 2, CFG.batch_size)
    with pytest.raises(ValueError, match="em_batch"):
        model_update.update(params, jnp.array([0.5, 0.5]), x, y, jax.random.PRNGKey(2), CFG)
