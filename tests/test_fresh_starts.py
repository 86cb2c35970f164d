"""Every episode starts from a state drawn for it (issue 21, item 7): the reset pool of
`envs.AutoResetWrapper`, on a stub env whose reset state is its key's draw and whose episodes
last exactly `LENGTH` steps (the time limit), so the number of episodes per iteration is known.
"""

import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from brax import envs as brax_envs

from amf_jax import envs

pytestmark = pytest.mark.compile_bound  # conftest.fast_compile: XLA's optimisations off

LENGTH = 3  # steps per episode


class _Drawn(brax_envs.Env):
    """A stub env: reset draws a 2-vector from its key (pipeline_state = obs); step adds 0."""

    def reset(self, rng):
        x = jax.random.normal(rng, (2,))
        zero = jnp.zeros((), jnp.float32)
        return brax_envs.State(x, x, zero, zero, {})

    def step(self, state, action):
        del action
        return state.replace(reward=jnp.ones(()))

    @property
    def observation_size(self):
        return 2

    @property
    def action_size(self):
        return 1

    @property
    def backend(self):
        return "stub"


def _env(pool):
    inner = envs.EpisodeWrapper(envs.PhysicsReset(_Drawn()), LENGTH)  # as make_env stacks them
    inner = envs.DelayedRewardWrapper(inner, 40)
    return envs.AutoResetWrapper(inner, pool)


def _starts(env, iterations, steps, num_envs=3, seed=0):
    """Start observations of every episode after the first, per iteration: [I, T, N] done and
    [I, T, N, 2] obs, with the pool refreshed before each iteration, as the trainer does."""
    key_reset, key = jax.random.split(jax.random.PRNGKey(seed))
    state = jax.vmap(env.reset)(jax.random.split(key_reset, num_envs))
    first = np.asarray(state.obs)

    @jax.jit
    def iteration(state, key):
        state = envs.refresh_reset_pool(env, state, key)
        pool = state.info["reset/obs"]

        def step(s, _):
            s = jax.vmap(env.step)(s, jnp.zeros((num_envs, 1)))
            return s, (s.done, s.obs)

        state, (done, obs) = jax.lax.scan(step, state, None, length=steps)
        return state, done, obs, pool

    dones, obs, pools = [], [], []
    for k in jax.random.split(key, iterations):
        state, d, o, p = iteration(state, k)
        dones.append(np.asarray(d) > 0)
        obs.append(np.asarray(o))
        pools.append(np.asarray(p))
    return first, np.array(dones), np.array(obs), np.array(pools)


@pytest.mark.parametrize("pool", [1, 4])
def test_each_episode_of_an_iteration_takes_the_next_state_of_its_pool(pool):
    # 12 steps of 3-step episodes: 4 episodes end per env and iteration (steps 3, 6, 9, 12).
    first, done, obs, pools = _starts(_env(pool), iterations=3, steps=12)
    assert done.sum(axis=1).tolist() == [[4, 4, 4]] * 3
    for i in range(3):
        for e in range(3):
            starts = obs[i, done[i, :, e], e]  # [4, 2]: the states the 4 episodes restart from
            want = pools[i, e, np.arange(4) % pool]  # the pool in order, wrapping at its size
            np.testing.assert_array_equal(starts, want)


def test_starts_are_distinct_when_an_env_ends_no_more_episodes_than_the_pool_holds():
    first, done, obs, pools = _starts(_env(4), iterations=5, steps=12, num_envs=3)
    starts = np.concatenate([first, obs[done]])  # 3 first episodes + 5 x 3 x 4 restarts
    assert len(starts) == 3 + 60
    assert len(np.unique(starts, axis=0)) == len(starts)
    # With one cached state (brax's behaviour, and this wrapper's before the pool) the 4
    # episodes of an iteration share 1 start: 15 distinct restarts of 60.
    _, done1, obs1, _ = _starts(_env(1), iterations=5, steps=12, num_envs=3)
    assert len(np.unique(obs1[done1], axis=0)) == 15


def test_fifth_episode_of_an_iteration_reuses_the_first_start_of_a_pool_of_four():
    _, done, obs, pools = _starts(_env(4), iterations=1, steps=15, num_envs=1)
    starts = obs[0, done[0, :, 0], 0]
    assert len(starts) == 5
    np.testing.assert_array_equal(starts[4], starts[0])
    assert len(np.unique(starts[:4], axis=0)) == 4


def test_pool_size_must_be_positive():
    with pytest.raises(ValueError, match="reset_pool must be >= 1, got 0"):
        envs.make_env("toy", reset_pool=0)  # the wrapper's check; toy: no MuJoCo model to load


def test_the_physics_reset_is_traced_once_for_the_first_reset_the_refreshes_and_the_shape():
    traced = []

    class Counted(_Drawn):
        def reset(self, rng):
            traced.append(rng.shape)  # runs when JAX traces, not when it runs compiled code
            return super().reset(rng)

    env = envs.AutoResetWrapper(envs.EpisodeWrapper(envs.PhysicsReset(Counted()), LENGTH))
    assert env.observation_size == 2
    state = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.PRNGKey(0), 3))
    for n in range(2):  # two programs that refresh, of different batch shapes
        refresh = jax.jit(lambda s, k: envs.refresh_reset_pool(env, s, k))
        batch = jax.tree.map(lambda x: x[: 3 - n], state)  # noqa: B023
        refresh(batch, jax.random.PRNGKey(1))
    assert traced == [(2,)]
    # Without PhysicsReset (a stack built by hand) the bare reset serves, traced each time.
    bare = envs.AutoResetWrapper(envs.EpisodeWrapper(Counted(), LENGTH))
    jax.jit(lambda s, k: envs.refresh_reset_pool(bare, s, k))(state, jax.random.PRNGKey(1))
    assert len(traced) == 2


def _first_resets(env, refresh: bool):
    """The first reset of 3 envs (then a refresh of their pools), one jitted program."""

    def run(keys, key):
        state = jax.vmap(env.reset)(keys)
        return envs.refresh_reset_pool(env, state, key) if refresh else state

    keys = jax.random.split(jax.random.PRNGKey(0), 3)
    return jax.device_get(jax.jit(run)(keys, jax.random.PRNGKey(1)))


def _jitted_against_plain(name: str) -> None:
    env = envs.make_env(name, episode_length=LENGTH, reset_pool=2)
    plain = envs.EpisodeWrapper(env.unwrapped, LENGTH)
    plain = envs.AutoResetWrapper(envs.DelayedRewardWrapper(plain, 40), 2)
    refresh = name == "toy"
    got, want = _first_resets(env, refresh), _first_resets(plain, refresh)
    jax.tree.map(np.testing.assert_array_equal, got, want)
    assert len(jax.tree.leaves(got)) > 10 and np.ptp(got.info["reset/obs"]) > 0


def test_the_jitted_physics_reset_gives_the_states_of_the_plain_one_on_toy():
    """`make_env`'s stack against the same wrappers over the bare env (the stack before
    PhysicsReset), bit for bit: the first states, their pools and every info field, and a
    refresh of the pools."""
    _jitted_against_plain("toy")


@pytest.mark.slow
def test_the_jitted_physics_reset_gives_the_states_of_the_plain_one_on_hopper(
    default_emitters_env,
):
    """As on toy, the first reset only (each program compiles MJX's reset, without XLA's
    optimisations on both sides), in a process with XLA:CPU's default emitters: the CLI's. The
    suite's older emitters round the two programs apart (4 of 108 floats, by ≈ 5e-10)."""
    code = "import test_fresh_starts as t; t._jitted_against_plain('hopper')"
    proc = subprocess.run(
        [sys.executable, "-c", code],
        capture_output=True,
        text=True,
        timeout=600,
        env=default_emitters_env,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
