"""The baselines of docs/design.md §2 as `method=` choices: each bonus against a hand computation on
tiny inputs (no physics), Table 1 as configured, one jitted model + learning phase of every
method on one shared real Hopper rollout (slow: one compile per method), and the module's whole
iteration on the toy env."""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from amf_jax import intrinsic, meta, replay, running_stats
from amf_jax import train as train_mod
from amf_jax import trainer as trainer_lib
from amf_jax.intrinsic import common, disagreement, hashing, icm, module

pytestmark = pytest.mark.compile_bound  # conftest.fast_compile: XLA's optimisations off

METHODS = [
    "ppo",
    "surprise",
    "amf",
    "amf_nn",
    "amf_mse",
    "curiosity",
    "hashing",
    "infogain",
    "disagreement",
    "module",
]
TINY = [
    "preset=smoke",
    "num_envs=2",
    "unroll_length=16",
    "warmup_batches=1",
    "total_steps=32",
    "replay_capacity=256",
    "env.episode_length=50",
    "ppo.epochs=1",
    "ppo.minibatch_size=16",
    "method.model.batch_size=32",
    "method.model.minibatch_size=16",
    "method.model.epochs=1",
    "method.hash_buckets=4096",
]


def test_this_file_compiles_unoptimised():
    # conftest's `compile_bound` fixture is in force here (and is restored after the file).
    assert jax.config.read("jax_disable_most_optimizations")


def _cfg(method, *extra, env="hopper"):
    return train_mod.load_config([*TINY, f"env={env}", f"method={method}", *extra])


def _traj(raw_obs, action, raw_next_obs):
    """A stub Trajectory [T, E, ...] with the fields the intrinsic modules read."""
    t, e = raw_obs.shape[:2]
    z = jnp.zeros((t, e))
    return trainer_lib.Trajectory(
        obs=raw_obs, raw_obs=raw_obs, action=action, env_action=action, log_prob=z, reward=z,
        termination=z, truncation=z, raw_next_obs=raw_next_obs, extrinsic=z,
        episode_return=z, episode_length=z, done=z, forward_velocity=z,
    )  # fmt: skip


def _unit_stats(size):
    """Running stats with mean 0 and std 1, so normalisation is the identity (within ±10)."""
    return running_stats.RunningStats(jnp.ones(()), jnp.zeros((size,)), jnp.ones((size,)))


# ---------------------------------------------------------------- configuration (Table 1)


TABLE1 = {  # method -> env -> beta, as printed in Table 1 (Single Surprise row for amf etc.)
    "curiosity": dict(ant=0.01, hopper=0.01, halfcheetah=1e-4, humanoid=0.1,
                      inverted_pendulum=0.003, walker2d=0.03),
    "hashing": dict(ant=1e-4, hopper=0.01, halfcheetah=1e-5, humanoid=0.1,
                    inverted_pendulum=1e-4, walker2d=0.003),
    "infogain": dict(ant=0.01, hopper=0.1, halfcheetah=1e-4, humanoid=0.01,
                     inverted_pendulum=1e-4, walker2d=0.03),
    "surprise": dict(ant=1e-5, hopper=0.02, halfcheetah=3e-4, humanoid=0.1,
                     inverted_pendulum=1e-4, walker2d=0.02),
    "disagreement": dict(ant=3e-5, hopper=0.003, halfcheetah=0.003, humanoid=3e-4,
                         inverted_pendulum=0.001, walker2d=0.1),
}  # fmt: skip
TABLE1["amf"] = TABLE1["amf_nn"] = TABLE1["amf_mse"] = TABLE1["surprise"]
H = dict(ant=4, hopper=4, halfcheetah=4, humanoid=2, inverted_pendulum=4, walker2d=2)
MODULE = dict(  # env -> (ext_coef, beta): App. D's better variant, InvertedPendulum tuned
    ant=(0.01, 1.0), hopper=(0.0, 1.0), halfcheetah=(0.01, 1.0), humanoid=(0.01, 1.0),
    inverted_pendulum=(1.0, 0.003), walker2d=(0.0, 1.0),
)  # fmt: skip


def test_table1_beta_h_and_module_coefficients_per_env():
    for env in H:
        for method, row in TABLE1.items():
            cfg = train_mod.load_config([f"env={env}", f"method={method}"])
            assert cfg.env.beta == pytest.approx(row[env]), (method, env)
        assert train_mod.load_config([f"env={env}", "method=infogain"]).method.h == H[env]
        cfg = train_mod.load_config([f"env={env}", "method=module"])
        assert (cfg.method.ext_coef, cfg.env.beta) == pytest.approx(MODULE[env])
        assert cfg.method.meta_lr == pytest.approx(1e-4)
    cfg = train_mod.load_config(["method=curiosity", "env.beta=0.5", "method.h=3"])
    assert cfg.env.beta == 0.5 and cfg.method.h == 3
    cfg = train_mod.load_config(["method=module", "method.ext_coef=0.01"])  # "Module 0.01"
    assert cfg.method.ext_coef == 0.01
    assert train_mod.load_config(["method=disagreement"]).method.num_models == 5
    assert train_mod.load_config(["method=amf_mse"]).method.num_models == 10
    assert set(intrinsic.REGISTRY) == set(METHODS)


# ---------------------------------------------------------------- bonuses on tiny inputs


@pytest.mark.parametrize("name", ["min", "mean", "max"])
def test_static_fusions_are_min_mean_max_of_rj(name):
    cfg = _cfg("amf", f"method.fusion={name}")
    mod = intrinsic.make(cfg, 3, 1)
    r = jnp.array([[[0.5, -2.0]], [[1.5, 3.0]], [[-1.0, 0.25]]])  # [K=3, T=1, E=2]
    want = {"min": [[-1.0, -2.0]], "mean": [[1.0 / 3, 1.25 / 3]], "max": [[1.5, 3.0]]}[name]
    np.testing.assert_allclose(mod.fuse(jnp.asarray(7.0), r), want, rtol=1e-6)
    assert not mod.learns_meta


def test_fixed_fusion_holds_alpha_init():
    mod = intrinsic.make(_cfg("amf", "method.fusion=fixed", "method.alpha_init=3.0"), 3, 1)
    state = mod.init(jax.random.PRNGKey(0))
    assert float(mod.meta_params(state)) == 3.0 and not mod.learns_meta
    r = jnp.array([[[1.0]], [[2.0]]])
    # α = 3: c = −1, f = log mean exp(r) = log((e + e²)/2).
    np.testing.assert_allclose(
        mod.fuse(mod.meta_params(state), r), [[np.log((np.e + np.e**2) / 2)]]
    )


def test_amf_mse_fuses_squared_errors_by_the_alpha_mean():
    mod = intrinsic.make(_cfg("amf_mse"), 3, 1)
    e = jnp.array([[[1.0]], [[4.0]]])
    np.testing.assert_allclose(mod.fuse(jnp.asarray(-1.0), e), [[2.5]], rtol=1e-6)  # arithmetic
    np.testing.assert_allclose(mod.fuse(jnp.asarray(1.0), e), [[2.0]], rtol=1e-5)  # geometric
    np.testing.assert_allclose(mod.fuse(jnp.asarray(3.0), e), [[1.6]], rtol=1e-5)  # harmonic


def test_simhash_count_of_repeated_states_grows_and_bonus_falls_as_inverse_sqrt():
    cfg = _cfg(
        "hashing", "replay_capacity=64", "num_envs=1", "unroll_length=4", "ppo.minibatch_size=4"
    )
    mod = intrinsic.make(cfg, 3, 1)
    state = mod.init(jax.random.PRNGKey(0))
    stats = _unit_stats(3)
    s = jnp.array([0.3, -1.2, 0.7])
    other = jnp.array([-2.0, 0.5, 1.5])
    buf = replay.init(64, 3, 1)
    query = _traj(s[None, None], jnp.zeros((1, 1, 1)), s[None, None])  # T = E = 1, s' = s
    bonuses = []
    for _ in range(3):  # each "rollout": s three times and another state once
        rollout = jnp.stack([s, s, other, s])
        buf = replay.push(buf, replay.Transitions(rollout, jnp.zeros((4, 1)), rollout))
        state, _ = mod.update(state, buf, stats, jax.random.PRNGKey(1))
        bonuses.append(float(mod.fuse(None, mod.reward_input(state, query, stats))[0, 0]))
    counts = [3 * (i + 1) + 1 for i in range(3)]  # stored counts + the query itself
    np.testing.assert_allclose(bonuses, [1 / np.sqrt(n) for n in counts], rtol=1e-6)
    assert int(hashing.counts_with_batch(state, jnp.stack([other, other]))[0]) == 3 + 2
    # Within one batch repeated states count each other.
    batch = _traj(
        jnp.stack([s, s, s, other])[:, None], jnp.zeros((4, 1, 1)), jnp.stack([s] * 4)[:, None]
    )
    fresh = mod.init(jax.random.PRNGKey(0))
    np.testing.assert_allclose(mod.reward_input(fresh, batch, stats)[0, :, 0], [0.5] * 4)


def test_simhash_counts_the_whole_warmup_at_the_first_model_phase():
    cfg = _cfg(
        "hashing", "replay_capacity=64", "num_envs=1", "unroll_length=4", "ppo.minibatch_size=4"
    )
    mod = intrinsic.make(cfg, 3, 1)
    state = mod.init(jax.random.PRNGKey(0))
    s = jnp.array([0.3, -1.2, 0.7])
    buf = replay.init(64, 3, 1)
    for _ in range(5):  # 5 warm-up rollouts of 4, more than one window
        buf = replay.push(
            buf, replay.Transitions(jnp.stack([s] * 4), jnp.zeros((4, 1)), jnp.stack([s] * 4))
        )
    state, m = mod.update(state, buf, _unit_stats(3), jax.random.PRNGKey(1))
    assert float(m["hash/counted"]) == 20
    assert int(hashing.counts_with_batch(state, s[None])[0]) == 21


def test_simhash_counts_each_new_transition_once_per_seed_under_vmap():
    """Two seeds vmapped, each with its own ring buffer (wrapped, capacity 30, not a multiple
    of the rollout 4) and its own number of new transitions (23 and 3): the counts equal a
    NumPy count of exactly those slots' SimHash buckets, and the compiled update keeps no
    buffer-sized temporary (it once hashed the whole buffer at every phase: under vmap the
    per-seed cond between a window and the whole buffer ran both)."""
    cfg = _cfg(
        "hashing", "replay_capacity=30", "num_envs=1", "unroll_length=4", "ppo.minibatch_size=4"
    )
    mod = intrinsic.make(cfg, 3, 1)
    keys = jax.random.split(jax.random.PRNGKey(3), 2)
    states = jax.vmap(mod.init)(keys)
    inserts, news = np.array([7, 12]), np.array([23, 3])
    next_obs = np.asarray(jax.random.normal(jax.random.PRNGKey(4), (2, 30, 3)))
    bufs = replay.ReplayState(
        obs=jnp.zeros((2, 30, 3)), action=jnp.zeros((2, 30, 1)), next_obs=jnp.asarray(next_obs),
        insert=jnp.asarray(inserts), size=jnp.full((2,), 30),
    )  # fmt: skip
    states = states._replace(last_insert=jnp.asarray((inserts - news) % 30, jnp.int32))
    stats = running_stats.RunningStats(jnp.ones(()), jnp.full((3,), 0.2), jnp.full((3,), 1.7))
    update = jax.vmap(mod.update, in_axes=(0, 0, None, None))
    got, m = update(states, bufs, stats, jax.random.PRNGKey(0))
    np.testing.assert_array_equal(m["hash/counted"], news)
    np.testing.assert_array_equal(got.last_insert, inserts)
    for seed in range(2):
        st = jax.tree.map(lambda a, i=seed: np.asarray(a[i]), states)
        slots = (inserts[seed] - 1 - np.arange(news[seed])) % 30
        x = np.clip((next_obs[seed, slots] - 0.2) / np.sqrt(1.7), -10, 10)
        bits = (x @ st.projection.T > 0).astype(np.int64)
        bucket = (bits @ st.multipliers.T.astype(np.int64)) % st.counts.shape[1]
        want = np.zeros(st.counts.shape, np.int64)
        for r in range(want.shape[0]):
            np.add.at(want[r], bucket[:, r], 1)
        np.testing.assert_array_equal(got.counts[seed], want)
    # Memory: with a buffer of 20,000 × 64 floats per seed, no temporary near its size.
    big = intrinsic.make(_cfg("hashing", "replay_capacity=20000"), 64, 1)
    buf = jax.eval_shape(lambda: jax.vmap(lambda _: replay.init(20000, 64, 1))(jnp.arange(2)))
    st = jax.eval_shape(jax.vmap(big.init), keys)
    compiled = (
        jax.jit(jax.vmap(big.update, in_axes=(0, 0, None, None)))
        .lower(st, buf, _unit_stats(64), jax.random.PRNGKey(0))
        .compile()
    )
    buffer_bytes = 2 * 20000 * 64 * 4
    temp = compiled.memory_analysis().temp_size_in_bytes
    assert temp < buffer_bytes / 4, (temp, buffer_bytes)


def test_disagreement_is_zero_for_identical_models_and_the_variance_otherwise():
    mod = intrinsic.make(_cfg("disagreement"), 3, 2)
    state = mod.init(jax.random.PRNGKey(0))
    same = jax.tree.map(lambda a: jnp.broadcast_to(a[:1], a.shape), state.models)
    key_o, key_a = jax.random.split(jax.random.PRNGKey(1))
    obs = jax.random.normal(key_o, (4, 2, 3))
    traj = _traj(obs, jax.random.uniform(key_a, (4, 2, 2), minval=-1), obs)
    r = mod.fuse(None, mod.reward_input(state._replace(models=same), traj, _unit_stats(3)))
    np.testing.assert_allclose(r, np.zeros((4, 2)), atol=1e-12)  # up to float rounding of var
    pred = np.stack([
        np.asarray(common.mlp_apply(jax.tree.map(lambda a, j=j: a[j], state.models),
                                    jnp.concatenate([obs, traj.env_action], -1)))
        for j in range(5)
    ])  # fmt: skip
    want = np.mean(np.mean((pred - pred.mean(0)) ** 2, axis=0), axis=-1)
    got = mod.fuse(None, mod.reward_input(state, traj, _unit_stats(3)))
    np.testing.assert_allclose(got, want, rtol=1e-4)
    assert disagreement.variance(jnp.array([[1.0, 3.0], [3.0, 7.0]])) == pytest.approx(2.5)


def _exact_forward_params(key, obs_size, action_size, features, offset=0.0):
    """ICM params whose forward model is exact: φ(s) = b (constant), f(φ, a) = b + offset."""
    params = icm.init_params(key, obs_size, action_size, (8,), features)
    b = jnp.linspace(-0.5, 0.5, features)
    enc = list(params["encoder"])
    enc[-1] = {"w": jnp.zeros_like(enc[-1]["w"]), "b": b}
    fwd = list(params["forward"])
    fwd[-1] = {"w": jnp.zeros_like(fwd[-1]["w"]), "b": b + offset}
    return {**params, "encoder": tuple(enc), "forward": tuple(fwd)}


def test_icm_forward_error_is_zero_when_the_forward_model_is_exact():
    key_p, key_s, key_a, key_n = jax.random.split(jax.random.PRNGKey(0), 4)
    s, s_next = jax.random.normal(key_s, (5, 3)), jax.random.normal(key_n, (5, 3))
    a = jax.random.uniform(key_a, (5, 2), minval=-1)
    exact = _exact_forward_params(key_p, 3, 2, 4)
    np.testing.assert_array_equal(icm.errors(exact, s, a, s_next)["forward"], np.zeros(5))
    off = _exact_forward_params(key_p, 3, 2, 4, offset=jnp.array([0.1, -0.2, 0.0, 0.3]))
    np.testing.assert_allclose(icm.errors(off, s, a, s_next)["forward"], [0.07] * 5, rtol=1e-5)
    # And by hand on random parameters: e_f = ½‖f([φ(s); a]) − φ(s')‖².
    p = icm.init_params(key_p, 3, 2, (8,), 4)
    phi = lambda x: np.tanh(x @ p["encoder"][0]["w"]) @ p["encoder"][1]["w"]  # noqa: E731
    x = np.concatenate([phi(s), a], -1)
    pred = np.tanh(x @ p["forward"][0]["w"]) @ p["forward"][1]["w"]
    want = 0.5 * np.sum((pred - phi(s_next)) ** 2, -1)
    np.testing.assert_allclose(icm.errors(p, s, a, s_next)["forward"], want, rtol=1e-4)


def test_curiosity_and_infogain_rewards_from_the_icm_errors():
    obs = jax.random.normal(jax.random.PRNGKey(3), (4, 2, 3))
    nxt = obs + 0.1
    act = jnp.full((4, 2, 3), 0.2)
    rewards = {}
    for method in ("curiosity", "infogain"):
        mod = intrinsic.make(_cfg(method), 3, 3)
        state = mod.init(jax.random.PRNGKey(0))
        rewards[method] = mod.fuse(
            None, mod.reward_input(state, _traj(obs, act, nxt), _unit_stats(3))
        )
        e = icm.errors(state.params, obs, act, nxt)
    h = 4.0  # Table 1, Hopper
    np.testing.assert_allclose(rewards["curiosity"], e["forward"], rtol=1e-6)
    want = e["forward"] + h * (e["marginal"] - e["forward"])
    np.testing.assert_allclose(rewards["infogain"], want, rtol=1e-5, atol=1e-6)


def test_module_reward_is_bounded_and_unnormalised():
    cfg = _cfg("module")
    mod = intrinsic.make(cfg, 3, 2)
    state = mod.init(jax.random.PRNGKey(0))
    big = jax.tree.map(lambda a: 50.0 * a, state.eta)
    obs = jax.random.normal(jax.random.PRNGKey(1), (4, 2, 3))
    inputs = module.ModuleInput(obs, jnp.ones((4, 2, 2)))
    r = mod.fuse(big, inputs)
    assert r.shape == (4, 2) and float(jnp.max(jnp.abs(r))) <= 1.0
    assert not mod.normalize and mod.learns_meta
    # The same meta-objective differentiates η (a pytree) as it does α.
    spec = trainer_lib.make_trainer(cfg).meta_spec
    assert spec.normalize is False and spec.ext_coef == 0.0 and spec.beta == 1.0


# ---------------------------------------------------------------- one iteration per method


@pytest.fixture(scope="module")
def shared_rollout():
    """Two real rollouts of the tiny Hopper (one physics compile), shared by every method, in
    the whole `replay_capacity` buffer (AMF's: PPO's would keep one rollout only), and the
    envs' state after them."""
    trainer = trainer_lib.make_trainer(_cfg("amf"))
    state = jax.jit(trainer.init)(jax.random.PRNGKey(0))
    rollout = jax.jit(trainer.phases.rollout)
    state, traj = rollout(state, jax.random.PRNGKey(1))
    stats = running_stats.update(state.obs_stats, traj.raw_obs.reshape(-1, traj.raw_obs.shape[-1]))
    state, traj = rollout(state._replace(obs_stats=stats), jax.random.PRNGKey(2))
    return state.replay, stats, traj, state.env_state


class _ResetTo:
    """The env as `trainer_lib.init` sees it, whose reset returns a given state: init then
    compiles no physics (the model and learning phases read no env state)."""

    def __init__(self, env, state):
        self.observation_size, self.action_size = env.observation_size, env.action_size
        self.state = state

    def reset(self, key):
        del key
        return self.state


def _model_and_learn(shared, method, *extra):
    """One jitted model phase + learning phase (intrinsic reward, PPO, meta-step) of `method`
    on the shared rollout; returns states before/after, the r_int of the batch and metrics."""
    buf, stats, traj, env_state = shared
    cfg = _cfg(method, *extra)
    spec = trainer_lib.make_spec(cfg)
    mod = intrinsic.make(cfg, traj.raw_obs.shape[-1], traj.env_action.shape[-1])

    def step(state, key):
        key_model, key_learn = jax.random.split(key)
        state, model_metrics = trainer_lib.model_phase(spec, state, key_model)
        inputs = mod.reward_input(state.intrinsic, traj, state.obs_stats)
        f = spec.meta.fuse(mod.meta_params(state.intrinsic), inputs)
        r_int = meta.normalize_intrinsic(f) if spec.meta.normalize else f
        after, learn_metrics = trainer_lib.learn_phase(spec, state, traj, key_learn)
        return state, after, r_int, inputs, {**model_metrics, **learn_metrics}

    first = jax.tree.map(lambda x: x[0], env_state)
    init = functools.partial(trainer_lib.init, spec._replace(env=_ResetTo(spec.env, first)))
    state = jax.jit(init)(jax.random.PRNGKey(0))
    state = state._replace(
        replay=buf, obs_stats=stats, env_state=env_state, iteration=jnp.ones((), jnp.int32)
    )
    before = state
    modelled, after, r_int, inputs, metrics = jax.jit(step)(state, jax.random.PRNGKey(5))
    return mod, before, modelled, after, r_int, inputs, jax.device_get(metrics)


@pytest.fixture(scope="module")
def model_and_learn(shared_rollout):
    """`_model_and_learn` on the shared rollout, once per (method, *overrides)."""
    return functools.cache(functools.partial(_model_and_learn, shared_rollout))


@pytest.mark.slow
@pytest.mark.parametrize("method", METHODS)
def test_one_iteration_of_each_method(method, shared_rollout, model_and_learn):
    mod, before, modelled, after, r_int, _, metrics = model_and_learn(method)
    t, e = shared_rollout[2].reward.shape
    assert r_int.shape == (t, e) and np.all(np.isfinite(r_int))
    for k, v in metrics.items():
        assert np.all(np.isfinite(v)), k
    if method == "ppo":
        assert float(jnp.max(jnp.abs(r_int))) == 0.0
    else:
        assert float(jnp.std(r_int)) > 0.0  # a bonus that varies over the batch
    p0, p1 = mod.meta_params(modelled.intrinsic), mod.meta_params(after.intrinsic)
    moved = any(
        not np.array_equal(a, b)
        for a, b in zip(jax.tree.leaves(p0), jax.tree.leaves(p1), strict=True)
    )
    assert moved == mod.learns_meta, (method, mod.learns_meta)
    assert mod.learns_meta == (method in ("amf", "amf_nn", "amf_mse", "module"))
    if mod.learns_meta:
        assert metrics["meta/skipped"] == 0.0
    policy_moved = jax.tree.map(lambda a, b: not np.array_equal(a, b), before.policy.params,
                                after.policy.params)  # fmt: skip
    assert all(jax.tree.leaves(policy_moved))
    # The model phase moved the method's learned state (counts for hashing), if it has one.
    if method not in ("ppo", "module"):
        changed = jax.tree.map(lambda a, b: not np.array_equal(a, b), before.intrinsic,
                               modelled.intrinsic)  # fmt: skip
        assert any(jax.tree.leaves(changed)), method
    # V_ζ feeds only the meta-objective: trained with a meta-step, untouched without (and then
    # no "ext/value_loss").
    ext_moved = jax.tree.leaves(
        jax.tree.map(lambda a, b: not np.array_equal(a, b), before.ext_value, after.ext_value)
    )
    assert (all(ext_moved), any(ext_moved)) == (mod.learns_meta,) * 2, method
    assert ("ext/value_loss" in metrics) == mod.learns_meta


@pytest.mark.slow
def test_surprise_equals_amf_with_one_model(model_and_learn):
    _, _, m_s, a_s, r_s, in_s, _ = model_and_learn("surprise")
    _, _, m_a, a_a, r_a, in_a, _ = model_and_learn("amf", "method.num_models=1")
    assert in_s.shape[0] == 1
    np.testing.assert_allclose(in_s, in_a, rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(r_s, r_a, rtol=1e-5, atol=1e-6)
    same = jax.tree.map(np.allclose, m_s.intrinsic.models, m_a.intrinsic.models)
    assert all(jax.tree.leaves(same))
    # With K = 1 the α-fusion is the identity, so AMF's α gets a zero meta-gradient.
    assert float(a_a.intrinsic.alpha) == pytest.approx(0.0, abs=1e-6)
    same = jax.tree.map(np.allclose, a_s.policy.params, a_a.policy.params)
    assert all(jax.tree.leaves(same))


@pytest.mark.slow
def test_module_full_iteration():
    """The pytree meta-parameter η through the whole jitted iteration (warm-up + training),
    and the same three iterations with the whole `replay_capacity` buffer instead of the one
    rollout the module keeps (it reads none): every other leaf of the state ends equal. On the
    toy env: the module's phases on real Hopper physics are in test_one_iteration_of_each_method.
    """
    cfg = _cfg("module", env="toy")
    trainer = trainer_lib.make_trainer(cfg)
    step = jax.jit(trainer.iteration)
    s0 = jax.jit(trainer.init)(jax.random.PRNGKey(0))
    s1, m1 = step(s0)
    s2, m2 = step(s1)
    s3, _ = step(s2)
    spec = trainer_lib.make_spec(cfg)
    whole = spec._replace(module=spec.module._replace(replay_window=None))
    w_step = jax.jit(functools.partial(trainer_lib.iteration, whole))
    w = jax.jit(functools.partial(trainer_lib.init, whole))(jax.random.PRNGKey(0))
    for _ in range(3):
        w, _ = w_step(w)
    assert (s3.replay.obs.shape[0], w.replay.obs.shape[0]) == (cfg.batch_size, 256)
    same = jax.tree.map(np.array_equal, s3._replace(replay=None), w._replace(replay=None))
    assert all(jax.tree.leaves(same))
    assert m1["warmup"] == 1.0 and m2["warmup"] == 0.0
    eq = jax.tree.map(jnp.array_equal, s0.intrinsic.eta, s1.intrinsic.eta)
    assert all(jax.tree.leaves(eq))  # warm-up leaves η alone
    moved = jax.tree.map(lambda a, b: not jnp.array_equal(a, b), s1.intrinsic.eta, s2.intrinsic.eta)
    assert all(jax.tree.leaves(moved))
    assert np.isfinite(float(m2["module/eta_norm"])) and float(m2["meta/skipped"]) == 0.0
    assert abs(float(m2["intrinsic/reward_mean"])) <= 1.0


def test_methods_that_read_their_newest_transitions_keep_only_those():
    """`trainer.replay_capacity` per method, and the FIFO window that curiosity, infogain and
    disagreement read (`common.newest`) equal in the short buffer and in the whole one, after
    the short one has wrapped twice (no physics: random transitions)."""
    window = {"ppo": 32, "module": 32, "curiosity": 48, "infogain": 48, "disagreement": 48}
    for method in METHODS:
        c = _cfg(method, "method.model.batch_size=48")  # a window of 1.5 rollouts of 32
        got = trainer_lib.replay_capacity(c, intrinsic.make(c, 3, 2))
        assert got == window.get(method, 256), method
    n = c.batch_size  # one rollout (the loop's last config; every method's is the same size)
    short, whole = replay.init(48, 3, 2), replay.init(256, 3, 2)
    keys = jax.random.split(jax.random.PRNGKey(0), 5)
    for i, k in enumerate(keys):
        ko, ka, kn = jax.random.split(k, 3)
        batch = replay.Transitions(
            jax.random.normal(ko, (n, 3)),
            jax.random.normal(ka, (n, 2)),
            jax.random.normal(kn, (n, 3)),
        )
        short, whole = replay.push(short, batch), replay.push(whole, batch)
        a, b = common.newest(short, 48), common.newest(whole, 48)
        if i >= 1:  # from the second push on, both hold the newest 48
            for x, y in zip(a, b, strict=True):
                np.testing.assert_array_equal(x, y)
    assert int(short.size) == 48 and int(whole.size) == 5 * 32
    np.testing.assert_array_equal(common.newest(short, 32).obs, batch.obs)
