"""What drives AMF's bonus (issue 18): the decomposition of r^j into its ensemble and
learning-progress parts against SciPy, and the mixing weights q on real Hopper warm-up data
under the two model schedules (slow: real MJX physics)."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy import stats

from amf_jax import running_stats
from amf_jax import train as train_mod
from amf_jax import trainer as trainer_lib
from amf_jax.intrinsic import amf

pytestmark = pytest.mark.compile_bound  # conftest.fast_compile: XLA's optimisations off

OBS, A, T, E = 3, 2, 6, 4


def _numpy_log_probs(models, k, x, y):
    h = np.asarray(x, np.float64)
    for j, layer in enumerate(models.mlp):
        h = h @ np.asarray(layer["w"][k]) + np.asarray(layer["b"][k])
        if j < len(models.mlp) - 1:
            h = np.tanh(h)
    std = np.exp(np.asarray(models.log_std[k], np.float64))
    return stats.norm.logpdf(np.asarray(y, np.float64), loc=h, scale=std).sum(-1)


def test_decomposition_sums_to_rj_and_matches_scipy():
    cfg = train_mod.load_config(["env=hopper", "method=amf", "method.model.hidden=[8,8]"])
    ensemble = amf.kld_ensemble(cfg, OBS, A, 2)
    models, _ = ensemble.init(jax.random.PRNGKey(0))
    prev, _ = ensemble.init(jax.random.PRNGKey(1))
    models = models._replace(log_std=models.log_std + jnp.array([[0.2], [-0.3]]))
    q = jnp.array([0.3, 0.7])
    state = amf.AMFState(models, prev, q, jnp.zeros(()))
    rng = np.random.default_rng(2)
    obs = jnp.asarray(rng.normal(size=(T, E, OBS)))
    act = jnp.asarray(rng.uniform(-1, 1, size=(T, E, A)))
    nxt = obs + 0.05 * jnp.asarray(rng.normal(size=(T, E, OBS)))
    z = jnp.zeros((T, E))
    traj = trainer_lib.Trajectory(
        obs=obs, raw_obs=obs, action=act, env_action=act, log_prob=z, reward=z,
        termination=z, truncation=z, raw_next_obs=nxt, extrinsic=z, episode_return=z,
        episode_length=z, done=z, forward_velocity=z,
    )  # fmt: skip
    obs_stats = running_stats.RunningStats(jnp.ones(()), jnp.zeros((OBS,)), jnp.ones((OBS,)))

    d = jax.jit(ensemble.diagnostics)(state, traj, obs_stats)
    r_j = jax.jit(ensemble.reward_input)(state, traj, obs_stats)  # [K, T, E]
    # The two parts sum to r^j's batch mean.
    np.testing.assert_allclose(
        d["intrinsic/ensemble_term"] + d["intrinsic/progress"], r_j.mean(axis=(1, 2)), rtol=1e-5
    )
    # Against SciPy: log q_j − log γ_j and log P_j^(l) − log P_j^(l−1).
    x = np.concatenate([np.asarray(obs), np.asarray(act)], -1).reshape(T * E, OBS + A)
    y = np.asarray(nxt).reshape(T * E, OBS)
    lp = np.stack([_numpy_log_probs(models, k, x, y) for k in range(2)])
    lp_prev = np.stack([_numpy_log_probs(prev, k, x, y) for k in range(2)])
    w = np.asarray(q)[:, None] * np.exp(lp)
    gamma = w / w.sum(0)
    np.testing.assert_allclose(
        d["intrinsic/ensemble_term"], np.mean(np.log(q)[:, None] - np.log(gamma), 1), rtol=1e-4
    )
    np.testing.assert_allclose(d["intrinsic/progress"], np.mean(lp - lp_prev, 1), rtol=1e-4)
    r_np = np.log(w.sum(0))[None] - lp_prev
    largest = np.bincount(np.argmax(r_np, 0), minlength=2) / (T * E)
    np.testing.assert_allclose(d["intrinsic/largest_fraction"], largest)


@pytest.mark.slow
def test_q_stays_interior_on_hopper_warmup_data_with_the_phase_schedule():
    """Two warm-up rollouts of real Hopper (16 envs x 128 steps), then two model phases at
    the paper's model sizes (2048 samples, 4 epochs of 64) from the same buffer. With the
    authors' schedule q stays interior; with the first version's (EM at every step) it
    collapses to one-hot in the first phase, as it did in the committed runs."""
    over = [
        "env=hopper",
        "method=amf",
        "preset=smoke",
        "num_envs=16",
        "unroll_length=128",
        "method.model.batch_size=2048",
        "method.model.minibatch_size=64",
        "method.model.epochs=4",
    ]
    base = trainer_lib.make_trainer(train_mod.load_config(over))
    state = jax.jit(base.init)(jax.random.PRNGKey(0))
    fresh = state.intrinsic  # the schedule changes no initial value (models, q)
    rollout = jax.jit(base.phases.rollout)
    for key in jax.random.split(jax.random.PRNGKey(1), 2):
        state, traj = rollout(state, key)
        raw = traj.raw_obs.reshape(-1, traj.raw_obs.shape[-1])
        state = state._replace(obs_stats=running_stats.update(state.obs_stats, raw))

    min_q = {}
    for schedule in ("phase", "step"):
        cfg = train_mod.load_config([*over, f"method.model.schedule={schedule}"])
        trainer = trainer_lib.make_trainer(cfg)
        s = state._replace(intrinsic=fresh)
        model = jax.jit(trainer.phases.model)
        mins = []
        for key in jax.random.split(jax.random.PRNGKey(5), 2):
            s, metrics = model(s, key)
            mins.append(float(jnp.min(s.intrinsic.q)))
            np.testing.assert_allclose(metrics["model/q"], s.intrinsic.q)
        min_q[schedule] = mins
    assert min(min_q["phase"]) > 0.01, min_q
    assert max(min_q["step"]) < 1e-6, min_q


def test_first_version_keys_restore_the_old_model_phase():
    cfg = train_mod.load_config(
        ["method.model.schedule=step", "method.model.init=glorot", "method.meta_eps=1e-8"]
    )
    assert dataclasses.asdict(cfg.method.model)["schedule"] == "step"
    assert cfg.method.model.init == "glorot" and cfg.method.meta_eps == 1e-8
    default = train_mod.load_config([])
    assert (default.method.model.schedule, default.method.model.init) == ("phase", "orthogonal")
    assert (default.method.meta_eps, default.method.meta_clip) == (1e-5, 0.5)
    assert default.method.meta_normalizer == "hold"
    assert default.method.model.out_init_scale == 0.01
