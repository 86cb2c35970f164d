"""Shared test setup: a persistent compilation cache outside the repo (AMF_JAX_TEST_CACHE)."""

import os

import jax

_CACHE = os.environ.get("AMF_JAX_TEST_CACHE", os.path.expanduser("~/.cache/amf_jax/jax_cache"))
os.makedirs(_CACHE, exist_ok=True)
jax.config.update("jax_compilation_cache_dir", _CACHE)
jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)
jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
