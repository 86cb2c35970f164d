"""The phases of one iteration (Algorithm 1), pure functions of the `Spec`, the `TrainState`
and a key: the model phase (the intrinsic module's own update from the replay buffer), the
rollout phase (num_envs × unroll_length steps of the vmapped delayed env, pushed into the
buffer), and the learn phase (intrinsic reward at the phase's α, then PPO with the α
meta-step in the same minibatch loop, and the extrinsic critic V_ζ)."""

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import optax

from amf_jax import arrays, envs, meta, networks, ppo, replay, running_stats, train_state


class _Learners(NamedTuple):
    policy: Any
    value: Any
    ext_value: Any
    meta_opt_state: Any
    intrinsic: Any


class _Targets(NamedTuple):
    """What the PPO minibatch loop regresses and weighs, [T, E] each, fixed for the phase."""

    advantage: jax.Array  # GAE of the total reward at the phase's α
    value: jax.Array  # its critic's target, advantage + V
    ext_value: jax.Array  # the extrinsic critic's target, ext_advantage + V_ζ
    old_ext_value: jax.Array  # V_ζ at the rollout, for the clipped value loss


def _push_episodes(
    stats: train_state.EpisodeStats, traj: train_state.Trajectory
) -> train_state.EpisodeStats:
    done = traj.done.reshape(-1)
    pos = stats.count + jnp.cumsum(done.astype(jnp.int32)) - 1
    window = train_state.EPISODE_WINDOW
    idx = jnp.where(done > 0, pos % window, window)  # out of range -> dropped
    return train_state.EpisodeStats(
        returns=stats.returns.at[idx].set(traj.episode_return.reshape(-1), mode="drop"),
        lengths=stats.lengths.at[idx].set(traj.episode_length.reshape(-1), mode="drop"),
        time_limit=stats.time_limit.at[idx].set(traj.truncation.reshape(-1), mode="drop"),
        count=stats.count + jnp.sum(done).astype(jnp.int32),
    )


def model_phase(
    spec: train_state.Spec, state: train_state.TrainState, key: jax.Array
) -> tuple[train_state.TrainState, dict]:
    """The intrinsic module's own update from the replay buffer (AMF: models + EM)."""
    intr, metrics = spec.module.update(state.intrinsic, state.replay, state.obs_stats, key)
    return state._replace(intrinsic=intr), metrics


def _env_step(spec: train_state.Spec, params, stats, env_state, key_t: jax.Array):
    """One step of the vmapped env under π_θ: (next env state, its Trajectory row [E, ...])."""
    raw_obs = env_state.obs
    obs = running_stats.normalize(stats, raw_obs)
    mean, log_std = spec.policy_net.apply(params, obs)
    action = mean + jnp.exp(log_std) * jax.random.normal(key_t, mean.shape)
    env_action = jnp.clip(action, -1.0, 1.0)
    nxt = jax.vmap(spec.env.step)(env_state, env_action)
    trunc = nxt.info["truncation"]
    traj = train_state.Trajectory(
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


def rollout_phase(
    spec: train_state.Spec, state: train_state.TrainState, key: jax.Array
) -> tuple[train_state.TrainState, train_state.Trajectory]:
    """unroll_length steps of every env under π_θ, pushed into the replay buffer."""
    key_reset, key_steps = jax.random.split(key)
    env_state = envs.refresh_reset_pool(spec.env, state.env_state, key_reset)
    params, stats = state.policy.params, state.obs_stats
    step = lambda env_state, key_t: _env_step(spec, params, stats, env_state, key_t)  # noqa: E731
    keys = jax.random.split(key_steps, spec.cfg.unroll_length)
    env_state, traj = jax.lax.scan(step, env_state, keys)
    flat = arrays.merge_leading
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


def scaled_reward(
    spec: train_state.Spec, state: train_state.TrainState, reward: jax.Array
) -> jax.Array:
    """The delayed reward divided by the running std of its discounted return, clipped to
    ±10, as baselines' VecNormalize does for LIRPG (whose code the paper reuses, App. D);
    β of Table 1 was tuned against rewards of that scale. Off: the raw delayed reward."""
    if not spec.cfg.ppo.normalize_reward:
        return reward
    return jnp.clip(reward / running_stats.std(state.reward_stats)[0], -10.0, 10.0)


def update_reward_stats(
    spec: train_state.Spec, state: train_state.TrainState, traj: train_state.Trajectory
) -> train_state.TrainState:
    """Push the rollout's discounted returns into the reward normaliser's statistics."""
    gamma = spec.cfg.ppo.gamma

    def step(ret, x):
        r_t, done_t = x
        ret = gamma * ret + r_t
        return ret * (1.0 - done_t), ret

    ret, returns = jax.lax.scan(step, state.discounted_return, (traj.reward, traj.done))
    stats = running_stats.update(state.reward_stats, returns.reshape(-1, 1))
    return state._replace(reward_stats=stats, discounted_return=ret)


def make_batch(
    spec: train_state.Spec, state: train_state.TrainState, traj: train_state.Trajectory
) -> tuple[meta.MetaBatch, jax.Array]:
    """The iteration's MetaBatch (critics evaluated once) and V_ζ(s_t) [T, E]."""
    pcfg, value_apply, stats = spec.cfg.ppo, spec.value_net.apply, state.obs_stats
    reward = scaled_reward(spec, state, traj.reward)
    next_obs = running_stats.normalize(stats, traj.raw_next_obs)
    v = value_apply(state.value.params, traj.obs)
    v_next = value_apply(state.value.params, next_obs)
    ve = value_apply(state.ext_value.params, traj.obs)
    ve_next = value_apply(state.ext_value.params, next_obs)
    ext_adv = ppo.batched_gae(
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


def _meta_update(
    spec: train_state.Spec, state: train_state.TrainState, idx: jax.Array, mb: meta.MetaBatch
):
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
    spec: train_state.Spec,
    state: train_state.TrainState,
    idx: jax.Array,
    mb: meta.MetaBatch,
    targets: _Targets,
) -> tuple[train_state.TrainState, dict]:
    """One minibatch idx [M]: the α step (if the module learns one), then one Adam step each
    of the policy, the total-reward critic and, if the module learns α, the extrinsic critic
    V_ζ. Without a meta-step nothing reads V_ζ, so it is not trained (it stays at its init,
    and there is no "ext/value_loss")."""
    pcfg, value_apply = spec.cfg.ppo, spec.value_net.apply
    flat = lambda x: arrays.merge_leading(x)[idx]  # noqa: E731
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


def _learners(state: train_state.TrainState) -> _Learners:
    return _Learners(
        state.policy, state.value, state.ext_value, state.meta_opt_state, state.intrinsic
    )


def learn_phase(
    spec: train_state.Spec,
    state: train_state.TrainState,
    traj: train_state.Trajectory,
    key: jax.Array,
) -> tuple[train_state.TrainState, dict]:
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


def _apply(tx: optax.GradientTransformation, learner, grads):
    updates, opt_state = tx.update(grads, learner.opt_state, learner.params)
    return learner._replace(
        params=optax.apply_updates(learner.params, updates), opt_state=opt_state
    )
