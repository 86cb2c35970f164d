"""A small float64 meta problem (policy, batch, minibatch, spec) for the meta-gradient tests
of test_meta.py and test_center.py, and the meta-objective and its α-gradient as compiled
programs (op by op, J's few hundred operations would each compile on their first call)."""

import functools

import jax
import jax.numpy as jnp
import numpy as np

from amf_jax import fusion, meta, networks, ppo

# J(α, policy, batch, idx, spec) and ∇_α J, one compiled program per spec.
objective = jax.jit(meta.meta_objective, static_argnums=4)
grad = jax.jit(jax.grad(meta.meta_objective), static_argnums=4)


@functools.cache  # one spec per problem, so `objective` and `grad` compile once for it
def make(seed: int = 0, dead_input: bool = False, inputs=(2.0, 0.0), **spec_kw):
    """A small meta problem: intrinsic inputs ~ N(inputs[1], inputs[0]²) [K, T, E], the
    MetaSpec's other fields from `spec_kw`. With `dead_input`, observation 0 is always 0 (as
    a constant observation is once normalised), so the first layer's weights from it have
    had exactly zero gradients and Adam's second moments there are exactly 0. Built under x64
    (its callers' fixture)."""
    t, e, o, a, k = 16, 4, 3, 2, 2
    rng = np.random.default_rng(seed)
    net = networks.make_policy(o, a, (8, 8))
    params = jax.tree.map(lambda p: jnp.asarray(p, jnp.float64), net.init(jax.random.PRNGKey(seed)))
    tx = ppo.make_optimizer(3e-3, 0.5, 1000)
    opt_state = jax.jit(tx.init)(params)
    update = jax.jit(lambda g, s: tx.update(g, s, params)[1])
    for _ in range(3):  # give Adam non-trivial moments, as mid-training
        g = jax.tree.map(lambda p: jnp.asarray(rng.normal(size=p.shape) * 0.1), params)
        if dead_input:  # the first layer's kernel [o, hidden]: no gradient from input 0
            g = jax.tree.map(lambda x: x.at[0].set(0.0) if x.shape[:1] == (o,) else x, g)
        opt_state = update(g, opt_state)
    obs = jnp.asarray(rng.normal(size=(t, e, o)))
    if dead_input:
        obs = obs.at[..., 0].set(0.0)
    mean, log_std = jax.jit(net.apply)(params, obs)
    action = mean + jnp.exp(log_std) * jnp.asarray(rng.normal(size=(t, e, a)))
    batch = meta.MetaBatch(
        obs=obs,
        action=action,
        log_prob=networks.gaussian_log_prob(mean, log_std, action),
        reward=jnp.asarray((rng.random((t, e)) < 0.1) * rng.normal(size=(t, e)) * 5.0),
        termination=jnp.asarray((rng.random((t, e)) < 0.05).astype(np.float64)),
        truncation=jnp.zeros((t, e)).at[t // 2, 0].set(1.0),
        value=jnp.asarray(rng.normal(size=(t, e))),
        next_value=jnp.asarray(rng.normal(size=(t, e))),
        ext_advantage=jnp.asarray(rng.normal(size=(t, e))),
        intrinsic_input=jnp.asarray(rng.normal(size=(k, t, e)) * inputs[0] + inputs[1]),
    )
    spec = meta.MetaSpec(
        policy_apply=net.apply,
        policy_tx=tx,
        fuse=lambda alpha, r: fusion.alpha_fuse(r, alpha, axis=0),
        beta=0.5,
        **spec_kw,
    )
    idx = jnp.asarray(rng.permutation(t * e)[:16])
    policy = meta.PolicyState(params, opt_state)
    return policy, batch, idx, spec
