"""CPU seconds a start spends tracing and lowering, before XLA (or the cache) compiles.

    python benchmarks/bench_trace.py env=hopper method=amf preset=smoke [--chunk 8]

Times, in this process, `make_trainer` (which infers the env's shapes), the lowering of the
jitted `init` and the lowering of the chunk program the CLI compiles (`runner`), as process
CPU time. A warm start with a filled compilation cache pays these and little else. Run it in
a few fresh processes, alternating with the code it is compared against: one process's
figures move by a second on a shared machine. Prints one line; writes nothing.
"""

import argparse
import time

import jax

from amf_jax import runner
from amf_jax import train as train_mod
from amf_jax import trainer as trainer_lib


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("overrides", nargs="*", default=["env=hopper", "method=amf"])
    parser.add_argument("--chunk", type=int, default=8, help="iterations the program holds")
    args = parser.parse_args()
    cfg = train_mod.load_config(["preset=smoke", *args.overrides])
    t0 = time.process_time()
    trainer = trainer_lib.make_trainer(cfg)
    t1 = time.process_time()
    init, keys = runner.seeds_init(trainer)
    jax.jit(init).lower(keys)
    t2 = time.process_time()
    state = jax.eval_shape(init, keys)
    t3 = time.process_time()
    jax.jit(runner.make_chunk_program(trainer, args.chunk)).lower(state, args.chunk)
    t4 = time.process_time()
    print(
        f"{' '.join(args.overrides)}: make_trainer {t1 - t0:.2f} s, init {t2 - t1:.2f} s, "
        f"chunk program {t4 - t3:.2f} s (CPU s, trace + lower)"
    )


if __name__ == "__main__":
    main()
