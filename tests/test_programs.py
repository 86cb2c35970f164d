"""A run's programs kept on disk (amf_jax.programs): a second start loads them without tracing
or compiling and writes the same rows; a changed config, a damaged entry or no room to keep
one compiles as before; a loaded program that calls LAPACK (as MJX's solver does) runs in a
fresh process. On the toy env, with a compile cache folder of the test's own."""

import contextlib
import errno
import io
import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from amf_jax import programs
from amf_jax import train as train_mod

pytestmark = pytest.mark.compile_bound  # conftest.fast_compile: XLA's optimisations off

RUN = ["env=toy", "method=ppo", "preset=smoke", "total_steps=256", "env.episode_length=50"]
WALL_CLOCK = ("sps", "compile_s")


@pytest.fixture
def cache(tmp_path):
    """JAX's cache folder, and so the programs', moved to the test's own for its duration (JAX
    opens its cache once per process: reset_cache has it open the folder set now)."""
    from jax._src import compilation_cache

    old = jax.config.jax_compilation_cache_dir
    folder = tmp_path / "cache"
    jax.config.update("jax_compilation_cache_dir", str(folder))
    compilation_cache.reset_cache()
    yield folder / programs.FOLDER
    jax.config.update("jax_compilation_cache_dir", old)
    compilation_cache.reset_cache()


def _train(run_dir, *extra) -> list[dict]:
    """`python -m amf_jax.train RUN run_dir=…` in this process; its rows without wall clock."""
    err = io.StringIO()
    with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(err):
        code = train_mod.main([*RUN, f"run_dir={run_dir}", "progress=off", *extra])
    assert code == 0, err.getvalue()[-3000:]
    rows = [json.loads(line) for line in (run_dir / "metrics.jsonl").read_text().splitlines()]
    return [{k: v for k, v in r.items() if k not in WALL_CLOCK} for r in rows]


def _no_compiles(monkeypatch):
    def refuse(self, *args, **kwargs):
        raise AssertionError("compiled, though the program was kept")

    monkeypatch.setattr(jax.stages.Lowered, "compile", refuse)


def _entries(folder: Path) -> dict[str, bytes]:
    return {p.name.split("-")[0]: p.read_bytes() for p in folder.iterdir()}


@pytest.mark.slow
def test_a_second_start_loads_both_programs_and_writes_the_same_rows(cache, tmp_path, monkeypatch):
    first = _train(tmp_path / "a")
    assert sorted(_entries(cache)) == ["chunks", "init"]
    with monkeypatch.context() as patch:
        _no_compiles(patch)
        second = _train(tmp_path / "b")  # run_dir, a host key, is not in the key
        # nor the seed: it enters as init's key, so another seed is another run
        other_seed = _train(tmp_path / "s", "seed=1")
    assert second == first and len(first) == 2
    assert other_seed != first and [r["seed"] for r in other_seed] == [1, 1]
    # A key that reaches the program compiles anew, kept beside the first; the init program,
    # which the learning rate does not change, comes from JAX's cache and is not kept.
    third = _train(tmp_path / "c", "ppo.policy_lr=1e-3")
    assert third != first
    assert len(list(cache.glob("chunks-*"))) == 2 and len(list(cache.glob("init-*"))) == 1


@pytest.mark.slow
def test_a_damaged_entry_is_dropped_and_jaxs_own_cache_is_not_kept_again(cache, tmp_path):
    """The damaged program compiles again, which JAX's persistent cache answers; an executable
    from there is not kept (jaxlib serialises it without its kernels), so the entry stays
    away while JAX has it, and runs go on with the same rows."""
    first = _train(tmp_path / "a")
    (chunks,) = cache.glob("chunks-*")
    chunks.write_bytes(b"not a program")
    assert _train(tmp_path / "b") == first
    assert not chunks.exists() and len(list(cache.glob("init-*"))) == 1
    assert _train(tmp_path / "c") == first


@pytest.mark.slow
def test_no_room_to_keep_a_program_does_not_fail_the_run(cache, tmp_path, monkeypatch):
    def full(self, data):
        raise OSError(errno.ENOSPC, "No space left on device", str(self))

    with monkeypatch.context() as patch:
        patch.setattr(Path, "write_bytes", full)
        rows = _train(tmp_path / "a")
    assert len(rows) == 2
    assert not cache.exists() or not any(cache.iterdir())  # nothing half-written either


def test_a_read_only_folder_still_loads_its_entries(cache, monkeypatch):
    lower = lambda: jax.jit(lambda x: x * 3.0).lower(np.ones(2, np.float32))  # noqa: E731
    programs.compiled("test", ("kept",), lower)

    def refuse(*args, **kwargs):
        raise OSError(errno.EROFS, "Read-only file system")

    monkeypatch.setattr(os, "utime", refuse)
    monkeypatch.setattr(Path, "unlink", refuse)
    monkeypatch.setattr(jax.stages.Lowered, "compile", refuse)
    out = programs.compiled("test", ("kept",), lower)(np.ones(2, np.float32))
    np.testing.assert_array_equal(out, [3.0, 3.0])
    (cache / programs.key("test", "kept")).write_bytes(b"damaged")
    monkeypatch.undo()
    monkeypatch.setattr(Path, "unlink", refuse)
    out = programs.compiled("test", ("kept",), lower)(np.ones(2, np.float32))  # compiled anew
    np.testing.assert_array_equal(out, [3.0, 3.0])


def test_the_least_recently_used_entries_go_beyond_the_size_limit(cache, monkeypatch):
    def program(scale):
        return lambda: jax.jit(lambda x: x * scale).lower(np.ones(3, np.float32))

    names = []
    for i in range(3):
        programs.compiled("test", (f"scale={i}",), program(float(i)))
        names.append(programs.key("test", f"scale={i}"))
        os.utime(cache / names[-1], (1000 + i, 1000 + i))
    size = (cache / names[0]).stat().st_size
    monkeypatch.setattr(programs, "MAX_BYTES", int(2.5 * size))
    programs.compiled("test", ("scale=0",), program(0.0))  # used again: now the newest
    programs.compiled("test", ("scale=3",), program(3.0))
    kept = {p.name for p in cache.iterdir()}
    assert kept == {names[0], programs.key("test", "scale=3")}


def test_an_edited_library_file_is_a_new_key(tmp_path, monkeypatch):
    package = tmp_path / "fakelib"
    package.mkdir()
    (package / "__init__.py").write_text("X = 1\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    before = programs._files_of.__wrapped__("fakelib")
    (package / "__init__.py").write_text("X = 22\n")  # another size
    assert programs._files_of.__wrapped__("fakelib") != before
    assert programs._files_of.__wrapped__("no_such_library_here").endswith("absent")


def test_a_writer_killed_long_ago_leaves_no_temporary_file(cache):
    def lower(step):
        return lambda: jax.jit(lambda x: x + step).lower(np.ones(2, np.float32))

    programs.compiled("test", ("first",), lower(1.0))
    stale, fresh = cache / ".test-killed.123.tmp", cache / ".test-writing.456.tmp"
    for path in (stale, fresh):
        path.write_bytes(b"half a program")
    os.utime(stale, (0, 0))
    programs.compiled("test", ("second",), lower(2.0))  # writing an entry tidies the folder
    assert not stale.exists() and fresh.exists()


def test_the_key_follows_the_config_jax_settings_and_shapes():
    cfg = train_mod.load_config(RUN)
    other_dir = train_mod.load_config([*RUN, "run_dir=elsewhere", "progress=lines"])
    wider = train_mod.load_config([*RUN, "num_envs=8"])
    assert programs.config_parts([cfg]) == programs.config_parts([other_dir])
    assert programs.config_parts([cfg]) != programs.config_parts([wider])
    base = programs.key("chunks", programs.config_parts([cfg]))
    for flag in ("jax_enable_x64", "jax_disable_most_optimizations"):
        old = jax.config.read(flag)
        jax.config.update(flag, not old)
        try:
            assert programs.key("chunks", programs.config_parts([cfg])) != base, flag
        finally:
            jax.config.update(flag, old)
    assert programs.key("chunks", programs.config_parts([cfg])) == base
    f32, f32_again = np.zeros((2, 3), np.float32), jnp.zeros((2, 3))
    assert programs.signature(f32) == programs.signature(f32_again)
    assert programs.signature(f32) != programs.signature(np.zeros((3, 2), np.float32))


LAPACK_PROGRAM = """
import sys, jax, jax.numpy as jnp, numpy as np
jax.config.update("jax_compilation_cache_dir", sys.argv[1])
from amf_jax import programs
a = np.array([[4.0, 2.0], [2.0, 3.0]], np.float32)
def lower():
    if sys.argv[2] == "load":
        raise AssertionError("compiled, though the program was kept")
    return jax.jit(lambda m: jnp.linalg.cholesky(m) * 2.0).lower(a)
out = programs.compiled("lapack", ("cholesky",), lower)(a)
print(np.asarray(out).tolist())
"""


def test_a_kept_program_that_calls_lapack_runs_in_a_fresh_process(tmp_path):
    """MJX's constraint solver factorises with LAPACK. A loaded program runs no trace, which
    is where jaxlib readies its LAPACK functions; unreadied, the call crashes (SIGSEGV)."""
    script = tmp_path / "lapack.py"
    script.write_text(textwrap.dedent(LAPACK_PROGRAM))
    outs = []
    for mode in ("compile", "load"):
        proc = subprocess.run(
            [sys.executable, str(script), str(tmp_path / "cache"), mode],
            capture_output=True,
            text=True,
            timeout=300,
        )
        assert proc.returncode == 0, proc.stderr[-2000:]
        outs.append(json.loads(proc.stdout))
    want = 2.0 * np.linalg.cholesky(np.array([[4.0, 2.0], [2.0, 3.0]]))
    np.testing.assert_allclose(outs[1], want, rtol=1e-6)
    assert outs[0] == outs[1]
