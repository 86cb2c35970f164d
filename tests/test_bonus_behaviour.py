"""benchmarks/bonus_behaviour.py: its statistics against NumPy, and its r_int against the
learn phase's own (the shared tiny AMF run of the toy env)."""

import dataclasses
import functools
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from amf_jax import phases, train_state

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
import bonus_behaviour  # noqa: E402

pytestmark = [pytest.mark.slow, pytest.mark.compile_bound]


def test_statistics_against_numpy():
    rng = np.random.default_rng(0)
    r, v = rng.normal(size=(2, 16, 3)), rng.normal(size=(16, 3))
    r = r[0] - 0.7 * v  # a bonus that pays less for speed
    d = (rng.random((16, 3)) < 0.2).astype(np.float32)
    got = jax.device_get(bonus_behaviour.behaviour(r, v, d))
    assert got["velocity_corr"] == pytest.approx(np.corrcoef(r.ravel(), v.ravel())[0, 1], 1e-5)
    z = (r[d == 1].mean() - r.mean()) / r.std()
    assert got["falls_z"] == pytest.approx(z, rel=1e-5)
    assert got["falls_per_1000_steps"] == pytest.approx(1000 * d.sum() / d.size)
    assert got["forward_velocity"] == pytest.approx(v.mean(), abs=1e-6)
    assert got["reward_std"] == pytest.approx(r.std(), rel=1e-5)
    # A constant velocity (an env without one) and a rollout without a fall give 0, not NaN.
    flat = jax.device_get(bonus_behaviour.behaviour(r, np.zeros_like(v), np.zeros_like(d)))
    assert flat["velocity_corr"] == 0.0 and flat["falls_z"] == 0.0


def test_bonus_is_the_learn_phases(tiny_amf_run):
    """At c = 1 (centred), where eq. 16 is not the identity on f."""
    trainer, states, _, _ = tiny_amf_run
    cfg = trainer.config
    cfg = dataclasses.replace(cfg, method=dataclasses.replace(cfg.method, center=1.0))
    spec = train_state.make_spec(cfg)
    key_roll, key_learn = jax.random.split(jax.random.PRNGKey(3))
    state, traj = jax.jit(trainer.phases.rollout)(states[-1], key_roll)
    _, metrics = jax.jit(functools.partial(phases.learn_phase, spec))(state, traj, key_learn)
    r_int = jax.jit(lambda s, t: bonus_behaviour.bonus(spec, s, t))(state, traj)
    assert r_int.shape == traj.reward.shape
    mean, std = float(metrics["intrinsic/reward_mean"]), float(metrics["intrinsic/reward_std"])
    assert float(jnp.mean(r_int)) == pytest.approx(mean, abs=1e-6) and abs(mean) < 1e-5
    assert float(jnp.std(r_int)) == pytest.approx(std, 1e-5) and std > 0
