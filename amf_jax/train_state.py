"""The trainer's state and its static spec: `TrainState`, the rollout's `Trajectory`, the
`Spec` every phase takes first (built by `make_spec`), and a fresh state from `init`."""

import functools
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import optax

from amf_jax import config as config_lib
from amf_jax import envs, intrinsic, meta, networks, ppo, replay, running_stats

EPISODE_WINDOW = 100  # the paper reports the mean of the last 100 finished episodes


class Learner(NamedTuple):
    params: Any
    opt_state: Any


class EpisodeStats(NamedTuple):
    """Ring of the last EPISODE_WINDOW undelayed episode returns and lengths, and whether each
    reached the time limit (1.0) or terminated (0.0); count: all seen."""

    returns: jax.Array
    lengths: jax.Array
    time_limit: jax.Array
    count: jax.Array


class TrainState(NamedTuple):
    policy: meta.PolicyState
    value: Learner
    ext_value: Learner  # V_ζ; trained only where the module learns α (else at its init)
    meta_opt_state: Any
    intrinsic: Any
    obs_stats: running_stats.RunningStats
    reward_stats: running_stats.RunningStats
    discounted_return: jax.Array
    replay: replay.ReplayState
    env_state: Any
    episodes: EpisodeStats
    key: jax.Array
    iteration: jax.Array
    env_steps: jax.Array


class Trajectory(NamedTuple):
    """One rollout, time-major [T, E, ...]. obs is normalised as the policy saw it."""

    obs: jax.Array
    raw_obs: jax.Array
    action: jax.Array
    env_action: jax.Array
    log_prob: jax.Array
    reward: jax.Array
    termination: jax.Array
    truncation: jax.Array
    raw_next_obs: jax.Array
    extrinsic: jax.Array
    episode_return: jax.Array
    episode_length: jax.Array
    done: jax.Array
    forward_velocity: jax.Array  # the env's own x_velocity metric (0 where it has none)


def make_env(env_cfg: config_lib.EnvConfig):
    """The single delayed environment an EnvConfig describes (callers vmap it): one object per
    process for each set of its physics values, so that every trainer built on it shares its
    jitted physics reset (`envs.PhysicsReset`, traced once)."""
    return _shared_env(
        env_cfg.name,
        delay=env_cfg.delay,
        episode_length=env_cfg.episode_length,
        solver_iterations=env_cfg.solver_iterations,
        ls_iterations=env_cfg.ls_iterations,
    )


_shared_env = functools.cache(envs.make_env)


class Spec(NamedTuple):
    """The static pieces of one trainer, which every phase function takes first: the config,
    the (single) env, the networks, the optimisers, the intrinsic module and the meta spec."""

    cfg: config_lib.TrainConfig
    env: Any
    policy_net: networks.Network
    value_net: networks.Network
    policy_tx: optax.GradientTransformation
    value_tx: optax.GradientTransformation
    ext_value_tx: optax.GradientTransformation
    meta_tx: optax.GradientTransformation
    module: intrinsic.IntrinsicModule
    meta: meta.MetaSpec


def make_spec(cfg: config_lib.TrainConfig) -> Spec:
    """Build the networks, optimisers, module and meta spec of a validated config."""
    env = make_env(cfg.env)
    obs_size, act_size = env.observation_size, env.action_size
    pcfg = cfg.ppo
    total_updates = cfg.num_iterations * pcfg.epochs * (cfg.batch_size // pcfg.minibatch_size)
    policy_net = networks.make_policy(obs_size, act_size, pcfg.hidden)
    policy_tx = ppo.make_optimizer(pcfg.policy_lr, pcfg.max_grad_norm, total_updates)
    meta_lr = cfg.env.alpha_lr if cfg.method.meta_lr is None else cfg.method.meta_lr
    module = intrinsic.make(cfg, obs_size, act_size)
    meta_spec = meta.MetaSpec(
        policy_apply=policy_net.apply,
        policy_tx=policy_tx,
        fuse=module.fuse,
        beta=cfg.env.beta if cfg.method.name != "ppo" else 0.0,
        ext_coef=cfg.method.ext_coef,
        normalize=module.normalize,
        gamma=pcfg.gamma,
        lam=pcfg.gae_lambda,
        clip=pcfg.clip,
        ent_coef=pcfg.ent_coef,
        inner=cfg.method.meta_inner,
        inner_lr=pcfg.policy_lr,
        normalizer=cfg.method.meta_normalizer,
        center=cfg.method.center,
    )
    return Spec(
        cfg=cfg,
        env=env,
        policy_net=policy_net,
        value_net=networks.make_value(obs_size, pcfg.hidden),
        policy_tx=policy_tx,
        value_tx=ppo.make_optimizer(pcfg.policy_lr, pcfg.max_grad_norm, total_updates),
        ext_value_tx=ppo.make_optimizer(pcfg.ext_value_lr, pcfg.max_grad_norm, total_updates),
        meta_tx=meta.make_meta_optimizer(
            meta_lr, total_updates, cfg.method.meta_eps, cfg.method.meta_clip
        ),
        module=module,
        meta=meta_spec,
    )


def replay_capacity(cfg, module: intrinsic.IntrinsicModule) -> int:
    """The buffer the method reads: `cfg.replay_capacity`, or its newest window where it reads
    only that (at least one rollout, which every iteration pushes)."""
    if module.replay_window is None:
        return cfg.replay_capacity
    return min(cfg.replay_capacity, max(module.replay_window, cfg.batch_size))


def init(spec: Spec, key: jax.Array) -> TrainState:
    """A fresh TrainState: networks, optimisers, module, empty buffer, reset envs."""
    cfg = spec.cfg
    obs_size, act_size = spec.env.observation_size, spec.env.action_size
    k_env, k_pi, k_v, k_ext, k_intr, key = jax.random.split(key, 6)
    policy_params = spec.policy_net.init(k_pi)
    value_params = spec.value_net.init(k_v)
    ext_params = spec.value_net.init(k_ext)
    intr_state = spec.module.init(k_intr)
    env_state = jax.vmap(spec.env.reset)(jax.random.split(k_env, cfg.num_envs))
    return TrainState(
        policy=meta.PolicyState(policy_params, spec.policy_tx.init(policy_params)),
        value=Learner(value_params, spec.value_tx.init(value_params)),
        ext_value=Learner(ext_params, spec.ext_value_tx.init(ext_params)),
        meta_opt_state=spec.meta_tx.init(spec.module.meta_params(intr_state)),
        intrinsic=intr_state,
        obs_stats=running_stats.init(obs_size),
        reward_stats=running_stats.init(1),
        discounted_return=jnp.zeros((cfg.num_envs,)),
        replay=replay.init(replay_capacity(cfg, spec.module), obs_size, act_size),
        env_state=env_state,
        episodes=EpisodeStats(*(jnp.zeros(EPISODE_WINDOW),) * 3, jnp.zeros((), jnp.int32)),
        key=key,
        iteration=jnp.zeros((), jnp.int32),
        env_steps=jnp.zeros((), jnp.int32),
    )
