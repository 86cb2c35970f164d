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
CACHE_SUFFIX, ATIME_SUFFIX = "-cache", "-atime"  # the names of JAX's files of one entry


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
        complete_access_times(folder)
        jax.config.update("jax_compilation_cache_max_size", MAX_BYTES)
    return str(folder)


def complete_access_times(folder: Path) -> int:
    """Give each entry of `folder` that lacks one an access-time file (its mtime), as JAX writes
    it (8 bytes, little-endian ns). JAX writes these only under a size cap, so a process
    without one (the test suite, a notebook) leaves entries without them, and a capped write
    then fails on the first such entry (FileNotFoundError, warned at every later compile): the
    cache would keep nothing more. -> how many entries got one."""
    mended = 0
    for entry in folder.glob(f"*{CACHE_SUFFIX}"):
        atime = entry.with_name(entry.name.removesuffix(CACHE_SUFFIX) + ATIME_SUFFIX)
        try:
            if not atime.exists():
                atime.write_bytes(entry.stat().st_mtime_ns.to_bytes(8, "little"))
                mended += 1
        except OSError:  # gone meanwhile (another process evicted it), or read-only
            continue
    return mended


def _has_filelock() -> bool:
    """JAX evicts cache entries under a file lock; without the package a size cap would make
    every cache read fail, so the cache then grows without one."""
    try:
        import filelock  # noqa: F401
    except ImportError:
        return False
    return True
