"""Compile time and steady-state run time of one jitted `model_update.update` (the model phase).

Defaults are the paper's sizes (App. D): K = 2 models, each with its own batch of L' = 2048,
N' = 4 epochs of minibatches of 64 (128 steps per model), Hopper-sized input I = 11 + 3 and
output O = 11. Both optimisers are timed: the trust-region step (the default) and Adam, and
trust-region variants named `trust_region:<line_search>[:fisher<n>]` (DynamicsConfig's
`line_search` and `fisher_every`), e.g. `--optimizers trust_region:parallel
trust_region:sequential trust_region:sequential:fisher5`.

    python benchmarks/bench_model_update.py                # CPU -> results/model_update_cpu.json
    python benchmarks/bench_model_update.py --seeds 10     # 10 seeds vmapped in one program

Run from the repository root with amf_jax importable (`pip install -e .` or `PYTHONPATH=.`).
Compile time is `jit(...).lower(...).compile()` (no persistent compilation cache is set up
here); run time is the median over `--repeats` calls of the compiled function on fresh data,
each followed by `block_until_ready`.
"""

import argparse
import dataclasses
import json
import os
import platform
import statistics
import time

import jax
import jax.numpy as jnp

from amf_jax import config as config_lib
from amf_jax import dynamics, model_update


def _parse() -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--num-models", type=int, default=2)
    parser.add_argument("--batch-size", type=int, default=2048)
    parser.add_argument("--minibatch-size", type=int, default=64)
    parser.add_argument("--epochs", type=int, default=4)
    parser.add_argument("--in-size", type=int, default=14, help="Hopper: 11 obs + 3 actions")
    parser.add_argument("--out-size", type=int, default=11)
    parser.add_argument("--seeds", type=int, default=1, help="seeds vmapped in one program")
    parser.add_argument(
        "--optimizers",
        nargs="+",
        default=["trust_region", "adam"],
        help="adam | trust_region[:auto|parallel|sequential][:fisher<n>]",
    )
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--out", default=None, help="JSON path (default: per platform)")
    return parser.parse_args()


def _inputs(key, cfg: config_lib.DynamicsConfig, in_size: int, out_size: int):
    key_init, key_w, key_x, key_n = jax.random.split(key, 4)
    params = dynamics.init(key_init, in_size, out_size, cfg)
    w = jax.random.normal(key_w, (in_size, out_size)) / jnp.sqrt(in_size)
    x = jax.random.normal(key_x, (cfg.num_models, cfg.batch_size, in_size))
    y = jnp.sin(x @ w) + 0.1 * jax.random.normal(key_n, x.shape[:2] + (out_size,))
    q = jnp.full((cfg.num_models,), 1.0 / cfg.num_models)
    return params, q, x, y


def _variant(base: config_lib.DynamicsConfig, name: str) -> config_lib.DynamicsConfig:
    """`adam`, or `trust_region[:<line_search>][:fisher<n>]`."""
    optimizer, *options = name.split(":")
    cfg = dataclasses.replace(base, optimizer=optimizer)
    for option in options:
        if option.startswith("fisher"):
            cfg = dataclasses.replace(cfg, fisher_every=int(option[len("fisher") :]))
        else:
            cfg = dataclasses.replace(cfg, line_search=option)
    return cfg


def _bench(cfg: config_lib.DynamicsConfig, args: argparse.Namespace) -> dict:
    def make(key):
        key_data, key_update = jax.random.split(key)
        params, q, x, y = _inputs(key_data, cfg, args.in_size, args.out_size)
        # schedule="phase"'s fresh EM batch: model 0's batch rolled by half (same distribution)
        em = (jnp.roll(x[0], cfg.batch_size // 2, axis=0), jnp.roll(y[0], cfg.batch_size // 2, 0))
        return params, q, x, y, key_update, em

    def fn(params, q, x, y, key, em):
        return model_update.update(params, q, x, y, key, cfg, em_batch=em)

    if args.seeds > 1:
        fn = jax.vmap(fn)
        make = jax.vmap(make)

    def draw(i):
        key = jax.random.PRNGKey(i)
        if args.seeds > 1:
            key = jax.random.split(key, args.seeds)
        return jax.block_until_ready(jax.jit(make)(key))

    inputs = draw(0)
    t0 = time.perf_counter()
    lowered = jax.jit(fn).lower(*inputs)
    t1 = time.perf_counter()
    compiled = lowered.compile()
    t2 = time.perf_counter()
    out = jax.block_until_ready(compiled(*inputs))  # first call, not counted

    times, cpu_times = [], []
    for i in range(args.repeats):
        inputs = draw(i + 1)
        start, cpu_start = time.perf_counter(), time.process_time()
        out = jax.block_until_ready(compiled(*inputs))
        times.append(time.perf_counter() - start)
        cpu_times.append(time.process_time() - cpu_start)
    metrics = {k: jnp.mean(v).item() for k, v in out[2].items() if k != "model/q"}
    steps = cfg.epochs * cfg.batch_size // cfg.minibatch_size
    median = statistics.median(times)
    return {
        "trace_lower_s": t1 - t0,
        "compile_s": t2 - t1,
        "run_median_s": median,
        "run_min_s": min(times),
        "run_max_s": max(times),
        "run_times_s": times,
        # CPU time of this process: less inflated than wall time by other processes' load
        "run_cpu_median_s": statistics.median(cpu_times),
        "steps_per_phase": steps,
        "median_ms_per_step": 1e3 * median / steps,
        "last_metrics": metrics,
        "line_search": cfg.line_search,
        "fisher_every": cfg.fisher_every,
    }


def main() -> None:
    args = _parse()
    device = jax.devices()[0]
    base = config_lib.DynamicsConfig(
        num_models=args.num_models,
        batch_size=args.batch_size,
        minibatch_size=args.minibatch_size,
        epochs=args.epochs,
    )
    load_start = os.getloadavg()
    results = {}
    for name in args.optimizers:
        cfg = _variant(base, name)
        results[name] = _bench(cfg, args)
        r = results[name]
        print(
            f"{name:>12}: compile {r['compile_s']:.2f} s (+ trace {r['trace_lower_s']:.2f} s), "
            f"run median {1e3 * r['run_median_s']:.1f} ms "
            f"({r['median_ms_per_step']:.3f} ms/step, min {1e3 * r['run_min_s']:.1f} ms, "
            f"cpu median {1e3 * r['run_cpu_median_s']:.1f} ms)"
        )
    report = {
        "benchmark": "model_update.update (one model phase)",
        "jax_version": jax.__version__,
        "platform": device.platform,
        "device": device.device_kind,
        "cpu_count": os.cpu_count(),
        "machine": platform.machine(),
        "sizes": {
            "num_models": args.num_models,
            "batch_size": args.batch_size,
            "minibatch_size": args.minibatch_size,
            "epochs": args.epochs,
            "in_size": args.in_size,
            "out_size": args.out_size,
            "hidden": list(base.hidden),
            "seeds": args.seeds,
        },
        "config": dataclasses.asdict(base),
        "repeats": args.repeats,
        # Other processes on the host inflate CPU timings; the load average says how much.
        "load_average_1m": {"start": load_start[0], "end": os.getloadavg()[0]},
        "results": results,
    }
    out = args.out or os.path.join(
        os.path.dirname(__file__), "results", f"model_update_{device.platform}.json"
    )
    os.makedirs(os.path.dirname(out), exist_ok=True)
    with open(out, "w") as f:
        json.dump(report, f, indent=2)
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
