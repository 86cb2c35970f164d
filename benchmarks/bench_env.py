"""Throughput of a vmapped random-action rollout of the delayed env (``amf_jax.envs``).

Measures, per solver setting, the compile times of the jitted reset, of the jitted
``lax.scan`` rollout and of ``refresh_reset_pool`` separately, the time of one refresh,
and the steady-state rollout time (best and median over ``--repeats`` timed calls after
one warm-up call) in env steps per second (num_envs * steps / seconds). Several solver
settings in one run give ratios measured in the same process.

    python benchmarks/bench_env.py --env hopper --num-envs 16 --steps 128 --solver 1/4 4/50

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

from amf_jax import envs


def _parse_solver(text: str) -> tuple[int, int]:
    iterations, ls_iterations = text.split("/")
    return int(iterations), int(ls_iterations)


def _make_rollout(env, steps: int):
    """Returns rollout(state, key) -> (state, sum of delayed rewards): random actions, [N]."""

    def rollout(state, key):
        def body(carry, key_t):
            state, total = carry
            num_envs = state.reward.shape[0]
            action = jax.random.uniform(key_t, (num_envs, env.action_size), minval=-1, maxval=1)
            state = jax.vmap(env.step)(state, action)
            return (state, total + state.reward), None

        (state, total), _ = jax.lax.scan(
            body, (state, jnp.zeros_like(state.reward)), jax.random.split(key, steps)
        )
        return state, total

    return rollout


def bench_one(args, iterations: int, ls_iterations: int) -> dict:
    """Compile and time one solver setting; returns a flat dict of numbers."""
    env = envs.make_env(
        args.env,
        delay=args.delay,
        episode_length=args.episode_length,
        solver_iterations=iterations,
        ls_iterations=ls_iterations,
    )
    key_reset, key_roll = jax.random.split(jax.random.PRNGKey(args.seed))
    keys = jax.random.split(key_reset, args.num_envs)
    reset = jax.jit(jax.vmap(env.reset))
    rollout = jax.jit(_make_rollout(env, args.steps))

    t0 = time.perf_counter()
    reset_exe = reset.lower(keys).compile()
    reset_compile_s = time.perf_counter() - t0
    state = jax.block_until_ready(reset_exe(keys))

    t0 = time.perf_counter()
    rollout_exe = rollout.lower(state, key_roll).compile()
    rollout_compile_s = time.perf_counter() - t0

    state, _ = jax.block_until_ready(rollout_exe(state, key_roll))  # warm-up
    times = []
    for key in jax.random.split(key_roll, args.repeats):
        t0 = time.perf_counter()
        state, _ = jax.block_until_ready(rollout_exe(state, key))
        times.append(time.perf_counter() - t0)
    refresh = jax.jit(functools.partial(envs.refresh_reset_pool, env))
    t0 = time.perf_counter()
    refresh_exe = refresh.lower(state, key_roll).compile()
    refresh_compile_s = time.perf_counter() - t0
    state = jax.block_until_ready(refresh_exe(state, key_roll))  # warm-up
    refresh_times = []
    for key in jax.random.split(key_roll, args.repeats):
        t0 = time.perf_counter()
        state = jax.block_until_ready(refresh_exe(state, key))
        refresh_times.append(time.perf_counter() - t0)
    env_steps = args.num_envs * args.steps
    return {
        "solver_iterations": iterations,
        "ls_iterations": ls_iterations,
        "reset_compile_s": reset_compile_s,
        "rollout_compile_s": rollout_compile_s,
        "rollout_s_best": min(times),
        "rollout_s_median": statistics.median(times),
        "env_steps_per_s_best": env_steps / min(times),
        "env_steps_per_s_median": env_steps / statistics.median(times),
        "ms_per_step_median": 1e3 * statistics.median(times) / args.steps,
        "refresh_compile_s": refresh_compile_s,
        "refresh_s_median": statistics.median(refresh_times),
    }


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--env", default="hopper", choices=envs.ENV_NAMES)
    parser.add_argument("--num-envs", type=int, default=16)
    parser.add_argument("--steps", type=int, default=128, help="scan length of one rollout")
    parser.add_argument("--repeats", type=int, default=5, help="timed rollouts per setting")
    parser.add_argument("--delay", type=int, default=40)
    parser.add_argument("--episode-length", type=int, default=1000)
    parser.add_argument(
        "--solver", nargs="+", default=["1/4", "4/50"], help="iterations/ls_iterations, e.g. 1/4"
    )
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", default=None, help="JSON path (default: results/...)")
    args = parser.parse_args()

    device = jax.devices()[0]
    device_tag = device.platform if device.platform == "cpu" else device.device_kind
    device_tag = device_tag.lower().replace(" ", "_")
    runs = []
    for text in args.solver:
        result = bench_one(args, *_parse_solver(text))
        runs.append(result)
        print(
            f"{args.env} solver {text}: {result['env_steps_per_s_median']:,.0f} env steps/s "
            f"(median; best {result['env_steps_per_s_best']:,.0f}), "
            f"{result['ms_per_step_median']:.2f} ms/step, compile reset "
            f"{result['reset_compile_s']:.1f} s + rollout {result['rollout_compile_s']:.1f} s; "
            f"refresh_reset_pool {1e3 * result['refresh_s_median']:.2f} ms "
            f"(compile {result['refresh_compile_s']:.1f} s)"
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
        "device": str(device.device_kind),
        "platform": device.platform,
        "cpu": platform.processor() or platform.machine(),
        "cpu_count": os.cpu_count(),
        "jax": jax.__version__,
        "runs": runs,
    }
    out = args.out or os.path.join(
        os.path.dirname(__file__), "results", f"env_rollout_{device_tag}.json"
    )
    os.makedirs(os.path.dirname(out), exist_ok=True)
    with open(out, "w") as f:
        json.dump(record, f, indent=2)
    for run in runs[1:]:
        print(
            f"solver {runs[0]['solver_iterations']}/{runs[0]['ls_iterations']} is "
            f"{1 / run['speed_vs_first']:.2f}x the speed of "
            f"{run['solver_iterations']}/{run['ls_iterations']}"
        )
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
