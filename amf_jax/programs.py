"""A run's init and chunk programs, compiled (`first_state`, `compile_chunks`) and kept on disk,
so that a second start of the same run neither traces nor compiles them.

JAX's persistent cache (:mod:`amf_jax.compile_cache`) spares the compile, but it finds its entry
by the lowered program, so a start with it still traces and lowers both programs. Here each
compiled executable is kept (`jax.experimental.serialize_executable`) under a key of
everything its trace reads: the config without its host keys, the arguments' shapes and
dtypes, the program's name and sizes, the source of this package, the files of the libraries
that build the physics and the networks, JAX's settings, XLA's flags and the devices. A
change to any of them is a new key; an entry that does not load is compiled again.

The entries live in `amf_jax_programs/` inside JAX's cache folder, so they are on, moved and
turned off (`AMF_JAX_COMPILATION_CACHE=0`) with it, and at most `MAX_BYTES` (the least recently
used go first). Only for runs on one CPU or GPU device. A loaded program runs no trace, so
what a trace would have set up is done here: the linear-algebra library that MJX's solver
calls is readied by lowering a tiny Cholesky factorisation. Writing an entry never fails a
run: a full or read-only disk leaves the program uncached.
"""

import dataclasses
import functools
import hashlib
import importlib.metadata
import importlib.util
import os
import pickle
import platform
import re
import sys
import time
from pathlib import Path

import jax
import numpy as np
from jax.experimental import serialize_executable

from amf_jax import compile_cache, parallel
from amf_jax import config as config_lib

FOLDER = "amf_jax_programs"
MAX_BYTES = 2 * 2**30
# Whose files a trace reads: this package's source is hashed, the libraries' files are listed
# with their sizes and times (an upgrade or an edit changes them).
LIBRARIES = ("jax", "jaxlib", "brax", "mujoco", "flax", "optax", "numpy", "ml_collections")
GPU_PLUGINS = ("jax_cuda12_plugin", "jax_cuda12_pjrt", "jax_cuda13_plugin", "jax_cuda13_pjrt")
VERSIONS = (*LIBRARIES, "mujoco-mjx", "chex")
NOT_IN_PROGRAMS = ("seed", *config_lib.HOST_KEYS)
_JAX_CACHE_HIT = "/jax/compilation_cache/cache_hits"  # a jax.monitoring event
_jax_cache_hits = [0]


def folder(num_devices: int = 1, environ=os.environ) -> Path | None:
    """Where the programs are kept; None without JAX's persistent cache, on several devices,
    or on a platform other than CPU and GPU."""
    cache = jax.config.jax_compilation_cache_dir
    if not cache or environ.get(compile_cache.OFF_ENV, "1") == "0":
        return None
    if num_devices > 1 or jax.process_count() > 1 or jax.default_backend() not in ("cpu", "gpu"):
        return None
    return Path(cache) / FOLDER


def config_parts(cfgs) -> str:
    """What of the configs `cfgs` reaches a program: every field but the host-loop keys and the
    seed (which enters as the init's key, an argument)."""
    out = []
    for cfg in cfgs:
        fields = dataclasses.asdict(cfg)
        out.append({k: v for k, v in fields.items() if k not in NOT_IN_PROGRAMS})
    return repr(out)


def signature(*args) -> str:
    """The arguments' tree, shapes, dtypes and weak types. Objects in the tree's static data
    (MJX keeps numpy arrays there) are named without their address, which changes from one
    process to the next; what they hold follows from the config and the code, both in the key."""
    leaves, tree = jax.tree.flatten(args)
    avals = [(np.shape(x), str(x.dtype), getattr(x, "weak_type", False)) for x in leaves]
    return re.sub(r" at 0x[0-9a-f]+", "", f"{tree}{avals}")


@functools.cache
def _files_of(name: str) -> str:
    """A library's source files as (path, size, modification time), or its absence."""
    try:
        spec = importlib.util.find_spec(name)
    except (ImportError, ValueError):
        return f"{name}: absent"
    if spec is None or not spec.submodule_search_locations:
        return f"{name}: absent"
    root = Path(next(iter(spec.submodule_search_locations)))
    listed = []
    for path in sorted(root.rglob("*")):
        if path.suffix in (".py", ".xml", ".so", ".stl", ".obj"):
            st = path.stat()
            listed.append(f"{path.relative_to(root)}:{st.st_size}:{st.st_mtime_ns}")
    return f"{name}@{root}:" + ",".join(listed)


@functools.cache
def _code() -> str:
    """This package's source, and the files and versions of the libraries it traces through."""
    digest = hashlib.sha256()
    here = Path(__file__).resolve().parent
    for path in sorted(here.rglob("*.py")):
        digest.update(str(path.relative_to(here)).encode() + path.read_bytes())
    for name in (*LIBRARIES, *GPU_PLUGINS):
        digest.update(_files_of(name).encode())
    for name in VERSIONS:
        try:
            version = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            version = "absent"
        digest.update(f"{name}=={version}".encode())
    return digest.hexdigest()


def _settings() -> str:
    """JAX's settings (its cache and logging ones aside), XLA's flags, the devices and the
    processor's instruction sets (a folder shared by machines of other CPUs)."""
    values = {k: v for k, v in jax.config.values.items() if "cache" not in k and "log" not in k}
    devices = [(d.platform, d.device_kind, d.client.platform_version) for d in jax.devices()]
    flags = os.environ.get("XLA_FLAGS")
    return repr((sorted(values.items()), flags, devices, sys.version, _cpu()))


@functools.cache
def _cpu() -> str:
    try:
        info = Path("/proc/cpuinfo").read_text()
    except OSError:
        return platform.machine() + platform.processor()
    features = [line for line in info.splitlines() if line.startswith(("flags", "Features"))]
    return platform.machine() + (features[0] if features else "")


def key(name: str, *parts: str) -> str:
    """The entry of program `name` built from `parts` (config_parts, signature, sizes)."""
    digest = hashlib.sha256()
    for part in (_code(), _settings(), name, *parts):
        digest.update(part.encode())
        digest.update(b"\0")
    return f"{name}-{digest.hexdigest()[:40]}"


def compiled(name: str, parts: tuple, lower, num_devices: int = 1):
    """Program `name`, loaded from the folder if kept there under `parts`, else
    `lower().compile()`, kept for the next start. `lower()` is called only on a miss."""
    where = folder(num_devices)
    if where is None:
        return lower().compile()
    path = where / key(name, *parts)
    loaded = _load(path)
    if loaded is not None:
        return loaded
    lowered = lower()
    _count_jax_cache_hits()
    hits = _jax_cache_hits[0]
    program = lowered.compile()
    # An executable that JAX loaded from its own cache serialises without its kernels (jaxlib
    # 0.10: it then fails at its first call), so only a fresh compile is kept.
    if _jax_cache_hits[0] == hits:
        _keep(where, path, program)
    return program


@functools.cache
def _count_jax_cache_hits() -> None:
    def listen(event: str, **kwargs) -> None:
        if event == _JAX_CACHE_HIT:
            _jax_cache_hits[0] += 1

    jax.monitoring.register_event_listener(listen)


@functools.cache
def _ready_lapack() -> None:
    """jaxlib loads its LAPACK functions when a trace lowers the first call to them; a program
    loaded from disk that calls them (MJX's Cholesky on the CPU) would crash without it."""
    jax.jit(jax.numpy.linalg.cholesky).lower(np.eye(2, dtype=np.float32))


def _load(path: Path):
    try:
        blob = path.read_bytes()
    except OSError:
        return None
    _ready_lapack()
    try:
        payload, in_tree, out_tree = pickle.loads(blob)
        program = serialize_executable.deserialize_and_load(payload, in_tree, out_tree)
    except Exception:  # noqa: BLE001 - another version's or a damaged entry: compile instead
        _tidy(path.unlink, missing_ok=True)
        return None
    _tidy(os.utime, path)  # recently used
    return program


def _tidy(fn, *args, **kwargs) -> None:
    """A change to the folder that a read-only one refuses: the run goes on without it."""
    try:
        fn(*args, **kwargs)
    except OSError:
        pass


def _keep(where: Path, path: Path, program) -> None:
    """Write the entry atomically, then drop the least recently used beyond MAX_BYTES."""
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        blob = pickle.dumps(serialize_executable.serialize(program))
        where.mkdir(parents=True, exist_ok=True)
        tmp.write_bytes(blob)
        os.replace(tmp, path)
        entries = sorted(where.iterdir(), key=lambda p: p.stat().st_mtime, reverse=True)
        total = 0
        for entry in entries:
            stat = entry.stat()
            total += stat.st_size
            stale = entry.name.startswith(".") and time.time() - stat.st_mtime > 3600
            if (total > MAX_BYTES and entry != path) or stale:  # stale: a writer killed
                entry.unlink(missing_ok=True)
    except Exception:  # noqa: BLE001 - no room, a read-only folder, an unpicklable program
        tmp.unlink(missing_ok=True)


def compile_chunks(program, state, num_devices: int, env_axis: int, length: int, *args, kept: str):
    """`program(state, n, *args)` jitted (the state donated) and compiled for `state` as
    `parallel.place` put it: environments (axis `env_axis`) split over `num_devices`. The
    compiled program is kept on disk under `kept` (`config_parts` of the run's configs), so a
    later start loads it instead of tracing (`compiled`).

    Returns `step(state, n) -> (state, metrics)`. A fresh and a restored state enter as host
    arrays put on the devices (no weak types), so both lower to the same program.
    """
    placed = parallel.jit_shardings(state, num_devices, env_axis)
    if placed:  # the iteration count n and the args: replicated, as the metrics
        replicated = [placed["out_shardings"][1]] * (1 + len(args))
        placed["in_shardings"] = (*placed["in_shardings"], *replicated)
    jitted = jax.jit(program, donate_argnums=0, **placed)
    lower = lambda: jitted.lower(state, np.int32(length), *args)  # noqa: E731
    parts = (kept, f"length={length} env_axis={env_axis}", signature(state, *args))
    executable = compiled("chunks", parts, lower, num_devices)
    return lambda s, n: executable(s, n, *args)


def first_state(init, *args, kept: str, num_devices: int = 1):
    """`init(*args)`, jitted, fetched to the host: a run's fresh state, its compiled program
    kept under `kept` as in `compile_chunks`."""
    jitted = jax.jit(init)
    parts = (kept, signature(*args))
    program = compiled("init", parts, lambda: jitted.lower(*args), num_devices)
    return jax.device_get(program(*args))
