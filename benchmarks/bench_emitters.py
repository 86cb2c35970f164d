"""XLA:CPU's two fusion emitters, with and without XLA's optimisations: what a smoke AMF iteration
costs to trace, compile and run (the test suite's compile settings, docs/testing.md).

    python benchmarks/bench_emitters.py --repeats 2 --out benchmarks/results/emitters_cpu.json

Each setting runs in a fresh process, one after the other (`--repeats` rounds of all settings,
medians reported), without a persistent cache: the trainer's init (traced, compiled and run),
then its iteration traced and compiled, then four iterations run. Emitters `default` are XLA's
(the CLI's), `older` is `--xla_cpu_use_fusion_emitters=false`; `optimised: false` is
`jax_disable_most_optimizations`. `leaves_differing` counts the leaves of the state and metrics
after four iterations that differ from the default emitters' at the same optimisation setting.
"""

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

EMITTERS = {"default": "", "older": "--xla_cpu_use_fusion_emitters=false"}

PROBE = """
import json, sys, time
import jax, numpy as np
jax.config.update("jax_disable_most_optimizations", sys.argv[2] == "0")
from amf_jax import train, trainer as trainer_lib
overrides = [f"env={sys.argv[1]}", "method=amf", "preset=smoke", "env.episode_length=50"]
cfg = train.load_config(overrides)
trainer = trainer_lib.make_trainer(cfg)
t0 = time.perf_counter()
state = jax.block_until_ready(jax.jit(trainer.init)(jax.random.PRNGKey(0)))
t1 = time.perf_counter()
step = jax.jit(trainer.iteration).lower(state).compile()
t2 = time.perf_counter()
metrics = []
for _ in range(4):
    state, m = step(state)
    metrics.append(m)
jax.block_until_ready(state)
t3 = time.perf_counter()
np.savez(sys.argv[3], *[np.asarray(x) for x in jax.tree.leaves((state, metrics))])
times = {"init_s": t1 - t0, "iteration_trace_compile_s": t2 - t1, "four_iterations_s": t3 - t2}
print(json.dumps(times))
"""


def measure(env: str, optimised: bool, emitters: str, out: Path) -> dict:
    environ = {**os.environ, "AMF_JAX_COMPILATION_CACHE": "0"}
    environ.pop("JAX_COMPILATION_CACHE_DIR", None)
    environ["XLA_FLAGS"] = EMITTERS[emitters]
    cmd = [sys.executable, "-c", PROBE, env, str(int(optimised)), str(out)]
    proc = subprocess.run(cmd, env=environ, capture_output=True, text=True, check=False)
    if proc.returncode != 0:
        raise SystemExit(proc.stderr[-3000:])
    return json.loads(proc.stdout.strip().splitlines()[-1])


def differing(a: Path, b: Path) -> tuple[int, int]:
    """(leaves, leaves that differ) of two saved states and metrics."""
    x, y = np.load(a), np.load(b)
    return len(x.files), sum(not np.array_equal(x[k], y[k], equal_nan=True) for k in x.files)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--envs", nargs="*", default=["toy", "hopper"])
    parser.add_argument("--repeats", type=int, default=1)
    parser.add_argument("--out", help="JSON file")
    args = parser.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="bench_emitters_"))
    settings = [
        (env, optimised, emitters)
        for env in args.envs
        for optimised in (True, False)
        for emitters in EMITTERS
    ]
    times = {setting: [] for setting in settings}
    for _ in range(args.repeats):
        for setting in settings:
            times[setting].append(measure(*setting, tmp / ("_".join(map(str, setting)) + ".npz")))
            print(json.dumps([*setting, times[setting][-1]]), flush=True)
    rows = []
    for env, optimised, emitters in settings:
        row = {"env": env, "optimised": optimised, "emitters": emitters}
        runs = times[(env, optimised, emitters)]
        row.update({k: statistics.median(r[k] for r in runs) for k in runs[0]})
        base, leaves = (tmp / f"{env}_{optimised}_{e}.npz" for e in ("default", emitters))
        row["leaves"], row["leaves_differing"] = differing(base, leaves)
        rows.append(row)
    result = {
        "command": "python benchmarks/bench_emitters.py " + " ".join(sys.argv[1:]),
        "config": "method=amf preset=smoke env.episode_length=50",
        "repeats": args.repeats,
        "rows": rows,
    }
    if args.out:
        Path(args.out).write_text(json.dumps(result, indent=1) + "\n")


if __name__ == "__main__":
    main()
