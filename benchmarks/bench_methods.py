"""Compile time and env steps/s of one training iteration per method (the relative cost of the
baselines), `preset=paper` delayed Hopper by default.

    python benchmarks/bench_methods.py [--methods ppo amf ...] [--repeats 3] [--seeds N] [k=v ...]

For each method: build the trainer, compile the jitted `iteration` (ahead of time, timed), run
the replay warm-up iteration(s) and one untimed training iteration, then time `--repeats`
training iterations (median, `block_until_ready`). env steps/s = batch size / median
iteration time (model phase + rollout + intrinsic reward + PPO with the meta-step). The warm-up
is shortened to `warmup_batches=1` (override it back if you like): it changes only how full the
replay buffer is, not the cost of an iteration at a fixed batch size. One process, methods in
sequence, so the numbers compare with each other on the same machine. `--seeds N` vmaps init and
iteration over N seeds as the CLI's `num_seeds` does (the warm-up predicate from outside the
vmap; a `lax.cond` on a per-seed value inside runs both of its branches); env steps/s then
counts all N seeds' steps. Writes JSON to
benchmarks/results/methods_<device>.json.
"""

import argparse
import json
import platform
import statistics
import time
from pathlib import Path

import jax

from amf_jax import config as config_lib
from amf_jax import runner
from amf_jax import train as train_mod
from amf_jax import trainer as trainer_lib

METHODS = list(config_lib.METHODS)  # every registered method


def bench(method: str, overrides: list[str], repeats: int, seeds: int = 1) -> dict:
    cfg = train_mod.load_config([f"method={method}", *overrides])
    trainer = trainer_lib.make_trainer(cfg)
    init, iteration = trainer.init, trainer.iteration
    key = jax.random.PRNGKey(0)
    if seeds > 1:
        init, iteration = jax.vmap(init), runner.seeds_iteration(trainer)
        key = jax.random.split(key, seeds)

    state = jax.jit(init)(key)
    t0 = time.perf_counter()
    step = jax.jit(iteration).lower(state).compile()
    compile_s = time.perf_counter() - t0
    for _ in range(cfg.warmup_batches + 1):  # warm-up and one untimed training iteration
        state, _ = jax.block_until_ready(step(state))
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        state, metrics = jax.block_until_ready(step(state))
        times.append(time.perf_counter() - t)
    iteration_s = statistics.median(times)
    return {
        "compile_s": round(compile_s, 2),
        "iteration_s": round(iteration_s, 4),
        "env_steps_per_s": round(seeds * cfg.batch_size / iteration_s, 1),
        "batch_size": cfg.batch_size,
        "seeds": seeds,
        "iteration_times_s": [round(x, 4) for x in times],
        "intrinsic_reward_mean": float(jax.numpy.mean(metrics["intrinsic/reward_mean"])),
    }


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("overrides", nargs="*")
    parser.add_argument("--methods", nargs="+", default=METHODS)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--seeds", type=int, default=1, help="vmap over this many seeds")
    parser.add_argument("--out", default="benchmarks/results")
    args = parser.parse_args()
    overrides = ["env=hopper", "preset=paper", "warmup_batches=1", *args.overrides]
    device = jax.devices()[0]
    results = {}
    for method in args.methods:
        results[method] = bench(method, overrides, args.repeats, args.seeds)
        r = results[method]
        print(
            f"{method:>13}: compile {r['compile_s']:7.1f} s   iteration {r['iteration_s']:7.3f} s"
            f"   {r['env_steps_per_s']:8.1f} env steps/s",
            flush=True,
        )
    out = {
        "overrides": overrides,
        "repeats": args.repeats,
        "seeds": args.seeds,
        "device": str(device.device_kind),
        "platform": device.platform,
        "host": platform.processor() or platform.machine(),
        "jax": jax.__version__,
        "methods": results,
    }
    path = Path(args.out) / f"methods_{device.platform}.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(out, indent=2))
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
