"""JAX's persistent compilation cache for the CLI: a second start of a program it has compiled
before loads the executable from disk instead of compiling it again.

The cache lives in `$XDG_CACHE_HOME/amf_jax/jax_cache` (default `~/.cache/amf_jax/jax_cache`),
at most `MAX_BYTES` (JAX evicts the least recently used entries beyond it). A cache folder
JAX already has (`JAX_COMPILATION_CACHE_DIR`, or `jax.config` set by a notebook or the tests)
is kept as it is; `AMF_JAX_COMPILATION_CACHE=0` turns the cache off.
"""

import os
from pathlib import Path

import jax

OFF_ENV = "AMF_JAX_COMPILATION_CACHE"  # "0": no persistent cache
MAX_BYTES = 4 * 2**30


def default_dir(environ=os.environ) -> Path:
    """The user's cache folder for compiled programs."""
    base = environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "amf_jax" / "jax_cache"


def enable(environ=os.environ) -> str | None:
    """Turn the persistent cache on in `default_dir` unless JAX has a cache folder already or
    the user opted out. Call it before the first compile. Returns the folder in use (None:
    no cache)."""
    if environ.get(OFF_ENV, "1") == "0":
        return None
    current = jax.config.jax_compilation_cache_dir
    if current:
        return current
    folder = default_dir(environ)
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError:  # a read-only home: run without the cache rather than fail
        return None
    jax.config.update("jax_compilation_cache_dir", str(folder))
    if jax.config.jax_compilation_cache_max_size == -1 and _has_filelock():
        jax.config.update("jax_compilation_cache_max_size", MAX_BYTES)
    return str(folder)


def _has_filelock() -> bool:
    """JAX evicts cache entries under a file lock; without the package a size cap would make
    every cache read fail, so the cache then grows without one."""
    try:
        import filelock  # noqa: F401
    except ImportError:
        return False
    return True
