"""The AMF trainer (Algorithm 1, docs/design.md §1): `make_trainer` wires a config into pure
`init`, `iteration` and `train`. The state and the static spec are :mod:`amf_jax.train_state`;
the phases are :mod:`amf_jax.phases`.

One iteration = model phase (trust-region ensemble update + EM from the replay buffer, keeping
the 1-step snapshot) -> rollout phase (num_envs × unroll_length steps of the vmapped delayed
env, pushed into the buffer) -> intrinsic phase (r^j of eq. 15) -> PPO phase with the α
meta-step in the same minibatch loop, and the extrinsic critic V_ζ.

The replay warm-up (`warmup_batches` rollouts of the initial policy, App. D's B = 40) runs as the
first iterations of the same program, with the model and learning phases switched off by
`lax.cond`, so the physics is compiled once; those steps don't count in `env_steps`. Under
`jax.vmap` over seeds a batched predicate turns the cond into a select of both branches, so
`train`'s warm-up iterations then cost full iterations; `iteration(state, warm)` takes the
predicate from outside the vmap instead, as the CLI's `num_seeds` loop does.
"""

import dataclasses
import functools
from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from amf_jax import arrays, meta, phases, running_stats, train_state
from amf_jax import config as config_lib

# Reached through this module by tests and benchmarks.
Trajectory = train_state.Trajectory
init = train_state.init
make_env = train_state.make_env
make_spec = train_state.make_spec
replay_capacity = train_state.replay_capacity
model_phase = phases.model_phase
learn_phase = phases.learn_phase


class Phases(NamedTuple):
    """The phases of one iteration, for benchmarks and tests.

    model(state, key) -> (state, metrics); rollout(state, key) -> (state, Trajectory);
    learn(state, traj, key) -> (state, metrics): intrinsic reward, PPO with the meta-step.
    """

    model: Callable
    rollout: Callable
    learn: Callable


class Trainer(NamedTuple):
    """Pure functions of a trainer. `collect` runs the model and rollout phases and returns the
    iteration's `meta.MetaBatch`, for calling `meta.meta_objective` by hand (README)."""

    init: Callable[[jax.Array], train_state.TrainState]
    iteration: Callable[[train_state.TrainState], tuple[train_state.TrainState, dict]]
    train: Callable[[jax.Array], tuple[train_state.TrainState, dict]]
    collect: Callable[[train_state.TrainState], tuple[train_state.TrainState, meta.MetaBatch]]
    meta_spec: meta.MetaSpec
    config: config_lib.TrainConfig
    total_iterations: int
    phases: Phases


def _episode_metrics(stats: train_state.EpisodeStats) -> dict:
    filled = jnp.arange(train_state.EPISODE_WINDOW) < stats.count
    n = jnp.sum(filled)
    mean = lambda x: jnp.where(n > 0, jnp.sum(jnp.where(filled, x, 0.0)) / n, jnp.nan)  # noqa: E731
    return {
        "episode_return": mean(stats.returns),
        "episode_length": mean(stats.lengths),
        "episode_time_limit": mean(stats.time_limit),
        "episodes": stats.count.astype(jnp.float32),
    }


def _behaviour_metrics(traj: train_state.Trajectory) -> dict:
    """What the policy does, so a hopper standing still to the time limit (≈ 1 reward per
    step, return ≈ 1,000) is told apart from one that falls or hops: mean extrinsic reward
    and forward velocity per step of the rollout (with `episode_time_limit`, the fraction of
    the last 100 episodes that reached the time limit)."""
    return {
        "rollout/extrinsic_mean": jnp.mean(traj.extrinsic),
        "rollout/forward_velocity": jnp.mean(traj.forward_velocity),
    }


def _zeros_like_shapes(shapes) -> Any:
    return jax.tree.map(lambda s: jnp.zeros(s.shape, s.dtype), shapes)


def _skipped(phase: Callable, *args) -> tuple[train_state.TrainState, dict]:
    """The warm-up branch of a phase: the state unchanged, zero metrics of the same shapes."""
    return args[0], _zeros_like_shapes(jax.eval_shape(phase, *args)[1])


def iteration(
    spec: train_state.Spec, state: train_state.TrainState, warm: jax.Array | None = None
) -> tuple[train_state.TrainState, dict]:
    """One iteration. `warm` (default: `state.iteration < warmup_batches`) may be given
    from outside a `vmap` over seeds, which share the iteration count: an unbatched
    predicate keeps both `lax.cond`s real branches instead of a select of both."""
    cfg = spec.cfg
    key_model, key_roll, key_ppo, key = jax.random.split(state.key, 4)
    state = state._replace(key=key)
    if warm is None:
        warm = state.iteration < cfg.warmup_batches
    # Jitted (inlined by XLA) so that each phase is traced once, for its branch and for the
    # shapes of its skipped branch's zero metrics, not twice.
    model = jax.jit(functools.partial(phases.model_phase, spec))
    learn = jax.jit(functools.partial(phases.learn_phase, spec))
    skip_model = functools.partial(_skipped, model)
    state, model_metrics = jax.lax.cond(warm, skip_model, model, state, key_model)
    state, traj = phases.rollout_phase(spec, state, key_roll)
    skip_learn = functools.partial(_skipped, learn)
    state, learn_metrics = jax.lax.cond(warm, skip_learn, learn, state, traj, key_ppo)
    state = phases.update_reward_stats(spec, state, traj)
    state = state._replace(
        obs_stats=running_stats.update(state.obs_stats, arrays.merge_leading(traj.raw_obs)),
        iteration=state.iteration + 1,
        env_steps=state.env_steps + jnp.where(warm, 0, cfg.batch_size).astype(jnp.int32),
    )
    metrics = {
        **model_metrics,
        **learn_metrics,
        **_episode_metrics(state.episodes),
        "env_steps": state.env_steps,
        "iteration": state.iteration,
        "warmup": warm.astype(jnp.float32),
        **_behaviour_metrics(traj),
    }
    return state, metrics


def train(spec: train_state.Spec, key: jax.Array) -> tuple[train_state.TrainState, dict]:
    """The whole run, warm-up included, as one scan from `init(key)`."""
    length = spec.cfg.warmup_batches + spec.cfg.num_iterations
    return jax.lax.scan(
        lambda s, _: iteration(spec, s), train_state.init(spec, key), None, length=length
    )


def collect(
    spec: train_state.Spec, state: train_state.TrainState
) -> tuple[train_state.TrainState, meta.MetaBatch]:
    """The model and rollout phases, and the iteration's MetaBatch."""
    key_model, key_roll, key = jax.random.split(state.key, 3)
    state, _ = phases.model_phase(spec, state._replace(key=key), key_model)
    state, traj = phases.rollout_phase(spec, state, key_roll)
    return state, phases.make_batch(spec, state, traj)[0]


def make_trainer(cfg: config_lib.TrainConfig, validated: bool = False) -> Trainer:
    """Wire a validated config into pure trainer functions (vmappable over seeds).

    validated=True skips `config.validate`: amf_jax.sweep validates each variant's concrete
    config, then builds the trainer inside the program from a config whose swept floats are
    tracers, which a Python comparison cannot test."""
    cfg = cfg if validated else config_lib.validate(cfg)
    spec = train_state.make_spec(cfg)
    bind = lambda fn: functools.partial(fn, spec)  # noqa: E731
    return Trainer(
        init=bind(train_state.init),
        iteration=bind(iteration),
        train=bind(train),
        collect=bind(collect),
        meta_spec=spec.meta,
        config=cfg,
        total_iterations=cfg.warmup_batches + cfg.num_iterations,
        phases=Phases(
            bind(phases.model_phase), bind(phases.rollout_phase), bind(phases.learn_phase)
        ),
    )


def default_config(**overrides) -> config_lib.TrainConfig:
    """A TrainConfig with dataclasses.replace-style top-level overrides."""
    return dataclasses.replace(config_lib.TrainConfig(), **overrides)
