"""Throughput of a vmapped random-action rollout of the delayed env (``amf_jax.envs``).

Measures, per setting, the compile times of the jitted reset, of the jitted ``lax.scan``
rollout and of ``refresh_reset_pool`` separately, the time of one refresh, and the
steady-state rollout time (best and median over ``--repeats`` timed calls after one warm-up
call) in env steps per second (num_envs * steps / seconds). A setting is a solver
(``--solver``) and a way of restarting done envs (``--resets``):

- ``pool``: this project's stack, fresh starts from a pool of ``--reset-pool`` states;
- ``brax``: the same delayed, time-limited env under Brax's ``AutoResetWrapper`` instead
  (one cached first state per env);
- ``none``: the delayed, time-limited env with no auto-reset;
- ``bare``: brax's env alone (no time limit, no delay, no auto-reset): the physics.

and the actions (``--actions``, default ``uniform``): uniform on [-1, 1]; ``zeros``;
``tanh_normal``, tanh of N(0, 0.694²) (Brax PPO's initial policy: scale softplus(0) + 0.001);
``clip_normal``, N(0, 1) clipped to [-1, 1] (this trainer's initial policy, log-std 0).

All settings are compiled first and then timed in alternation (A B A B ...), so their ratios
are measured in the same process under the same load.

    python benchmarks/bench_env.py --env hopper --num-envs 16 --steps 128 --solver 1/4 4/50
    python benchmarks/bench_env.py --solver 1/4 --resets pool brax none bare --repeats 60
    python benchmarks/bench_env.py --solver 1/4 --resets bare pool --actions uniform zeros \
        tanh_normal clip_normal --repeats 40

Writes ``benchmarks/results/env_rollout_<device>.json`` (``--out`` to change).
"""

import argparse
import functools
import json
import os
import platform
import statistics
import time

import jax
import jax.numpy as jnp

from amf_jax import config as config_lib
from amf_jax import envs

RESETS = ("pool", "brax", "none", "bare")
ACTIONS = {
    "uniform": lambda key, shape: jax.random.uniform(key, shape, minval=-1, maxval=1),
    "zeros": lambda key, shape: jnp.zeros(shape),
    "tanh_normal": lambda key, shape: jnp.tanh(0.694 * jax.random.normal(key, shape)),
    "clip_normal": lambda key, shape: jnp.clip(jax.random.normal(key, shape), -1, 1),
}


def _parse_solver(text: str) -> tuple[int, int]:
    iterations, ls_iterations = text.split("/")
    return int(iterations), int(ls_iterations)


def _make_rollout(env, steps: int, actions: str = "uniform"):
    """Returns rollout(state, key) -> (state, sum of delayed rewards): random actions drawn
    as `ACTIONS[actions]`, [N]."""
    draw = ACTIONS[actions]

    def rollout(state, key):
        def body(carry, key_t):
            state, total = carry
            num_envs = state.reward.shape[0]
            action = draw(key_t, (num_envs, env.action_size))
            state = jax.vmap(env.step)(state, action)
            return (state, total + state.reward), None

        (state, total), _ = jax.lax.scan(
            body, (state, jnp.zeros_like(state.reward)), jax.random.split(key, steps)
        )
        return state, total

    return rollout


def _with_resets(env, resets: str):
    """`env` (from `envs.make_env`) with done envs restarted as `resets` says (module doc)."""
    if resets == "pool":
        return env
    delayed = env.env  # the AutoResetWrapper's inner env: delay over time limit over physics
    if resets == "brax":
        from brax.envs.wrappers import training  # noqa: PLC0415 (brax only where asked)

        return training.AutoResetWrapper(delayed)
    return delayed if resets == "none" else env.unwrapped


class _Setting:
    """One setting (solver, resets, actions), compiled: executables, compile times, live env
    state."""

    def __init__(self, args, iterations: int, ls_iterations: int, resets: str, actions: str):
        self.iterations, self.ls_iterations, self.resets = iterations, ls_iterations, resets
        self.actions = actions
        env = envs.make_env(
            args.env,
            delay=args.delay,
            episode_length=args.episode_length,
            solver_iterations=iterations,
            ls_iterations=ls_iterations,
            reset_pool=args.reset_pool,
        )
        env = _with_resets(env, resets)
        key_reset, self.key_roll = jax.random.split(jax.random.PRNGKey(args.seed))
        keys = jax.random.split(key_reset, args.num_envs)
        self.compile_s = {}
        reset = self._compile("reset", jax.jit(jax.vmap(env.reset)), keys)
        self.state = jax.block_until_ready(reset(keys))
        self.rollout = self._compile(
            "rollout",
            jax.jit(_make_rollout(env, args.steps, actions)),
            self.state,
            self.key_roll,
        )
        self.refresh = None
        if resets == "pool":
            self.refresh = self._compile(
                "refresh",
                jax.jit(functools.partial(envs.refresh_reset_pool, env)),
                self.state,
                self.key_roll,
            )
        self.rollout_s, self.refresh_s = [], []
        self.time_once(self.key_roll, record=False)  # warm-up

    def _compile(self, name, fn, *example):
        t0 = time.perf_counter()
        exe = fn.lower(*example).compile()
        self.compile_s[name] = time.perf_counter() - t0
        return exe

    def time_once(self, key, record=True):
        t0 = time.perf_counter()
        self.state, _ = jax.block_until_ready(self.rollout(self.state, key))
        t1 = time.perf_counter()
        if self.refresh is not None:
            self.state = jax.block_until_ready(self.refresh(self.state, key))
        t2 = time.perf_counter()
        if record:
            self.rollout_s.append(t1 - t0)
            if self.refresh is not None:
                self.refresh_s.append(t2 - t1)

    @property
    def name(self) -> str:
        name = f"solver {self.iterations}/{self.ls_iterations}, resets {self.resets}"
        return name if self.actions == "uniform" else f"{name}, actions {self.actions}"

    def summary(self, num_envs: int, steps: int) -> dict:
        env_steps = num_envs * steps
        median, best = statistics.median(self.rollout_s), min(self.rollout_s)
        return {
            "solver_iterations": self.iterations,
            "ls_iterations": self.ls_iterations,
            "resets": self.resets,
            "actions": self.actions,
            "reset_compile_s": self.compile_s["reset"],
            "rollout_compile_s": self.compile_s["rollout"],
            "refresh_compile_s": self.compile_s.get("refresh"),
            "rollout_s_all": self.rollout_s,
            "rollout_s_best": best,
            "rollout_s_median": median,
            "env_steps_per_s_best": env_steps / best,
            "env_steps_per_s_median": env_steps / median,
            "ms_per_step_median": 1e3 * median / steps,
            "refresh_s_median": statistics.median(self.refresh_s) if self.refresh_s else None,
        }


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--env", default="hopper", choices=config_lib.ENV_NAMES)
    parser.add_argument("--num-envs", type=int, default=16)
    parser.add_argument("--steps", type=int, default=128, help="scan length of one rollout")
    parser.add_argument("--repeats", type=int, default=5, help="timed rollouts per setting")
    parser.add_argument("--delay", type=int, default=40)
    parser.add_argument("--episode-length", type=int, default=1000)
    parser.add_argument(
        "--solver", nargs="+", default=["1/4", "4/50"], help="iterations/ls_iterations, e.g. 1/4"
    )
    parser.add_argument(
        "--resets", nargs="+", default=["pool"], choices=RESETS, help="see the module doc"
    )
    parser.add_argument(
        "--actions", nargs="+", default=["uniform"], choices=list(ACTIONS), help="module doc"
    )
    parser.add_argument("--reset-pool", type=int, default=envs.RESET_POOL)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", default=None, help="JSON path (default: results/...)")
    args = parser.parse_args()

    device = jax.devices()[0]
    device_tag = device.platform if device.platform == "cpu" else device.device_kind
    device_tag = device_tag.lower().replace(" ", "_")
    load_before = os.getloadavg()
    # Compile every setting first, then interleave the timed calls round-robin, so that
    # load from other processes hits all settings alike and the ratios stay meaningful.
    settings = [
        _Setting(args, *_parse_solver(text), resets, actions)
        for text in args.solver
        for resets in args.resets
        for actions in args.actions
    ]
    for key in jax.random.split(jax.random.PRNGKey(args.seed + 1), args.repeats):
        for setting in settings:
            setting.time_once(key)
    runs = [setting.summary(args.num_envs, args.steps) for setting in settings]
    for setting, result in zip(settings, runs, strict=True):
        refresh = ""
        if setting.refresh is not None:
            refresh = (
                f"; refresh_reset_pool {1e3 * result['refresh_s_median']:.2f} ms "
                f"(compile {result['refresh_compile_s']:.1f} s)"
            )
        print(
            f"{args.env} {setting.name}: {result['env_steps_per_s_median']:,.0f} env steps/s "
            f"(median; best {result['env_steps_per_s_best']:,.0f}), "
            f"{result['ms_per_step_median']:.2f} ms/step, compile reset "
            f"{result['reset_compile_s']:.1f} s + rollout {result['rollout_compile_s']:.1f} s"
            f"{refresh}"
        )
    base = runs[0]["env_steps_per_s_median"]
    for run in runs:
        run["speed_vs_first"] = run["env_steps_per_s_median"] / base
    record = {
        "benchmark": "env_rollout",
        "env": args.env,
        "num_envs": args.num_envs,
        "steps": args.steps,
        "repeats": args.repeats,
        "delay": args.delay,
        "episode_length": args.episode_length,
        "reset_pool": args.reset_pool,
        "device": str(device.device_kind),
        "platform": device.platform,
        "cpu": platform.processor() or platform.machine(),
        "cpu_count": os.cpu_count(),
        # Other processes on a shared host skew CPU timings; record how busy it was.
        "loadavg_1m_before_after": [load_before[0], os.getloadavg()[0]],
        "jax": jax.__version__,
        "runs": runs,
    }
    out = args.out or os.path.join(
        os.path.dirname(__file__), "results", f"env_rollout_{device_tag}.json"
    )
    os.makedirs(os.path.dirname(out), exist_ok=True)
    with open(out, "w") as f:
        json.dump(record, f, indent=2)
    for setting, run in zip(settings[1:], runs[1:], strict=True):
        print(f"{setting.name}: {run['speed_vs_first']:.2f}x the speed of {settings[0].name}")
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
