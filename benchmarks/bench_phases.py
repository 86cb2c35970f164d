"""Time one training iteration split by phase (model, rollout, PPO + meta), plus compile times.

    python benchmarks/bench_phases.py env=hopper method=amf preset=paper [--repeats 5]

Each phase is jitted on its own and timed after a warm-up call (median of --repeats, with
`block_until_ready`; wall time, and this process's CPU time, which other processes on a shared
machine inflate less); `iteration` is the whole fused iteration as the trainer runs it. The
state is taken past the replay warm-up first, so the model phase sees a filled buffer. Writes
JSON to benchmarks/results/phases_<env>_<method>_<device>.json.
"""

import argparse
import json
import os
import statistics
import time
from pathlib import Path

import jax

from amf_jax import train as train_mod
from amf_jax import trainer as trainer_lib


def _time(fn, *args, repeats):
    t0 = time.perf_counter()
    compiled = jax.jit(fn).lower(*args).compile()
    compile_s = time.perf_counter() - t0
    out = jax.block_until_ready(compiled(*args))
    times, cpu = [], []
    for _ in range(repeats):
        t, c = time.perf_counter(), time.process_time()
        out = jax.block_until_ready(compiled(*args))
        times.append(time.perf_counter() - t)
        cpu.append(time.process_time() - c)
    return out, compile_s, statistics.median(times), statistics.median(cpu)


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("overrides", nargs="*")
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--out", default="benchmarks/results")
    args = parser.parse_args()
    cfg = train_mod.load_config(args.overrides)
    trainer = trainer_lib.make_trainer(cfg)
    key = jax.random.PRNGKey(0)
    state = jax.jit(trainer.init)(key)
    # Fill the replay buffer past the warm-up with rollouts (no learning).
    roll = jax.jit(trainer.phases.rollout)
    for i in range(max(cfg.warmup_batches, 1)):
        state, _ = roll(state, jax.random.fold_in(key, i))
    state = state._replace(iteration=state.iteration + cfg.warmup_batches)
    k_m, k_r, k_l = jax.random.split(key, 3)
    results = {}
    _, c, t, u = _time(trainer.phases.model, state, k_m, repeats=args.repeats)
    results["model"] = {"compile_s": c, "run_s": t, "cpu_s": u}
    (s2, traj), c, t, u = _time(trainer.phases.rollout, state, k_r, repeats=args.repeats)
    results["rollout"] = {"compile_s": c, "run_s": t, "cpu_s": u}
    _, c, t, u = _time(trainer.phases.learn, s2, traj, k_l, repeats=args.repeats)
    results["ppo_meta"] = {"compile_s": c, "run_s": t, "cpu_s": u}
    _, c, t, u = _time(trainer.iteration, state, repeats=args.repeats)
    results["iteration"] = {
        "compile_s": c,
        "run_s": t,
        "cpu_s": u,
        "env_steps_per_s": cfg.batch_size / t,
    }
    device = jax.devices()[0]
    record = {
        "overrides": args.overrides,
        "batch_size": cfg.batch_size,
        "num_envs": cfg.num_envs,
        "num_models": cfg.method.num_models,
        "jax": jax.__version__,
        "device": device.device_kind,
        "platform": device.platform,
        "phases": results,
        "loadavg": os.getloadavg(),
    }
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    name = f"phases_{cfg.env.name}_{cfg.method.name}_{device.platform}.json"
    (out / name).write_text(json.dumps(record, indent=2))
    print(f"{'phase':10s} {'compile_s':>10s} {'run_ms':>10s} {'cpu_ms':>10s}")
    for phase, r in results.items():
        print(
            f"{phase:10s} {r['compile_s']:10.1f} {1e3 * r['run_s']:10.1f} {1e3 * r['cpu_s']:10.1f}"
        )
    print(f"iteration: {results['iteration']['env_steps_per_s']:.0f} env steps/s on {device}")


if __name__ == "__main__":
    main()
