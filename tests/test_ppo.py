"""PPO pieces against plain Python/NumPy references."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from amf_jax import networks, ppo

pytestmark = pytest.mark.compile_bound  # conftest.fast_compile: XLA's optimisations off


def _gae_loop(r, v, v_next, term, trunc, gamma, lam):
    """Textbook backward loop: bootstrap at truncation, not at termination; cut at either."""
    adv = np.zeros_like(r)
    running = 0.0
    for t in reversed(range(len(r))):
        delta = r[t] + gamma * (1.0 - term[t]) * v_next[t] - v[t]
        done = max(term[t], trunc[t])
        running = delta + gamma * lam * (1.0 - done) * running
        adv[t] = running
    return adv


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_gae_matches_python_loop_with_terminations_and_truncations(seed):
    rng = np.random.default_rng(seed)
    t = 97
    r, v, v_next = rng.normal(size=(3, t))
    term = (rng.random(t) < 0.08).astype(np.float64)
    trunc = (rng.random(t) < 0.08).astype(np.float64) * (1 - term)
    assert term.sum() > 0 and trunc.sum() > 0
    got = jax.jit(ppo.gae, static_argnums=(5, 6))(r, v, v_next, term, trunc, 0.99, 0.95)
    np.testing.assert_allclose(got, _gae_loop(r, v, v_next, term, trunc, 0.99, 0.95), atol=2e-5)


def test_gae_truncation_counts_the_released_reward_and_bootstraps():
    # One step that is both the last of an episode by time limit and a delayed release.
    r = np.array([0.0, 5.0, 0.0])
    v = np.array([1.0, 2.0, 3.0])
    v_next = np.array([2.0, 7.0, 4.0])  # V(true last obs) = 7 at the truncation
    trunc = np.array([0.0, 1.0, 0.0])
    term = np.zeros(3)
    adv = np.asarray(ppo.gae(r, v, v_next, term, trunc, 0.5, 1.0))
    # t=1: δ = 5 + 0.5*7 - 2 = 6.5, trace cut after it.
    assert adv[1] == pytest.approx(6.5)
    # t=0: δ = 0 + 0.5*2 - 1 = 0, plus 0.5*1*6.5.
    assert adv[0] == pytest.approx(3.25)
    # Termination instead: no bootstrap.
    adv_term = np.asarray(ppo.gae(r, v, v_next, trunc, term, 0.5, 1.0))
    assert adv_term[1] == pytest.approx(3.0)


def test_clipped_surrogate_matches_numpy():
    rng = np.random.default_rng(3)
    lp, blp, adv = rng.normal(size=(3, 50)) * 0.3
    ratio = np.exp(lp - blp)
    want = np.mean(np.minimum(ratio * adv, np.clip(ratio, 0.8, 1.2) * adv))
    assert float(ppo.clipped_surrogate(lp, blp, adv, 0.2)) == pytest.approx(want, rel=1e-5)


def test_value_loss_matches_numpy():
    rng = np.random.default_rng(4)
    obs = rng.normal(size=(20, 3))
    target, old = rng.normal(size=(2, 20))
    w = rng.normal(size=3)
    apply = lambda p, o: o @ p  # noqa: E731
    v = obs @ w
    vc = old + np.clip(v - old, -0.2, 0.2)
    want = 0.5 * 0.5 * np.mean(np.maximum((v - target) ** 2, (vc - target) ** 2))
    got = ppo.value_loss(jnp.asarray(w), apply, obs, target, old, 0.2, 0.5)
    assert float(got) == pytest.approx(want, rel=1e-5)


def test_gaussian_log_prob_and_entropy_match_scipy():
    from scipy import stats

    rng = np.random.default_rng(5)
    mean, log_std, x = rng.normal(size=(3, 4))
    want = stats.norm.logpdf(x, mean, np.exp(log_std)).sum()
    assert float(networks.gaussian_log_prob(mean, log_std, x)) == pytest.approx(want, rel=1e-5)
    want_h = stats.norm.entropy(0.0, np.exp(log_std)).sum()
    assert float(networks.gaussian_entropy(log_std)) == pytest.approx(want_h, rel=1e-5)


def test_minibatch_indices_are_permutations_per_epoch():
    idx = np.asarray(ppo.minibatch_indices(jax.random.PRNGKey(0), 128, 32, 3))
    assert idx.shape == (12, 32)
    for e in range(3):
        assert sorted(idx[4 * e : 4 * (e + 1)].ravel()) == list(range(128))
    assert not np.array_equal(idx[:4], idx[4:8])
    with pytest.raises(ValueError, match="not divisible"):
        ppo.minibatch_indices(jax.random.PRNGKey(0), 100, 32, 1)


def test_optimizer_learning_rate_decays_linearly_to_zero():
    tx = ppo.make_optimizer(1.0, 1e9, total_updates=4)
    params = jnp.zeros(())
    state = tx.init(params)
    steps = []
    for _ in range(5):
        updates, state = tx.update(jnp.ones(()), state, params)
        steps.append(float(updates))
    # Adam's first steps on a constant gradient are -lr; lr = 1, .75, .5, .25, 0.
    np.testing.assert_allclose(steps, [-1.0, -0.75, -0.5, -0.25, 0.0], atol=1e-4)


@pytest.mark.parametrize("shape", [(11, 64), (64, 64), (64, 3), (3, 64)])
def test_orthogonal_init_matches_lapack_qr_initialiser(shape):
    key = jax.random.PRNGKey(7)
    ours = networks.orthogonal(1.5)(key, shape)
    ref = jax.nn.initializers.orthogonal(1.5)(key, shape)  # LAPACK QR
    np.testing.assert_allclose(ours, ref, atol=2e-6)
    small = min(shape)
    gram = ours.T @ ours if shape[0] >= shape[1] else ours @ ours.T
    np.testing.assert_allclose(gram, 2.25 * np.eye(small), atol=1e-5)
