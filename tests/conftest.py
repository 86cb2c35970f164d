"""Shared test setup: a persistent compilation cache outside the repo, a deadlock-free CPU pool.

XLA's multi-threaded Eigen pool on CPU was seen to wedge (all threads parked, load 0) in
`jax.jit(jax.vmap(trainer.train))` on this 2-core machine, once in a few runs; the same program
passes with `--xla_cpu_multi_thread_eigen=false`, which subprocesses started by tests inherit.
"""

import os

os.environ["XLA_FLAGS"] = (
    os.environ.get("XLA_FLAGS", "") + " --xla_cpu_multi_thread_eigen=false"
).strip()

import jax  # noqa: E402

_CACHE = os.environ.get("AMF_JAX_TEST_CACHE", os.path.expanduser("~/.cache/amf_jax/jax_cache"))
os.makedirs(_CACHE, exist_ok=True)
jax.config.update("jax_compilation_cache_dir", _CACHE)
jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)
jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
