"""benchmarks/constant_obs.py: the observation entries that never change, against a loop."""

import sys
from pathlib import Path
from typing import NamedTuple

import jax.numpy as jnp
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
import constant_obs  # noqa: E402


def _loop(obs):
    idx = [j for j in range(obs.shape[1]) if all(obs[t, j] == obs[0, j] for t in range(len(obs)))]
    return idx, [obs[0, j] for j in idx]


def test_unchanged_matches_a_loop():
    rng = np.random.default_rng(0)
    obs = rng.normal(size=(41, 12)).astype(np.float32)
    obs[:, [2, 7]] = [1.5, 0.0]  # never change
    obs[:, 9] = 4.0
    obs[40, 9] = 4.0 + 1e-6  # changes at the last step only
    obs[:, 11] = obs[0, 11]
    obs[20, 11] = -obs[0, 11]  # and back
    idx, values = constant_obs.unchanged(obs)
    want_idx, want_values = _loop(obs)
    assert idx.tolist() == want_idx == [2, 7]
    np.testing.assert_array_equal(values, want_values)


class _State(NamedTuple):
    obs: jnp.ndarray
    t: jnp.ndarray


class _Env:
    """A brax-like env whose observation is [the step count, 3, the last action's first entry,
    -2, 0 at the reset and 7 after]: entries 1 and 3 never change, entry 0 always does, entry 2
    with the actions, entry 4 only from the reset to the first step."""

    action_size = 2

    def reset(self, key):
        return _State(jnp.array([0.0, 3.0, 0.0, -2.0, 0.0]), jnp.float32(0.0))

    def step(self, state, action):
        t = state.t + 1.0
        return _State(jnp.array([t, 3.0, action[0], -2.0, 7.0]), t)


def test_constant_entries_steps_an_env_from_its_reset():
    idx, values, size = constant_obs.constant_entries(_Env(), steps=5, seed=0)
    assert size == 5 and idx.tolist() == [1, 3]
    np.testing.assert_array_equal(values, [3.0, -2.0])
