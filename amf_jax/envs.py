"""Delayed-reward MuJoCo environments (MJX physics through ``brax.envs``), paper §4.1.

``make_env(name, delay=40, ...)`` returns ONE environment; callers batch it with
``jax.vmap(env.reset)(keys)`` and ``jax.vmap(env.step)(state, action)``. The wrapper
stack, innermost first:

1. the brax env on ``backend='mjx'`` with the MJX Newton solver set to ``solver_iterations``
   / ``ls_iterations`` (default 1 / 4, docs/design.md §5; ``configs/env/halfcheetah.yaml``
   keeps brax's 4 / 50: at 1 / 4 its physics diverges to NaN under random actions), its
   reset traced once (:class:`PhysicsReset`),
2. :class:`EpisodeWrapper`: time limit, truncation flag, undelayed episode return and length,
3. :class:`DelayedRewardWrapper`: the sparse setting of the paper (Δ = ``delay``),
4. :class:`AutoResetWrapper`: records the true next observation, then restarts done envs from
   a pool of fresh reset states.

Each wrapper's docstring lists the info keys it adds. All are present from ``reset`` on with
fixed shapes and dtypes, so a ``lax.scan`` rollout has a fixed carry (``f``: JAX's default
float, float32 or float64 under ``jax_enable_x64``; ``i32``: int32).
"""

import contextlib
import functools
import io
import sys
import warnings
from typing import NamedTuple

import jax
import jax.numpy as jnp

from amf_jax import config as config_lib
from amf_jax import networks


def _quiet_brax_import():
    """Import brax without its import-time noise: mujoco.mjx prints `Failed to import warp`
    (an optional GPU backend this package does not use) and brax warns that it is no longer
    maintained (it serves here as the env API only). Anything else printed is passed on."""
    out = io.StringIO()
    with contextlib.redirect_stdout(out), warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=".*(not actively being maintained|JAXopt)")
        warnings.filterwarnings("ignore", category=DeprecationWarning, module="jaxopt")
        from brax import envs as brax_envs
        from brax.envs.base import Env, State, Wrapper
    for line in out.getvalue().splitlines():
        if not line.startswith(("Failed to import warp", "Failed to import mujoco_warp")):
            print(line, file=sys.stdout)
    return brax_envs, Env, State, Wrapper


brax_envs, Env, State, Wrapper = _quiet_brax_import()

RESET_POOL = 4  # fresh reset states per env and iteration


_float = networks.default_float  # float32, or float64 under jax_enable_x64
_I32 = jnp.int32


class ToyState(NamedTuple):
    """The toy env's physics state (the field names of ``mjx.Data``)."""

    q: jax.Array  # [2] position (x, y)
    qd: jax.Array  # [2] velocity


class ToyEnv(Env):
    """``toy``: a point mass in the plane, for tests of the trainer's logic (no physics engine).

    Observation [x, y, vx, vy] (O = 4), action a ∈ [−1, 1]² (A = 2); with dt = 0.1:
    v_{t+1} = 0.9 v_t + dt a_t, p_{t+1} = p_t + dt v_{t+1};
    r_t = 1 + vx_{t+1} − 0.01 ‖a_t‖² (alive bonus + forward velocity, as Hopper's);
    terminated when |y_{t+1}| > 1. Resets draw p and v from U(−0.1, 0.1). Its
    ``x_velocity`` metric is vx. No MuJoCo: ``render`` and the solver keys do not apply.
    """

    observation_size = 4
    action_size = 2
    backend = "jax"

    def reset(self, rng: jax.Array) -> State:
        q, qd = jax.random.uniform(rng, (2, 2), _float(), -0.1, 0.1)
        zero = jnp.zeros((), _float())
        return State(
            pipeline_state=ToyState(q, qd),
            obs=jnp.concatenate([q, qd]),
            reward=zero,
            done=zero,
            metrics={"x_velocity": zero},
        )

    def step(self, state: State, action: jax.Array) -> State:
        action = jnp.clip(action, -1.0, 1.0).astype(_float())
        qd = 0.9 * state.pipeline_state.qd + 0.1 * action
        q = state.pipeline_state.q + 0.1 * qd
        return state.replace(
            pipeline_state=ToyState(q, qd),
            obs=jnp.concatenate([q, qd]),
            reward=1.0 + qd[0] - 0.01 * jnp.sum(action**2),
            done=(jnp.abs(q[1]) > 1.0).astype(_float()),
            metrics={**state.metrics, "x_velocity": qd[0]},
        )


class PhysicsReset(Wrapper):
    """The physics env with its ``reset`` jitted once (``physics_reset``): the first reset,
    every pool refresh and the shape inference of ``observation_size`` call this one jitted
    function, so JAX traces the physics reset (MJX's ``forward``: seconds of Python) once per
    env object, whatever the batch shape; ``vmap`` and an enclosing ``jit`` reuse the cached
    trace, and XLA inlines the same computation. Reached from any outer wrapper as
    ``env.physics_reset`` (brax's wrappers pass unknown attributes inwards).
    """

    def __init__(self, env: Env):
        super().__init__(env)
        self.physics_reset = jax.jit(env.reset)

    def reset(self, rng: jax.Array) -> State:
        return self.physics_reset(rng)


def physics_reset(env: Env):
    """The physics reset under `env`'s wrappers: PhysicsReset's jitted one in a `make_env`
    stack, else the bare env's (`env.unwrapped.reset`)."""
    return getattr(env, "physics_reset", None) or env.unwrapped.reset


class EpisodeWrapper(Wrapper):
    """Time limit and undelayed episode statistics. ``state.done`` is 1 on every last step.

    Info keys: ``"truncation"`` [] f: 1 on the step where the time limit ended the episode and
    the env did not terminate on its own, else 0. ``"episode/return"`` [] f and
    ``"episode/length"`` [] i32: undelayed return and length of the episode up to and
    including this step; on a done step the finished episode's totals. They restart from 0 on
    the step after a done step, which the wrapper reads from the incoming ``state.done``.
    """

    def __init__(self, env: Env, episode_length: int):
        super().__init__(env)
        self.episode_length = episode_length

    def reset(self, rng: jax.Array) -> State:
        state = self.env.reset(rng)
        info = {
            **state.info,
            "truncation": jnp.zeros((), _float()),
            "episode/return": jnp.zeros((), _float()),
            "episode/length": jnp.zeros((), _I32),
        }
        metrics = {k: jnp.asarray(v, _float()) for k, v in state.metrics.items()}
        return state.replace(
            reward=jnp.asarray(state.reward, _float()),
            done=jnp.zeros((), _float()),
            metrics=metrics,
            info=info,
        )

    def step(self, state: State, action: jax.Array) -> State:
        new_episode = state.done > 0
        length_tm1 = jnp.where(new_episode, 0, state.info["episode/length"])
        return_tm1 = jnp.where(new_episode, 0.0, state.info["episode/return"])
        # Envs without a termination rule (brax's halfcheetah) return the incoming `done`
        # unchanged: after a time limit every later step would be done. They see done = 0.
        nstate = self.env.step(state.replace(done=jnp.zeros_like(state.done)), action)
        reward = jnp.asarray(nstate.reward, _float())
        terminated = jnp.asarray(nstate.done, _float())
        length = length_tm1 + 1
        out_of_time = (length >= self.episode_length).astype(_float())
        info = {
            **nstate.info,
            "truncation": out_of_time * (1.0 - terminated),
            "episode/return": return_tm1 + reward,
            "episode/length": length,
        }
        done = jnp.maximum(terminated, out_of_time)
        # Some brax metrics are Python floats (weakly typed); a fixed carry needs strong floats.
        metrics = {k: jnp.asarray(v, _float()) for k, v in nstate.metrics.items()}
        return nstate.replace(reward=reward, done=done, metrics=metrics, info=info)


class DelayedRewardWrapper(Wrapper):
    """Sparse rewards by delay (paper §4.1, Oh et al. 2018): release every Δ steps or at done.

    acc_t = acc_{t-1} + r_t, n_t = n_{t-1} + 1; release_t = (n_t >= Δ) or done_t;
    reward_t = acc_t if release_t else 0, and a release sets acc and n back to 0. Because
    done always releases, nothing carries over into the next episode. Δ = 0 releases on
    every step (reward_t = r_t) through the same wrappers and reset keys, so Δ = 0 and Δ = 40
    give identical observations and dones for the same keys and actions.

    Info keys: ``"delay/reward"`` [] f: the undelayed extrinsic reward r_t of this step;
    ``"delay/acc"`` [] f and ``"delay/count"`` [] i32: acc_t and n_t *after* this step (both
    0 on a release step).
    """

    def __init__(self, env: Env, delay: int):
        super().__init__(env)
        self.delay = delay

    def reset(self, rng: jax.Array) -> State:
        state = self.env.reset(rng)
        info = {
            **state.info,
            "delay/reward": jnp.zeros((), _float()),
            "delay/acc": jnp.zeros((), _float()),
            "delay/count": jnp.zeros((), _I32),
        }
        return state.replace(reward=jnp.zeros((), _float()), info=info)

    def step(self, state: State, action: jax.Array) -> State:
        nstate = self.env.step(state, action)
        r_t = nstate.reward
        acc_t = state.info["delay/acc"] + r_t
        count_t = state.info["delay/count"] + 1
        release = (count_t >= self.delay) | (nstate.done > 0)
        info = {
            **nstate.info,
            "delay/reward": r_t,
            "delay/acc": jnp.where(release, 0.0, acc_t),
            "delay/count": jnp.where(release, 0, count_t),
        }
        return nstate.replace(reward=jnp.where(release, acc_t, 0.0), info=info)


class AutoResetWrapper(Wrapper):
    """Records the true next observation, then restarts done envs from a pool of fresh resets.

    Brax's own ``AutoResetWrapper`` restarts every episode of an env from one cached first
    state, and a physics reset inside a vmapped ``step`` would run on every step
    (``jnp.where`` evaluates both branches). So ``step`` never calls the physics reset: on a
    done step it selects the pool's next state (``"reset/next"``, counted modulo the pool
    size) leaf by leaf, a gather and a ``jnp.where`` per leaf. ``refresh_reset_pool`` redraws
    the pools (the trainer calls it once per iteration); an env that finishes more episodes
    than the pool holds in between starts over from the pool's first state (docs/design.md,
    "Decisions already taken"). ``reset(key)`` fills the pool from a split of ``key``, so the
    first episode and the pool differ.

    Info keys: ``"terminal/obs"`` [O] f: the true next observation s_{t+1} of this step,
    before any auto-reset (equal to ``state.obs`` except on done steps, where ``state.obs`` is
    already the first observation of the next episode). ``"reset/pipeline_state"`` and
    ``"reset/obs"`` [P, O]: the pool of P fresh reset states; ``"reset/next"`` [] i32: how
    many of them this env has used since the last refresh.
    """

    def __init__(self, env: Env, reset_pool: int = RESET_POOL):
        super().__init__(env)
        if reset_pool < 1:
            raise ValueError(f"reset_pool must be >= 1, got {reset_pool}")
        self.reset_pool = reset_pool

    def reset(self, rng: jax.Array) -> State:
        key_first, key_pool = jax.random.split(rng)
        keys = jnp.concatenate([key_first[None], jax.random.split(key_pool, self.reset_pool)])
        # All resets in one vmapped call: one physics reset in the program, less to compile.
        both = jax.vmap(self.env.reset)(keys)
        state = jax.tree.map(lambda x: x[0], both)
        pool = jax.tree.map(lambda x: x[1:], both)
        info = {
            **state.info,
            "terminal/obs": state.obs,
            "reset/pipeline_state": pool.pipeline_state,
            "reset/obs": pool.obs,
            "reset/next": jnp.zeros((), _I32),
        }
        return state.replace(info=info)

    def step(self, state: State, action: jax.Array) -> State:
        nstate = self.env.step(state, action)
        done = nstate.done > 0
        slot = nstate.info["reset/next"] % self.reset_pool
        select = lambda pool, x: jnp.where(done, pool[slot], x)  # noqa: E731
        pipeline_state = jax.tree.map(
            select, nstate.info["reset/pipeline_state"], nstate.pipeline_state
        )
        obs = select(nstate.info["reset/obs"], nstate.obs)
        info = {
            **nstate.info,
            "terminal/obs": nstate.obs,
            "reset/next": nstate.info["reset/next"] + done.astype(_I32),
        }
        return nstate.replace(pipeline_state=pipeline_state, obs=obs, info=info)

    @functools.cached_property
    def observation_size(self) -> int:
        # Shape inference only: brax's property runs an eager (uncompiled) physics reset.
        obs = jax.eval_shape(physics_reset(self), jax.random.PRNGKey(0)).obs
        return obs.shape[-1]


def refresh_reset_pool(env: Env, state: State, key: jax.Array) -> State:
    """Draws a fresh pool of reset states for every env of a batch.

    Args:
      env: an env from ``make_env``.
      state: batched env state, every leaf with leading axis [N]; the pools are [N, P, ...].
      key: PRNG key; split into N * P keys, one physics reset per pool slot.

    Returns:
      ``state`` with ``"reset/pipeline_state"`` and ``"reset/obs"`` replaced and
      ``"reset/next"`` set to 0; the current episodes are untouched and done envs restart
      from the new states from the next done step on.
    """
    num_envs, pool = state.info["reset/obs"].shape[:2]
    keys = jax.random.split(key, num_envs * pool).reshape(num_envs, pool, -1)
    fresh = jax.vmap(jax.vmap(physics_reset(env)))(keys)
    info = {
        **state.info,
        "reset/pipeline_state": fresh.pipeline_state,
        "reset/obs": fresh.obs,
        "reset/next": jnp.zeros_like(state.info["reset/next"]),
    }
    return state.replace(info=info)


def make_env(
    name: str,
    delay: int = 40,
    episode_length: int = 1000,
    solver_iterations: int = 1,
    ls_iterations: int = 4,
    reset_pool: int = RESET_POOL,
) -> Env:
    """Builds one delayed-reward MJX environment (unbatched; vmap its reset and step).

    Args:
      name: one of ``config.ENV_NAMES`` (brax's registry names), or ``"toy"`` (``ToyEnv``,
        for tests).
      delay: Δ, steps between reward releases; 0 gives the dense reward.
      episode_length: time limit T in env steps (truncation at step T).
      solver_iterations: MJX Newton solver iterations (``opt.iterations``).
      ls_iterations: MJX line-search iterations (``opt.ls_iterations``).
      reset_pool: fresh reset states per env between two ``refresh_reset_pool`` calls.

    Returns:
      The wrapped env: brax env -> PhysicsReset -> EpisodeWrapper -> DelayedRewardWrapper
      -> AutoResetWrapper.

    Raises:
      ValueError: unknown name, ``delay < 0``, ``episode_length < 1`` or solver
        iterations < 1.
    """
    if name not in config_lib.ENV_NAMES + config_lib.TEST_ENVS:
        valid = ", ".join(config_lib.ENV_NAMES + config_lib.TEST_ENVS)
        raise ValueError(f"unknown env {name!r}; valid names: {valid}")
    if delay < 0:
        raise ValueError(f"delay must be >= 0, got {delay}")
    if episode_length < 1:
        raise ValueError(f"episode_length must be >= 1, got {episode_length}")
    if solver_iterations < 1 or ls_iterations < 1:
        raise ValueError(
            f"solver_iterations and ls_iterations must be >= 1, got "
            f"{solver_iterations} and {ls_iterations}"
        )
    if name == "toy":
        env = ToyEnv()
    else:
        with warnings.catch_warnings():  # brax's "not actively being maintained", on every load
            warnings.filterwarnings("ignore", message=".*not actively being maintained")
            env = brax_envs.get_environment(name, backend="mjx")
        # The MJX pipeline reads ``env.sys`` at trace time, so the jitted step uses these.
        env.sys = env.sys.tree_replace(
            {"opt.iterations": solver_iterations, "opt.ls_iterations": ls_iterations}
        )
    env = EpisodeWrapper(PhysicsReset(env), episode_length)
    env = DelayedRewardWrapper(env, delay)
    return AutoResetWrapper(env, reset_pool)
