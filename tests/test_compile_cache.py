"""The CLI's persistent compilation cache: on by default in the user's cache folder, a folder
JAX already has is kept, AMF_JAX_COMPILATION_CACHE=0 turns it off, and entries written
without a size cap (the suite's) do not stop it from keeping new ones."""

import os
import subprocess
import sys
from pathlib import Path

import jax
import pytest

from amf_jax import compile_cache


@pytest.fixture
def no_cache_configured():
    """JAX's cache settings cleared for the test (the suite's conftest sets a folder)."""
    old = jax.config.jax_compilation_cache_dir, jax.config.jax_compilation_cache_max_size
    jax.config.update("jax_compilation_cache_dir", None)
    yield
    jax.config.update("jax_compilation_cache_dir", old[0])
    jax.config.update("jax_compilation_cache_max_size", old[1])


def test_default_folder_follows_xdg_cache_home(tmp_path):
    assert compile_cache.default_dir({"XDG_CACHE_HOME": str(tmp_path)}) == (
        tmp_path / "amf_jax" / "jax_cache"
    )
    home = Path("~").expanduser()
    assert compile_cache.default_dir({}) == home / ".cache" / "amf_jax" / "jax_cache"


def test_on_by_default_off_by_the_variable_and_a_given_folder_kept(tmp_path, no_cache_configured):
    env = {"XDG_CACHE_HOME": str(tmp_path)}
    assert compile_cache.enable({**env, compile_cache.OFF_ENV: "0"}) is None
    assert jax.config.jax_compilation_cache_dir is None
    folder = compile_cache.enable(env)
    assert folder == str(tmp_path / "amf_jax" / "jax_cache") and Path(folder).is_dir()
    assert jax.config.jax_compilation_cache_dir == folder
    assert jax.config.jax_compilation_cache_max_size == compile_cache.MAX_BYTES
    # A folder JAX has (JAX_COMPILATION_CACHE_DIR, a notebook's setting) is left as it is.
    assert compile_cache.enable({"XDG_CACHE_HOME": str(tmp_path / "other")}) == folder
    assert not (tmp_path / "other").exists()


def test_an_unwritable_cache_folder_runs_without_the_cache(tmp_path, no_cache_configured):
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    assert compile_cache.enable({"XDG_CACHE_HOME": str(blocker)}) is None
    assert jax.config.jax_compilation_cache_dir is None


def test_entries_without_an_access_time_get_one(tmp_path):
    (tmp_path / "a-cache").write_bytes(b"x")
    (tmp_path / "b-cache").write_bytes(b"y")
    (tmp_path / "b-atime").write_bytes((7).to_bytes(8, "little"))
    assert compile_cache.complete_access_times(tmp_path) == 1
    mtime = (tmp_path / "a-cache").stat().st_mtime_ns
    assert int.from_bytes((tmp_path / "a-atime").read_bytes(), "little") == mtime
    assert (tmp_path / "b-atime").read_bytes() == (7).to_bytes(8, "little")
    assert compile_cache.complete_access_times(tmp_path) == 0


def test_a_capped_cache_keeps_new_programs_beside_uncapped_entries(tmp_path):
    """A CLI start (enable: JAX's 4 GiB cap) in a folder where an uncapped process left an
    entry without an access time: its first compile is written, with no warning."""
    folder = tmp_path / "amf_jax" / "jax_cache"
    folder.mkdir(parents=True)
    (folder / "jit_old-0123-cache").write_bytes(b"left by an uncapped process")
    code = (
        "import warnings; warnings.simplefilter('error')\n"
        "import jax; from amf_jax import compile_cache\n"
        "compile_cache.enable()\n"
        "jax.config.update('jax_persistent_cache_min_compile_time_secs', 0)\n"
        "jax.config.update('jax_persistent_cache_min_entry_size_bytes', 0)\n"
        "print(float(jax.jit(lambda x: x * 3 + 1)(2.0)))\n"
    )
    env = {k: v for k, v in os.environ.items() if not k.startswith(("JAX_", "AMF_JAX_"))}
    env["XDG_CACHE_HOME"] = str(tmp_path)
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True)
    assert out.returncode == 0 and out.stdout.strip() == "7.0", out.stderr[-2000:]
    written = {p.name for p in folder.glob("*-cache")} - {"jit_old-0123-cache"}
    assert written and all((folder / n.replace("-cache", "-atime")).exists() for n in written)
