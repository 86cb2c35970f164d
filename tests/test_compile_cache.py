"""The CLI's persistent compilation cache: on by default in the user's cache folder, a folder
JAX already has is kept, AMF_JAX_COMPILATION_CACHE=0 turns it off."""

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
