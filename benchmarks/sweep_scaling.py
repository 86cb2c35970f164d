"""How a sweep's cost grows with its lanes (variants x seeds in one program), issue 19.

    python benchmarks/sweep_scaling.py --lanes 10 40 100 \
        --out benchmarks/results/sweep_scaling_gpu.json
    python benchmarks/sweep_scaling.py --lanes 2 4 --seeds 2 --preset smoke \
        --override replay_capacity=1100000 --out benchmarks/results/sweep_scaling_cpu.json

Hopper AMF (`preset=paper` unless --preset), L lanes = L/seeds variants of env.beta (a log grid
from 0.02 down) x --seeds seeds, built by amf_jax.sweep exactly as `python -m amf_jax.train -m
env.beta=...` builds them. Each L runs in a fresh subprocess (so the peak device memory is its
own). The CLI's chunk program (runner.make_chunk_program over the lanes) and each phase alone
(model phase, rollout, PPO + meta = trainer.phases, over the same lanes, the state donated as
the chunk program donates it) are traced, then compiled on threads at once (`compile_s`:
tracing and compiling them; `trace_s`: building the lanes and running their init). The
replay warm-up (`warmup_batches` = --iters here: the phases' cost does not depend on how full
the buffer is) and one chunk of --iters training iterations run untimed; then --repeats chunks
are timed, and each phase --repeats times (medians). --no-phases skips the split (three
compiles fewer).

Per L the JSON holds: seconds per iteration (median chunk / iters), env steps/s over all lanes,
the phases' seconds, compile seconds, peak device memory (`memory_stats()["peak_bytes_in_use"]`
where the backend has it; the CPU has not), and the compiled chunk's `memory_analysis()`:
argument, output, alias (donated) and temp bytes against the replay buffers' bytes. A temp
size below one lane's buffer means no buffer is copied per iteration; alias = argument means
the whole state, buffers included, is updated in place; `chunk_replay_shaped_copies` counts
the `copy` instructions of replay-buffer shape in the optimised program. On the CPU, XLA's
default copy insertion copies the replay fields that the model phase reads (twice per
iteration); `--xla-flags= --xla-flags=--xla_cpu_copy_insertion_use_region_analysis=true`
compares with the flag that avoids it, in one command (on a GPU: the `xla_gpu_` flag).
"""

import argparse
import concurrent.futures
import json
import os
import re
import statistics
import subprocess
import sys
import time
from pathlib import Path

BETAS = (0.02, 0.01, 0.005, 0.002, 0.001, 5e-4, 2e-4, 1e-4, 5e-5, 2e-5, 1e-5, 5e-6)


def _beta_grid(n: int) -> list[float]:
    """n values of env.beta: the log grid above, then finer halvings if n is larger."""
    out = list(BETAS[:n])
    while len(out) < n:
        out.append(out[-1] / 2)
    return out


def _timed(fn, repeats: int) -> float:
    import jax

    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        jax.block_until_ready(fn())
        times.append(time.perf_counter() - t)
    return statistics.median(times)


def _memory(compiled) -> dict:
    try:
        m = compiled.memory_analysis()
    except Exception as err:  # not every backend implements it
        return {"error": repr(err)}
    names = ("argument_size_in_bytes", "output_size_in_bytes", "alias_size_in_bytes")
    names += ("temp_size_in_bytes", "generated_code_size_in_bytes")
    return {n: int(getattr(m, n)) for n in names if hasattr(m, n)}


def _compile_all(lanes, state, iters: int, phases: bool) -> tuple[dict, float]:
    """The chunk program of the CLI (lanes.Lanes.program: runner.make_chunk_program over
    the lanes) and, with `phases`, each phase alone, all with the state donated; traced one after
    another, then compiled on threads at once (XLA compiles outside the GIL).
    -> ({name: compiled}, seconds of tracing and compiling them)."""
    import jax
    import numpy as np

    t = time.perf_counter()
    keys = np.asarray(lanes.keys)
    program = jax.jit(lanes.program(iters), donate_argnums=0)
    lowered = {"chunk": program.lower(state, np.int32(iters), lanes.values)}
    if phases:
        for name in ("model", "rollout"):
            lowered[name] = jax.jit(lanes.phase(name), donate_argnums=0).lower(state, keys)
        traj = jax.eval_shape(lanes.phase("rollout"), state, keys)[1]
        learn = jax.jit(lanes.phase("learn"), donate_argnums=0)
        lowered["ppo_meta"] = learn.lower(state, traj, keys)
    with concurrent.futures.ThreadPoolExecutor(len(lowered)) as pool:
        compiled = dict(
            zip(lowered, pool.map(lambda low: low.compile(), lowered.values()), strict=True)
        )
    return compiled, time.perf_counter() - t


def _replay_copies(compiled, replay) -> dict:
    """Copies of replay-buffer-shaped arrays in the optimised program: {shape: count}. Zero
    means the buffers are carried and written in place (scatter / dynamic-update-slice on the
    donated input), not copied per iteration."""
    import jax

    text = compiled.as_text()
    out = {}
    for leaf in jax.tree.leaves(replay):
        if leaf.ndim < 2:
            continue
        shape = f"{leaf.dtype.name.replace('float', 'f')}[{','.join(map(str, leaf.shape))}]"
        hits = re.findall(rf"= {re.escape(shape)}{{[0-9,]*}} copy(?:-start)?\(", text)
        out[shape] = len(hits)
    return out


def _phase_times(compiled: dict, keys, state, repeats: int) -> dict:
    """Seconds of each phase over the lanes (median of `repeats`), the state donated and
    passed on from phase to phase as the iteration does."""
    holder = {"state": state}

    def model():
        holder["state"], m = compiled["model"](holder["state"], keys)
        return m

    def rollout():
        holder["state"], holder["traj"] = compiled["rollout"](holder["state"], keys)
        return holder["traj"].reward

    def ppo_meta():
        holder["state"], m = compiled["ppo_meta"](holder["state"], holder["traj"], keys)
        return m

    for fn in (model, rollout, ppo_meta):  # a first run of each, untimed
        fn()
    return {fn.__name__: _timed(fn, repeats) for fn in (model, rollout, ppo_meta)}


def measure(lanes_n: int, seeds: int, preset: str, overrides: list[str], iters: int, args):
    """One L, in this process. -> the JSON record."""
    import jax
    import numpy as np

    from amf_jax import lanes as lanes_lib
    from amf_jax import sweep

    if lanes_n % seeds:
        raise SystemExit(f"--lanes {lanes_n} is not a multiple of --seeds {seeds}")
    betas = ",".join(repr(b) for b in _beta_grid(lanes_n // seeds))
    argv = ["-m", "env=hopper", "method=amf", f"preset={preset}", f"num_seeds={seeds}"]
    argv += [f"warmup_batches={iters}", f"env.beta={betas}", "run_dir=/tmp/sweep_scaling"]
    plan = sweep.plan([*argv, *overrides])
    cfg = plan.configs[0]
    t0 = time.perf_counter()
    lanes = lanes_lib.make_lanes(plan.configs, ["env.beta"])
    state = jax.jit(lanes.init)(lanes.keys)
    replay = jax.eval_shape(lambda s: s.replay, state)
    replay_bytes = sum(x.size * x.dtype.itemsize for x in jax.tree.leaves(replay)) // lanes_n
    compiled, compile_s = _compile_all(lanes, state, iters, not args.no_phases)
    trace_s = time.perf_counter() - t0 - compile_s
    chunk = lambda s, n: compiled["chunk"](s, n, lanes.values)  # noqa: E731
    state, _ = chunk(state, np.int32(iters))  # the replay warm-up (warmup_batches = iters)
    state, _ = jax.block_until_ready(chunk(state, np.int32(iters)))  # untimed first chunk
    holder = {"state": state}

    def run_chunk():
        holder["state"], m = chunk(holder["state"], np.int32(iters))
        return m

    chunk_s = _timed(run_chunk, args.repeats)
    phases = {}
    if not args.no_phases:
        phases = _phase_times(compiled, np.asarray(lanes.keys), holder["state"], args.repeats)
    device = jax.devices()[0]
    stats = device.memory_stats() if hasattr(device, "memory_stats") else None
    iteration_s = chunk_s / iters
    return {
        "device": str(device.device_kind),
        "platform": device.platform,
        "jax": jax.__version__,
        "lanes": lanes_n,
        "variants": lanes_n // seeds,
        "seeds": seeds,
        "env.beta": _beta_grid(lanes_n // seeds),
        "batch_size": cfg.batch_size,
        "iteration_s": iteration_s,
        "env_steps_per_s_all_lanes": lanes_n * cfg.batch_size / iteration_s,
        "phases_s": phases,
        "trace_s": trace_s,
        "compile_s": compile_s,
        "peak_bytes_in_use": (stats or {}).get("peak_bytes_in_use"),
        "chunk_memory_analysis": _memory(compiled["chunk"]),
        "chunk_replay_shaped_copies": _replay_copies(compiled["chunk"], replay),
        "replay_bytes_per_lane": replay_bytes,
        "replay_bytes_all_lanes": replay_bytes * lanes_n,
    }


def _write(results: list, args, argv) -> dict:
    """The JSON record of the L measured so far (written after each L, so a command stopped
    at its limit keeps what it measured). -> the summary."""
    ok = [r for r in results if "iteration_s" in r]
    summary = {}
    for flags in {r["xla_flags"] for r in ok}:
        same = [r for r in ok if r["xla_flags"] == flags]
        if len(same) >= 2:  # per XLA_FLAGS setting: largest L against the smallest
            summary[flags or "default"] = {
                "time_ratio_largest_vs_smallest": same[-1]["iteration_s"] / same[0]["iteration_s"],
                "lanes_ratio": same[-1]["lanes"] / same[0]["lanes"],
            }
    record = {
        "command": "python " + " ".join([sys.argv[0], *(argv or sys.argv[1:])]),
        "device": ok[0]["device"] if ok else None,
        "platform": ok[0]["platform"] if ok else None,
        "jax": ok[0]["jax"] if ok else None,
        "env": "hopper",
        "method": "amf",
        "preset": args.preset,
        "overrides": args.override,
        "iters_per_chunk": args.iters,
        "repeats": args.repeats,
        "results": results,
        "summary": summary,
    }
    if args.out:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(json.dumps(record, indent=1) + "\n")
    return summary


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--lanes", type=int, nargs="+", default=[10, 40, 100])
    parser.add_argument("--seeds", type=int, default=10, help="seeds per variant")
    parser.add_argument("--preset", default="paper")
    parser.add_argument("--override", nargs="*", default=[], help="more config overrides")
    parser.add_argument("--iters", type=int, default=3, help="training iterations per chunk")
    parser.add_argument("--repeats", type=int, default=3, help="timed chunks (median)")
    parser.add_argument("--no-phases", action="store_true", help="skip the phase split")
    parser.add_argument(
        "--xla-flags",
        action="append",
        default=None,
        help="repeatable, `--xla-flags=FLAGS`: run each L once per given XLA_FLAGS value, in "
        "the same command (default: once, the environment's)",
    )
    parser.add_argument("--out", default="")
    parser.add_argument("--one", action="store_true", help=argparse.SUPPRESS)  # a child run
    args = parser.parse_args(argv)
    if args.one:
        record = measure(args.lanes[0], args.seeds, args.preset, args.override, args.iters, args)
        print("RESULT " + json.dumps(record), flush=True)
        return 0
    results = []
    settings = [None] if args.xla_flags is None else args.xla_flags
    for n, flags in ((n, f) for n in args.lanes for f in settings):
        env = dict(os.environ) if flags is None else {**os.environ, "XLA_FLAGS": flags}
        cmd = [sys.executable, __file__, "--one", "--lanes", str(n), "--seeds", str(args.seeds)]
        cmd += ["--preset", args.preset, "--iters", str(args.iters)]
        cmd += ["--repeats", str(args.repeats), "--override", *args.override]
        cmd += ["--no-phases"] if args.no_phases else []
        t = time.perf_counter()
        proc = subprocess.run(cmd, capture_output=True, text=True, env=env)
        lines = [ln for ln in proc.stdout.splitlines() if ln.startswith("RESULT ")]
        if proc.returncode or not lines:
            print(proc.stderr[-3000:], file=sys.stderr)
            results.append({"lanes": n, "error": proc.stderr.strip().splitlines()[-1:]})
        else:
            record = json.loads(lines[-1][len("RESULT ") :])
            record["wall_s"] = time.perf_counter() - t
            record["xla_flags"] = env.get("XLA_FLAGS", "")
            results.append(record)
            split = "  ".join(f"{k} {v * 1e3:.1f} ms" for k, v in record["phases_s"].items())
            print(
                f"L={n:4d} XLA_FLAGS={record['xla_flags']!r}  "
                f"{record['iteration_s'] * 1e3:8.1f} ms/it  "
                f"{record['env_steps_per_s_all_lanes']:9.0f} env steps/s  {split}  compile "
                f"{record['compile_s']:.0f} s  peak {record['peak_bytes_in_use']}  temp "
                f"{record['chunk_memory_analysis'].get('temp_size_in_bytes')}  replay "
                f"{record['replay_bytes_all_lanes']}",
                flush=True,
            )
        summary = _write(results, args, argv)  # after each L: a command stopped later keeps it
    print(json.dumps(summary))
    return 0


if __name__ == "__main__":
    sys.exit(main())
