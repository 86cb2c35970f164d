"""Tests of amf_jax.envs against NumPy references, on real MJX Hopper physics.

Physics is compiled once (module-scoped fixture): a jitted vmapped reset, a jitted
``lax.scan`` rollout called twice (before and after ``refresh_reset_pool``), and the jitted
refresh. The rollout steps 2 x NUM_ENVS envs of make_env's stack side by side, the first
NUM_ENVS with Δ = 0 and the others with Δ = DELAY (Δ a vmapped argument), from the same
starts, pools and actions.
"""

import copy
import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from brax import envs as brax_envs

from amf_jax import config as config_lib
from amf_jax import envs

pytestmark = pytest.mark.compile_bound  # conftest.fast_compile: XLA's optimisations off

NUM_ENVS = 4
HALF = 75  # steps before and after the reset-pool refresh
EPISODE_LENGTH = 60
DELAY = 40
# Per-env action amplitude: full random actions topple Hopper in 10-50 steps (terminations),
# small ones let it stand until the time limit (truncations, and releases at count == Δ).
ACTION_SCALE = jnp.array([1.0, 0.3, 0.1, 0.02])
# brax Hopper's health bounds (brax/envs/hopper.py defaults).
HOPPER_MIN_Z, HOPPER_MAX_ABS_ANGLE = 0.7, 0.2

_TRACES = []  # one entry per trace of the rollout, to catch retracing


def _with_delay(env, delay):
    """`env` (make_env's stack) with its DelayedRewardWrapper's Δ replaced by `delay`."""
    outer, layer = copy.copy(env), copy.copy(env.env)
    assert isinstance(layer, envs.DelayedRewardWrapper)
    layer.delay, outer.env = delay, layer
    return outer


def _rollout(env, delays, state, actions_t):
    """lax.scan over [T, N, A] actions, env i with Δ = delays[i]; returns final state and
    per-step records [T, N, ...]."""
    _TRACES.append(env)
    step = jax.vmap(lambda s, a, d: _with_delay(env, d).step(s, a))

    def body(state, action):
        state = step(state, action, delays)
        record = {
            "obs": state.obs,
            "reward": state.reward,
            "done": state.done,
            "truncation": state.info["truncation"],
            "terminal_obs": state.info["terminal/obs"],
            "r": state.info["delay/reward"],
            "acc": state.info["delay/acc"],
            "count": state.info["delay/count"],
            "ep_return": state.info["episode/return"],
            "ep_length": state.info["episode/length"],
            "cached_obs": state.info["reset/obs"],  # [N, P, O]: the reset pool
            "next": state.info["reset/next"],
        }
        return state, record

    return jax.lax.scan(body, state, actions_t)


def _refresh(env, state, key):
    """refresh_reset_pool on the first NUM_ENVS envs; the others get the same pools."""
    first = envs.refresh_reset_pool(env, jax.tree.map(lambda x: x[:NUM_ENVS], state), key)
    pools = {k: first.info[k] for k in ("reset/pipeline_state", "reset/obs", "reset/next")}
    twice = jax.tree.map(lambda x: jnp.concatenate([x, x]), pools)
    return state.replace(info={**state.info, **twice})


def _run():
    """{Δ: records of the NUM_ENVS envs with that Δ} for Δ in (0, DELAY), one compile."""
    env = envs.make_env("hopper", delay=DELAY, episode_length=EPISODE_LENGTH)
    key_reset, key_act, key_refresh = jax.random.split(jax.random.PRNGKey(0), 3)
    actions = ACTION_SCALE[:, None] * jax.random.uniform(
        key_act, (2 * HALF, NUM_ENVS, env.action_size), minval=-1.0, maxval=1.0
    )
    actions = jnp.concatenate([actions, actions], axis=1)
    delays = jnp.repeat(jnp.array([0, DELAY], jnp.int32), NUM_ENVS)
    reset = jax.jit(jax.vmap(env.reset))
    rollout = jax.jit(functools.partial(_rollout, env, delays))
    refresh = jax.jit(functools.partial(_refresh, env))

    state0 = reset(jnp.tile(jax.random.split(key_reset, NUM_ENVS), (2, 1)))
    state1, rec1 = rollout(state0, actions[:HALF])
    state1 = refresh(state1, key_refresh)
    _, rec2 = rollout(state1, actions[HALF:])
    rec = jax.tree.map(lambda a, b: np.concatenate([a, b]), rec1, rec2)
    rec = {k: np.asarray(v) for k, v in rec.items()}
    rec["obs0"] = np.asarray(state0.obs)
    rec["cached0"] = np.asarray(state0.info["reset/obs"])
    rec["cached1"] = np.asarray(state1.info["reset/obs"])
    traces = sum(e is env for e in _TRACES)
    dtypes = {k: v.dtype for k, v in state0.info.items() if hasattr(v, "dtype")}
    out = {}
    for d, part in ((0, slice(None, NUM_ENVS)), (DELAY, slice(NUM_ENVS, None))):
        out[d] = {k: v[part] if k in ("obs0", "cached0", "cached1") else v[:, part]
                  for k, v in rec.items()}  # fmt: skip
        out[d]["traces"], out[d]["dtypes"] = traces, dtypes
    return out


@pytest.fixture(scope="module")
def rollouts():
    return _run()


def _numpy_episodes(terminal_obs):
    """Independent reference of done/truncation/length from Hopper's health rule. [T, N]."""
    n_steps, num_envs = terminal_obs.shape[:2]
    z, angle = terminal_obs[..., 0], terminal_obs[..., 1]
    unhealthy = ~((z > HOPPER_MIN_Z) & (np.abs(angle) < HOPPER_MAX_ABS_ANGLE))
    done = np.zeros((n_steps, num_envs), bool)
    trunc = np.zeros((n_steps, num_envs), bool)
    length = np.zeros((n_steps, num_envs), int)
    for i in range(num_envs):
        n = 0
        for t in range(n_steps):
            n += 1
            length[t, i] = n
            trunc[t, i] = n >= EPISODE_LENGTH and not unhealthy[t, i]
            done[t, i] = unhealthy[t, i] or n >= EPISODE_LENGTH
            if done[t, i]:
                n = 0
    return done, trunc, unhealthy, length


def _numpy_delay(r, done, delay):
    """Reference delayed reward: accumulate, release at count == delay or done. [T, N]."""
    out = np.zeros_like(r)
    for i in range(r.shape[1]):
        acc, count = np.float32(0.0), 0
        for t in range(r.shape[0]):
            acc, count = np.float32(acc + r[t, i]), count + 1
            if count >= delay or done[t, i]:
                out[t, i], acc, count = acc, np.float32(0.0), 0
    return out


def _episodes(done_i):
    """(start, end) index pairs, end inclusive, of the finished episodes of one env."""
    ends = np.flatnonzero(done_i)
    starts = np.concatenate([[0], ends[:-1] + 1])
    return list(zip(starts, ends, strict=True))


@pytest.mark.slow
def test_compiled_once_with_fixed_state_structure(rollouts):
    for d in (0, DELAY):
        assert rollouts[d]["traces"] == 1  # second half reused the compiled scan
        dtypes = rollouts[d]["dtypes"]
        for k in ("truncation", "delay/reward", "delay/acc", "episode/return"):
            assert dtypes[k] == jnp.float32, k
        assert rollouts[d]["reward"].dtype == np.float32
        assert rollouts[d]["done"].dtype == np.float32


@pytest.mark.slow
def test_delay_leaves_dynamics_unchanged(rollouts):
    dense, sparse = rollouts[0], rollouts[DELAY]
    for k in ("obs", "done", "truncation", "terminal_obs", "r", "ep_return", "ep_length"):
        np.testing.assert_array_equal(dense[k], sparse[k], err_msg=k)
    np.testing.assert_array_equal(dense["reward"], dense["r"])


@pytest.mark.slow
def test_done_truncation_and_length_match_numpy(rollouts):
    rec = rollouts[DELAY]
    done, trunc, terminated, length = _numpy_episodes(rec["terminal_obs"])
    np.testing.assert_array_equal(rec["done"], done.astype(np.float32))
    np.testing.assert_array_equal(rec["truncation"], trunc.astype(np.float32))
    np.testing.assert_array_equal(rec["ep_length"], length)
    # Both kinds of episode end occur, and terminations are never flagged as truncations.
    assert trunc.sum() >= 2 and terminated.sum() >= 2
    assert np.all(rec["truncation"][terminated] == 0)
    assert np.all(rec["ep_length"][trunc] == EPISODE_LENGTH)
    assert np.all(rec["ep_length"][terminated] < EPISODE_LENGTH)


@pytest.mark.slow
def test_episode_return_matches_numpy_sum(rollouts):
    rec = rollouts[DELAY]
    n_checked = 0
    for i in range(NUM_ENVS):
        for start, end in _episodes(rec["done"][:, i] > 0):
            expected = rec["r"][start : end + 1, i].sum()
            np.testing.assert_allclose(rec["ep_return"][end, i], expected, rtol=1e-5)
            n_checked += 1
    assert n_checked >= 2 * NUM_ENVS


@pytest.mark.slow
def test_delayed_reward_matches_numpy_loop(rollouts):
    dense, sparse = rollouts[0], rollouts[DELAY]
    expected = _numpy_delay(dense["reward"], dense["done"] > 0, DELAY)
    np.testing.assert_allclose(sparse["reward"], expected, rtol=1e-6, atol=1e-6)
    # Zero except on releases; releases are rare.
    release = (sparse["count"] == 0) & (sparse["acc"] == 0)
    assert np.all(sparse["reward"][~release] == 0)
    assert (sparse["reward"] != 0).mean() < 0.2
    assert np.any((sparse["reward"] != 0) & (sparse["done"] == 0))  # releases at count == Δ
    # Undelayed reward is positive per step here (healthy bonus 1), so every release pays.
    assert np.all(sparse["reward"][sparse["done"] > 0] != 0)


@pytest.mark.slow
def test_delayed_rewards_sum_to_episode_return(rollouts):
    rec = rollouts[DELAY]
    for i in range(NUM_ENVS):
        for start, end in _episodes(rec["done"][:, i] > 0):
            np.testing.assert_allclose(
                rec["reward"][start : end + 1, i].sum(), rec["ep_return"][end, i], rtol=1e-5
            )
    # Nothing is released after the last done of each env except full Δ blocks.
    for i in range(NUM_ENVS):
        last_end = np.flatnonzero(rec["done"][:, i])[-1]
        tail = rec["reward"][last_end + 1 :, i]
        assert np.count_nonzero(tail) <= len(tail) // DELAY


@pytest.mark.slow
def test_terminal_obs_is_true_next_obs(rollouts):
    rec = rollouts[DELAY]
    done = rec["done"] > 0
    np.testing.assert_array_equal(rec["terminal_obs"][~done], rec["obs"][~done])
    assert np.all(np.any(rec["terminal_obs"][done] != rec["obs"][done], axis=-1))
    # On done steps obs is the pool's next reset observation (the slot "reset/next" - 1 after).
    slot = (rec["next"] - 1) % rec["cached_obs"].shape[2]
    picked = np.take_along_axis(rec["cached_obs"], slot[..., None, None], axis=2)[:, :, 0]
    np.testing.assert_array_equal(rec["obs"][done], picked[done])


@pytest.mark.slow
def test_refresh_reset_pool_gives_fresh_start_states(rollouts):
    rec = rollouts[DELAY]
    cached0, cached1 = rollouts[DELAY]["cached0"], rollouts[DELAY]["cached1"]  # [N, P, O]
    pool = cached0.shape[1]
    assert pool == envs.RESET_POOL
    # The first episode and the pool differ; every slot of every env holds its own state.
    assert np.all(np.any(rec["obs0"][:, None] != cached0, axis=-1))
    assert len(np.unique(cached0.reshape(-1, cached0.shape[-1]), axis=0)) == NUM_ENVS * pool
    # The refresh redraws every slot.
    assert np.all(np.any(cached0 != cached1, axis=-1))
    done = rec["done"] > 0
    for i in range(NUM_ENVS):
        first = np.flatnonzero(done[:HALF, i])
        second = HALF + np.flatnonzero(done[HALF:, i])
        assert len(first) >= 1 and len(second) >= 1
        # The k-th episode end of a half restarts from slot k of that half's pool.
        np.testing.assert_array_equal(
            rec["obs"][first, i], cached0[i, np.arange(len(first)) % pool]
        )
        np.testing.assert_array_equal(
            rec["obs"][second, i], cached1[i, np.arange(len(second)) % pool]
        )


def test_unknown_name_lists_valid_names():
    with pytest.raises(ValueError) as err:
        envs.make_env("hoper")
    for name in config_lib.ENV_NAMES:
        assert name in str(err.value)


@pytest.mark.parametrize("kwargs", [{"delay": -1}, {"episode_length": 0}])
def test_invalid_arguments(kwargs):
    with pytest.raises(ValueError, match=next(iter(kwargs))):
        envs.make_env("hopper", **kwargs)


def test_solver_settings_are_applied():
    default = envs.make_env("hopper")
    assert default.unwrapped.sys.opt.iterations == 1
    assert default.unwrapped.sys.opt.ls_iterations == 4
    brax_like = envs.make_env("hopper", solver_iterations=4, ls_iterations=50)
    assert brax_like.unwrapped.sys.opt.iterations == 4
    assert brax_like.unwrapped.sys.opt.ls_iterations == 50


@pytest.mark.parametrize("name", config_lib.ENV_NAMES)
def test_sizes_match_brax(name):
    env = envs.make_env(name)
    ref = brax_envs.get_environment(name, backend="mjx")
    # eval_shape traces the reference reset without running or compiling physics.
    ref_obs = jax.eval_shape(ref.reset, jax.random.PRNGKey(0)).obs
    assert env.observation_size == ref_obs.shape[-1]
    assert env.action_size == ref.action_size


class _NeverDone(brax_envs.Env):
    """A stub env without a termination rule, like brax's halfcheetah: its step returns the
    incoming `done`. pipeline_state and obs count the steps since its reset."""

    def reset(self, rng):
        del rng
        zero = jnp.zeros((), jnp.float32)
        return brax_envs.State(zero, jnp.zeros((1,)), zero, zero, {})

    def step(self, state, action):
        del action
        t = state.pipeline_state + 1.0
        return state.replace(pipeline_state=t, obs=t[None], reward=jnp.ones(()))

    @property
    def observation_size(self):
        return 1

    @property
    def action_size(self):
        return 1

    @property
    def backend(self):
        return "stub"


def test_time_limit_restarts_an_env_without_termination():
    # Episodes of 5 steps, 12 steps: done on steps 5 and 10 only (1-based), lengths cycling,
    # the obs counting again from the cached reset (0) after each done.
    env = envs.AutoResetWrapper(envs.DelayedRewardWrapper(envs.EpisodeWrapper(_NeverDone(), 5), 3))
    state = env.reset(jax.random.PRNGKey(0))
    done, length, obs, reward = [], [], [], []
    for _ in range(12):
        state = env.step(state, jnp.zeros((1,)))
        done.append(float(state.done))
        length.append(int(state.info["episode/length"]))
        obs.append(float(state.obs[0]))
        reward.append(float(state.reward))
    np.testing.assert_array_equal(done, [0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0, 0])
    np.testing.assert_array_equal(length, [1, 2, 3, 4, 5, 1, 2, 3, 4, 5, 1, 2])
    np.testing.assert_array_equal(obs, [1, 2, 3, 4, 0, 1, 2, 3, 4, 0, 1, 2])
    # Δ = 3 within each 5-step episode: releases of 3 at step 3 and of the remaining 2 at done.
    np.testing.assert_array_equal(reward, [0, 0, 3, 0, 2, 0, 0, 3, 0, 2, 0, 0])


def _numpy_toy(q, qd, actions, episode_length):
    """NumPy reference of ToyEnv (amf_jax/envs.py) under the time limit, without resets:
    per-step r, done and truncation [T] until the first done, then stops."""
    rows = []
    for t, a in enumerate(np.clip(actions, -1.0, 1.0)):
        qd = 0.9 * qd + 0.1 * a
        q = q + 0.1 * qd
        r = 1.0 + qd[0] - 0.01 * np.sum(a**2)
        fell = abs(q[1]) > 1.0
        out_of_time = t + 1 >= episode_length
        rows.append((np.concatenate([q, qd]), r, fell or out_of_time, out_of_time and not fell))
        if fell or out_of_time:
            break
    return rows


@pytest.mark.parametrize("push, length", [(2.0, 1000), (0.0, 30)], ids=["falls", "time-limit"])
def test_toy_env_matches_a_numpy_loop_through_the_wrappers(push, length):
    """ToyEnv's dynamics, reward, termination and time limit through the wrapper stack of
    `make_env` (one jitted step, no physics engine) against a NumPy loop."""
    env = envs.make_env("toy", delay=4, episode_length=length)
    assert (env.observation_size, env.action_size) == (4, 2)
    state = jax.jit(env.reset)(jax.random.PRNGKey(3))
    obs0 = np.asarray(state.obs, np.float64)
    assert np.all(np.abs(obs0) <= 0.1) and np.all(obs0 != 0)
    actions = np.tile([0.3, push], (length, 1))  # pushed sideways (falls) or along x (never)
    want = _numpy_toy(obs0[:2], obs0[2:], actions, length)
    step = jax.jit(env.step)
    got, delayed = [], []
    for a in actions[: len(want)]:
        state = step(state, jnp.asarray(a, jnp.float32))
        got.append(
            (state.info["terminal/obs"], state.info["delay/reward"], state.done,
             state.info["truncation"], state.metrics["x_velocity"])
        )  # fmt: skip
        delayed.append(float(state.reward))
    for (obs, r, done, trunc, vx), (w_obs, w_r, w_done, w_trunc) in zip(got, want, strict=True):
        np.testing.assert_allclose(obs, w_obs, rtol=1e-5, atol=1e-6)
        np.testing.assert_allclose(float(r), w_r, rtol=1e-5)
        assert (float(done), float(trunc)) == (float(w_done), float(w_trunc))
        assert float(vx) == pytest.approx(w_obs[2], rel=1e-5)
    assert want[-1][2] and (push == 0.0) == want[-1][3]  # ended, by the rule the case names
    np.testing.assert_allclose(delayed, _numpy_delay(
        np.array([[w[1]] for w in want], np.float32), np.array([[w[2]] for w in want]), 4
    )[:, 0], rtol=1e-5)  # fmt: skip
    assert np.all(np.asarray(state.obs) != np.asarray(state.info["terminal/obs"]))  # reset
