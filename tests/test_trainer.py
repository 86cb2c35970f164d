"""The trainer's logic on smoke AMF runs of the toy env: warm-up, metrics, the 1-step snapshot,
eq. 15, one compile, vmapped seeds. MJX physics is not stepped here: the env wrappers on it are
tested in test_envs.py, one iteration per method family in test_methods.py."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from amf_jax import dynamics, meta
from amf_jax import trainer as trainer_lib

pytestmark = [pytest.mark.slow, pytest.mark.compile_bound]


def test_warmup_fills_the_buffer_without_counting_steps(tiny_amf_run):
    trainer, states, metrics, _ = tiny_amf_run
    batch = trainer.config.batch_size
    assert int(states[0].replay.size) == 0
    assert int(states[1].replay.size) == batch and int(states[1].env_steps) == 0
    assert metrics[0]["warmup"] == 1.0 and metrics[1]["warmup"] == 0.0
    assert int(states[3].replay.size) == 3 * batch and int(states[3].env_steps) == 2 * batch
    # Warm-up leaves the learners alone.
    same = jax.tree.map(jnp.array_equal, states[0].policy.params, states[1].policy.params)
    assert all(jax.tree.leaves(same))


def test_training_iteration_metrics_are_finite_and_alpha_moves(tiny_amf_run):
    _, states, metrics, _ = tiny_amf_run
    for m in metrics[1:]:
        for k, v in m.items():
            if k not in ("episode_return", "episode_length"):
                assert np.all(np.isfinite(v)), k
        assert m["meta/skipped"] == 0.0
    alpha = [float(s.intrinsic.alpha) for s in states]
    assert alpha[0] == alpha[1] == 0.0  # α₀ = 0, untouched by the warm-up
    assert alpha[2] != 0.0 and alpha[3] != alpha[2]
    q = np.asarray(states[3].intrinsic.q)
    assert q.sum() == pytest.approx(1.0, abs=1e-5) and np.all(q >= 0)
    changed = jax.tree.map(
        lambda a, b: not np.array_equal(a, b), states[1].policy.params, states[2].policy.params
    )
    assert all(jax.tree.leaves(changed))


def test_one_step_snapshot_is_the_previous_iterations_models(tiny_amf_run):
    _, states, _, _ = tiny_amf_run
    for before, after in ((states[1], states[2]), (states[2], states[3])):
        prev = after.intrinsic.prev_models
        eq = jax.tree.map(np.array_equal, prev, before.intrinsic.models)
        assert all(jax.tree.leaves(eq))
        moved = jax.tree.map(
            lambda a, b: not np.array_equal(a, b), after.intrinsic.models, before.intrinsic.models
        )
        assert any(jax.tree.leaves(moved))


def test_intrinsic_input_is_eq15_on_the_batch(tiny_amf_run):
    trainer, states, _, _ = tiny_amf_run
    state, batch = jax.jit(trainer.collect)(states[3])
    from amf_jax.intrinsic import amf

    # Recompute r^j by hand from the replay buffer's newest transitions and the two snapshots.
    n = trainer.config.batch_size
    ins = int(state.replay.insert)
    idx = (ins - n + jnp.arange(n)) % state.replay.obs.shape[0]
    x, y = amf.model_io(
        state.replay.obs[idx],
        state.replay.action[idx],
        state.replay.next_obs[idx],
        state.obs_stats,
        "next",
    )
    k = trainer.config.method.num_models
    cur = np.asarray(dynamics.log_probs(state.intrinsic.models, x, y))
    prev = np.asarray(dynamics.log_probs(state.intrinsic.prev_models, x, y))
    q = np.asarray(state.intrinsic.q)
    mix = np.log(np.sum(q[:, None] * np.exp(cur.astype(np.float64)), axis=0))
    want = mix[None] - prev
    t, e = batch.reward.shape
    got = np.asarray(batch.intrinsic_input).reshape(k, t * e)
    np.testing.assert_allclose(got, want, rtol=1e-4, atol=1e-3)
    g = jax.jit(jax.grad(meta.meta_objective), static_argnums=4)(
        state.intrinsic.alpha, state.policy, batch, jnp.arange(32), trainer.meta_spec
    )
    assert np.isfinite(float(g))


def test_iteration_compiles_once(tiny_amf_run):
    # The fresh state from `init` and the state `iteration` returns must have the same avals
    # (weak types included), else the second call compiles the whole iteration again.
    _, states, _, step = tiny_amf_run
    step(states[-1])
    assert step._cache_size() == 1


def test_vmap_train_over_two_seeds_gives_two_different_finite_results(tiny_amf_config):
    cfg = tiny_amf_config()
    cfg = dataclasses.replace(cfg, total_steps=cfg.batch_size)
    trainer = trainer_lib.make_trainer(cfg)
    states, metrics = jax.jit(jax.vmap(trainer.train))(jax.random.split(jax.random.PRNGKey(1), 2))
    alpha = np.asarray(states.intrinsic.alpha)
    assert alpha.shape == (2,) and np.all(np.isfinite(alpha)) and alpha[0] != alpha[1]
    loss = np.asarray(metrics["ppo/value_loss"])[:, -1]
    assert np.all(np.isfinite(loss)) and loss[0] != loss[1]
    p0, p1 = (jax.tree.map(lambda x, i=i: x[i], states.policy.params) for i in (0, 1))
    assert not np.array_equal(jax.tree.leaves(p0)[0], jax.tree.leaves(p1)[0])
