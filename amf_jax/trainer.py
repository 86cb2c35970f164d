"""The AMF trainer (Algorithm 1, docs/design.md §1): pure `init`, `iteration` and `train`.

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


class _Learners(NamedTuple):
    policy: Any
    value: Any
    ext_value: Any
    meta_opt_state: Any
    intrinsic: Any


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

    init: Callable[[jax.Array], TrainState]
    iteration: Callable[[TrainState], tuple[TrainState, dict]]
    train: Callable[[jax.Array], tuple[TrainState, dict]]
    collect: Callable[[TrainState], tuple[TrainState, meta.MetaBatch]]
    meta_spec: meta.MetaSpec
    config: config_lib.TrainConfig
    total_iterations: int
    phases: Phases


def _push_episodes(stats: EpisodeStats, traj: Trajectory) -> EpisodeStats:
    done = traj.done.reshape(-1)
    pos = stats.count + jnp.cumsum(done.astype(jnp.int32)) - 1
    idx = jnp.where(done > 0, pos % EPISODE_WINDOW, EPISODE_WINDOW)  # out of range -> dropped
    return EpisodeStats(
        returns=stats.returns.at[idx].set(traj.episode_return.reshape(-1), mode="drop"),
        lengths=stats.lengths.at[idx].set(traj.episode_length.reshape(-1), mode="drop"),
        time_limit=stats.time_limit.at[idx].set(traj.truncation.reshape(-1), mode="drop"),
        count=stats.count + jnp.sum(done).astype(jnp.int32),
    )


def _episode_metrics(stats: EpisodeStats) -> dict:
    filled = jnp.arange(EPISODE_WINDOW) < stats.count
    n = jnp.sum(filled)
    mean = lambda x: jnp.where(n > 0, jnp.sum(jnp.where(filled, x, 0.0)) / n, jnp.nan)  # noqa: E731
    return {
        "episode_return": mean(stats.returns),
        "episode_length": mean(stats.lengths),
        "episode_time_limit": mean(stats.time_limit),
        "episodes": stats.count.astype(jnp.float32),
    }


def _behaviour_metrics(traj: Trajectory) -> dict:
    """What the policy does, so a hopper standing still to the time limit (≈ 1 reward per
    step, return ≈ 1,000) is told apart from one that falls or hops: mean extrinsic reward
    and forward velocity per step of the rollout (with `episode_time_limit`, the fraction of
    the last 100 episodes that reached the time limit)."""
    return {
        "rollout/extrinsic_mean": jnp.mean(traj.extrinsic),
        "rollout/forward_velocity": jnp.mean(traj.forward_velocity),
    }


_VMAPPED_GAE = jax.vmap(ppo.gae, in_axes=(1, 1, 1, 1, 1, None, None), out_axes=1)


def _zeros_like_shapes(shapes) -> Any:
    return jax.tree.map(lambda s: jnp.zeros(s.shape, s.dtype), shapes)


def make_env(env_cfg: config_lib.EnvConfig):
    """The single delayed environment an EnvConfig describes (callers vmap it)."""
    return envs.make_env(
        env_cfg.name,
        delay=env_cfg.delay,
        episode_length=env_cfg.episode_length,
        solver_iterations=env_cfg.solver_iterations,
        ls_iterations=env_cfg.ls_iterations,
    )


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


class _Targets(NamedTuple):
    """What the PPO minibatch loop regresses and weighs, [T, E] each, fixed for the phase."""

    advantage: jax.Array  # GAE of the total reward at the phase's α
    value: jax.Array  # its critic's target, advantage + V
    ext_value: jax.Array  # the extrinsic critic's target, ext_advantage + V_ζ
    old_ext_value: jax.Array  # V_ζ at the rollout, for the clipped value loss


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


def model_phase(spec: Spec, state: TrainState, key: jax.Array) -> tuple[TrainState, dict]:
    """The intrinsic module's own update from the replay buffer (AMF: models + EM)."""
    intr, metrics = spec.module.update(state.intrinsic, state.replay, state.obs_stats, key)
    return state._replace(intrinsic=intr), metrics


def _env_step(spec: Spec, params, stats, env_state, key_t: jax.Array):
    """One step of the vmapped env under π_θ: (next env state, its Trajectory row [E, ...])."""
    raw_obs = env_state.obs
    obs = running_stats.normalize(stats, raw_obs)
    mean, log_std = spec.policy_net.apply(params, obs)
    action = mean + jnp.exp(log_std) * jax.random.normal(key_t, mean.shape)
    env_action = jnp.clip(action, -1.0, 1.0)
    nxt = jax.vmap(spec.env.step)(env_state, env_action)
    trunc = nxt.info["truncation"]
    traj = Trajectory(
        obs=obs,
        raw_obs=raw_obs,
        action=action,
        env_action=env_action,
        log_prob=networks.gaussian_log_prob(mean, log_std, action),
        reward=nxt.reward,
        termination=nxt.done * (1.0 - trunc),
        truncation=trunc,
        raw_next_obs=nxt.info["terminal/obs"],
        extrinsic=nxt.info["delay/reward"],
        episode_return=nxt.info["episode/return"],
        episode_length=nxt.info["episode/length"],
        done=nxt.done,
        forward_velocity=nxt.metrics.get("x_velocity", jnp.zeros_like(nxt.reward)),
    )
    return nxt, traj


def rollout_phase(spec: Spec, state: TrainState, key: jax.Array) -> tuple[TrainState, Trajectory]:
    """unroll_length steps of every env under π_θ, pushed into the replay buffer."""
    key_reset, key_steps = jax.random.split(key)
    env_state = envs.refresh_reset_pool(spec.env, state.env_state, key_reset)
    params, stats = state.policy.params, state.obs_stats
    step = lambda env_state, key_t: _env_step(spec, params, stats, env_state, key_t)  # noqa: E731
    keys = jax.random.split(key_steps, spec.cfg.unroll_length)
    env_state, traj = jax.lax.scan(step, env_state, keys)
    flat = lambda x: x.reshape((-1,) + x.shape[2:])  # noqa: E731
    buffer = replay.push(
        state.replay,
        replay.Transitions(flat(traj.raw_obs), flat(traj.env_action), flat(traj.raw_next_obs)),
    )
    return (
        state._replace(
            env_state=env_state, replay=buffer, episodes=_push_episodes(state.episodes, traj)
        ),
        traj,
    )


def scaled_reward(spec: Spec, state: TrainState, reward: jax.Array) -> jax.Array:
    """The delayed reward divided by the running std of its discounted return, clipped to
    ±10, as baselines' VecNormalize does for LIRPG (whose code the paper reuses, App. D);
    β of Table 1 was tuned against rewards of that scale. Off: the raw delayed reward."""
    if not spec.cfg.ppo.normalize_reward:
        return reward
    return jnp.clip(reward / running_stats.std(state.reward_stats)[0], -10.0, 10.0)


def update_reward_stats(spec: Spec, state: TrainState, traj: Trajectory) -> TrainState:
    """Push the rollout's discounted returns into the reward normaliser's statistics."""
    gamma = spec.cfg.ppo.gamma

    def step(ret, x):
        r_t, done_t = x
        ret = gamma * ret + r_t
        return ret * (1.0 - done_t), ret

    ret, returns = jax.lax.scan(step, state.discounted_return, (traj.reward, traj.done))
    stats = running_stats.update(state.reward_stats, returns.reshape(-1, 1))
    return state._replace(reward_stats=stats, discounted_return=ret)


def make_batch(spec: Spec, state: TrainState, traj: Trajectory) -> tuple[meta.MetaBatch, jax.Array]:
    """The iteration's MetaBatch (critics evaluated once) and V_ζ(s_t) [T, E]."""
    pcfg, value_apply, stats = spec.cfg.ppo, spec.value_net.apply, state.obs_stats
    reward = scaled_reward(spec, state, traj.reward)
    next_obs = running_stats.normalize(stats, traj.raw_next_obs)
    v = value_apply(state.value.params, traj.obs)
    v_next = value_apply(state.value.params, next_obs)
    ve = value_apply(state.ext_value.params, traj.obs)
    ve_next = value_apply(state.ext_value.params, next_obs)
    ext_adv = _VMAPPED_GAE(
        reward, ve, ve_next, traj.termination, traj.truncation, pcfg.gamma, pcfg.gae_lambda
    )
    return meta.MetaBatch(
        obs=traj.obs,
        action=traj.action,
        log_prob=traj.log_prob,
        reward=reward,
        termination=traj.termination,
        truncation=traj.truncation,
        value=v,
        next_value=v_next,
        ext_advantage=ext_adv,
        intrinsic_input=spec.module.reward_input(state.intrinsic, traj, stats),
    ), ve


def _meta_update(spec: Spec, state: TrainState, idx: jax.Array, mb: meta.MetaBatch):
    """The α step on minibatch idx [M] (Alg. 1 line 15), before the policy moves."""
    module = spec.module
    mp, mopt, metrics = meta.meta_step(
        module.meta_params(state.intrinsic),
        state.meta_opt_state,
        state.policy,
        mb,
        idx,
        spec.meta,
        spec.meta_tx,
    )
    state = state._replace(
        intrinsic=module.with_meta_params(state.intrinsic, mp), meta_opt_state=mopt
    )
    return state, metrics


def minibatch_step(
    spec: Spec, state: TrainState, idx: jax.Array, mb: meta.MetaBatch, targets: _Targets
) -> tuple[TrainState, dict]:
    """One minibatch idx [M]: the α step (if the module learns one), then one Adam step each
    of the policy, the total-reward critic and, if the module learns α, the extrinsic critic
    V_ζ. Without a meta-step nothing reads V_ζ, so it is not trained (it stays at its init,
    and there is no "ext/value_loss"): a third of the backward passes of `method=ppo`."""
    pcfg, value_apply = spec.cfg.ppo, spec.value_net.apply
    flat = lambda x: x.reshape((-1,) + x.shape[2:])[idx]  # noqa: E731
    metrics = {}
    if spec.module.learns_meta:
        state, metrics = _meta_update(spec, state, idx, mb)
    obs = flat(mb.obs)
    (_, pi_metrics), g = jax.value_and_grad(ppo.policy_loss, has_aux=True)(
        state.policy.params,
        spec.policy_net.apply,
        obs,
        flat(mb.action),
        flat(mb.log_prob),
        ppo.standardize(flat(targets.advantage)),
        pcfg.clip,
        pcfg.ent_coef,
    )
    policy = _apply(spec.policy_tx, state.policy, g)
    v_loss, g = jax.value_and_grad(ppo.value_loss)(
        state.value.params,
        value_apply,
        obs,
        flat(targets.value),
        flat(mb.value),
        pcfg.clip,
        pcfg.value_coef,
    )
    value = _apply(spec.value_tx, state.value, g)
    metrics = {**metrics, **pi_metrics, "ppo/value_loss": v_loss}
    ext_value = state.ext_value
    if spec.module.learns_meta:  # V_ζ feeds only the meta-objective's extrinsic advantage
        e_loss, g = jax.value_and_grad(ppo.value_loss)(
            ext_value.params,
            value_apply,
            obs,
            flat(targets.ext_value),
            flat(targets.old_ext_value),
            pcfg.clip,
            pcfg.value_coef,
        )
        ext_value = _apply(spec.ext_value_tx, ext_value, g)
        metrics["ext/value_loss"] = e_loss
    return state._replace(policy=policy, value=value, ext_value=ext_value), metrics


def _learners(state: TrainState) -> _Learners:
    return _Learners(
        state.policy, state.value, state.ext_value, state.meta_opt_state, state.intrinsic
    )


def learn_phase(
    spec: Spec, state: TrainState, traj: Trajectory, key: jax.Array
) -> tuple[TrainState, dict]:
    """Intrinsic reward at the phase's α, then epochs × minibatches of `minibatch_step`."""
    pcfg = spec.cfg.ppo
    mb, ve = make_batch(spec, state, traj)
    alpha0 = spec.module.meta_params(state.intrinsic)
    f = spec.meta.fuse(alpha0, mb.intrinsic_input)
    r_int = meta.normalized(f, spec.meta)
    adv = meta.total_advantage(alpha0, mb, spec.meta)
    targets = _Targets(adv, adv + mb.value, mb.ext_advantage + ve, ve)
    idx = ppo.minibatch_indices(key, spec.cfg.batch_size, pcfg.minibatch_size, pcfg.epochs)

    def body(learners, i):  # only what the loop changes is carried, not the replay buffer
        s, m = minibatch_step(spec, state._replace(**learners._asdict()), i, mb, targets)
        return _learners(s), m

    learners, mb_metrics = jax.lax.scan(body, _learners(state), idx)
    state = state._replace(**learners._asdict())
    metrics = jax.tree.map(jnp.mean, mb_metrics)
    if "meta/skipped" in mb_metrics:
        metrics["meta/skipped"] = jnp.sum(mb_metrics["meta/skipped"])
    metrics.update(
        {
            "intrinsic/fused_mean": jnp.mean(f),
            "intrinsic/fused_std": jnp.std(f),
            "intrinsic/reward_mean": jnp.mean(r_int),
            "intrinsic/reward_std": jnp.std(r_int),
            "ppo/total_reward_mean": jnp.mean(
                spec.meta.ext_coef * mb.reward + spec.meta.beta * r_int
            ),
            **spec.module.metrics(state.intrinsic, mb.intrinsic_input),
            **spec.module.diagnostics(state.intrinsic, traj, state.obs_stats),
        }
    )
    return state, metrics


def _skipped(phase: Callable, *args) -> tuple[TrainState, dict]:
    """The warm-up branch of a phase: the state unchanged, zero metrics of the same shapes."""
    return args[0], _zeros_like_shapes(jax.eval_shape(phase, *args)[1])


def iteration(
    spec: Spec, state: TrainState, warm: jax.Array | None = None
) -> tuple[TrainState, dict]:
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
    model = jax.jit(functools.partial(model_phase, spec))
    learn = jax.jit(functools.partial(learn_phase, spec))
    skip_model = functools.partial(_skipped, model)
    state, model_metrics = jax.lax.cond(warm, skip_model, model, state, key_model)
    state, traj = rollout_phase(spec, state, key_roll)
    skip_learn = functools.partial(_skipped, learn)
    state, learn_metrics = jax.lax.cond(warm, skip_learn, learn, state, traj, key_ppo)
    state = update_reward_stats(spec, state, traj)
    state = state._replace(
        obs_stats=running_stats.update(
            state.obs_stats, traj.raw_obs.reshape(-1, spec.env.observation_size)
        ),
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


def train(spec: Spec, key: jax.Array) -> tuple[TrainState, dict]:
    """The whole run, warm-up included, as one scan from `init(key)`."""
    length = spec.cfg.warmup_batches + spec.cfg.num_iterations
    return jax.lax.scan(lambda s, _: iteration(spec, s), init(spec, key), None, length=length)


def collect(spec: Spec, state: TrainState) -> tuple[TrainState, meta.MetaBatch]:
    """The model and rollout phases, and the iteration's MetaBatch."""
    key_model, key_roll, key = jax.random.split(state.key, 3)
    state, _ = model_phase(spec, state._replace(key=key), key_model)
    state, traj = rollout_phase(spec, state, key_roll)
    return state, make_batch(spec, state, traj)[0]


def make_trainer(cfg: config_lib.TrainConfig, validated: bool = False) -> Trainer:
    """Wire a validated config into pure trainer functions (vmappable over seeds).

    validated=True skips `config.validate`: amf_jax.sweep validates each variant's concrete
    config, then builds the trainer inside the program from a config whose swept floats are
    tracers, which a Python comparison cannot test."""
    cfg = cfg if validated else config_lib.validate(cfg)
    spec = make_spec(cfg)
    bind = lambda fn: functools.partial(fn, spec)  # noqa: E731
    return Trainer(
        init=bind(init),
        iteration=bind(iteration),
        train=bind(train),
        collect=bind(collect),
        meta_spec=spec.meta,
        config=cfg,
        total_iterations=cfg.warmup_batches + cfg.num_iterations,
        phases=Phases(bind(model_phase), bind(rollout_phase), bind(learn_phase)),
    )


def _apply(tx: optax.GradientTransformation, learner, grads):
    updates, opt_state = tx.update(grads, learner.opt_state, learner.params)
    return learner._replace(
        params=optax.apply_updates(learner.params, updates), opt_state=opt_state
    )


def default_config(**overrides) -> config_lib.TrainConfig:
    """A TrainConfig with dataclasses.replace-style top-level overrides."""
    return dataclasses.replace(config_lib.TrainConfig(), **overrides)
