"""Shared test setup: a persistent compilation cache outside the repo (AMF_JAX_TEST_CACHE), for
the test processes and the subprocesses they start; XLA:CPU's older fusion emitters; XLA's
optimisations off in the files marked `compile_bound`; the tiny AMF run that several test files
check."""

import contextlib
import os

import jax
import jaxlib
import pytest

import amf_jax

# XLA:CPU's older (LLVM IR) fusion emitters for every program of the suite and its subprocesses:
# without XLA's optimisations (`compile_bound`) they compile in about 60 % of the default
# emitters' time, and the code runs almost as fast as optimised code, where the default
# emitters' takes 36 times as long (docs/testing.md, "Compile settings"). The CLI keeps XLA's
# defaults. Rounding differs between the two, so a comparison in the suite compiles both of
# its sides here. Added as amf_jax adds its own CPU flags: only with the jaxlib versions it was
# checked with (XLA aborts on a flag it does not know), a setting in XLA_FLAGS wins, and
# AMF_JAX_XLA_DEFAULTS=0 leaves XLA_FLAGS alone.
EMITTERS_FLAG = "--xla_cpu_use_fusion_emitters"
_emitters = {f"{EMITTERS_FLAG}=false": ("0.10.",)}
_flags = amf_jax.xla_flags_with_defaults(os.environ, jaxlib.__version__, _emitters)
if _flags is not None:
    os.environ["XLA_FLAGS"] = _flags

_CACHE = os.environ.get("AMF_JAX_TEST_CACHE", os.path.expanduser("~/.cache/amf_jax/jax_cache"))
os.makedirs(_CACHE, exist_ok=True)
# Every program is kept, however quick its compile: the suite's processes (two workers and the
# CLI runs they start, which inherit these variables) compile many of the same small ones.
_CACHE_SETTINGS = {
    "jax_compilation_cache_dir": _CACHE,
    "jax_persistent_cache_min_compile_time_secs": 0.0,
    "jax_persistent_cache_min_entry_size_bytes": 0,
}
for _name, _value in _CACHE_SETTINGS.items():
    jax.config.update(_name, _value)
    os.environ[_name.upper()] = str(_value)


_FLAG, _VAR = "jax_disable_most_optimizations", "JAX_DISABLE_MOST_OPTIMIZATIONS"
_USER_COMPILE_SETTING = (jax.config.read(_FLAG), os.environ.get(_VAR))


@pytest.fixture(scope="session")
def user_compile_setting():
    """(the optimisation flag, its environment variable) as the suite found them."""
    return _USER_COMPILE_SETTING


@contextlib.contextmanager
def fast_compile():
    """XLA's optimisation passes off (`jax_disable_most_optimizations`) for what compiles
    inside, and for the subprocesses started meanwhile (JAX_DISABLE_MOST_OPTIMIZATIONS).

    With the older emitters (EMITTERS_FLAG) a Hopper smoke AMF iteration then traces and
    compiles in 21.5 s instead of 46.6 s optimised, and runs almost as fast. The semantics are
    XLA's either way; sides that a test compares compile under one setting."""
    old = jax.config.read(_FLAG)
    jax.config.update(_FLAG, True)
    try:
        with pytest.MonkeyPatch.context() as patch:  # restores the variable as it was
            patch.setenv(_VAR, "1")
            yield
    finally:
        jax.config.update(_FLAG, old)


@pytest.fixture
def default_emitters_env():
    """The test's environment for a subprocess that compiles with XLA:CPU's default fusion
    emitters, the CLI's (EMITTERS_FLAG dropped), and imports the test modules."""
    flags = [f for f in os.environ.get("XLA_FLAGS", "").split() if not f.startswith(EMITTERS_FLAG)]
    path = [os.path.dirname(__file__), *filter(None, [os.environ.get("PYTHONPATH")])]
    return {**os.environ, "XLA_FLAGS": " ".join(flags), "PYTHONPATH": os.pathsep.join(path)}


@pytest.fixture
def x64():
    """float64 (`jax_enable_x64`) for the duration of one test, restored afterwards."""
    previous = jax.config.jax_enable_x64
    jax.config.update("jax_enable_x64", True)
    yield
    jax.config.update("jax_enable_x64", previous)


@pytest.fixture(scope="module", autouse=True)
def _compile_bound_module(request):
    """A test file with `pytest.mark.compile_bound` in its `pytestmark` runs under
    `fast_compile` (its module-scoped fixtures included: autouse fixtures come first)."""
    if request.node.get_closest_marker("compile_bound") is None:
        yield
    else:
        with fast_compile():
            yield


# The groups that take longest on a cold compile cache, longest first. xdist hands groups to
# its two workers in collection order (pyproject.toml: --no-loadscope-reorder), so sorting the
# long ones first lets both workers finish at about the same time. test_runs leads: it waits
# on its signalled subprocesses while test_methods compiles beside it (test_methods and the
# Hopper smoke group first, two compile-bound groups side by side, took 942 s against 863 s).
LONGEST_FIRST = (
    "test_runs",
    "test_methods",
    "hopper_smoke",
    "test_envs",
    "test_examples",
    "test_x64",
    "tiny_amf",
    "test_amf_bonus",
    "test_meta",
    "test_dynamics",
    "test_center",
    "test_trust_region_options",
    "test_fusion",
    "test_sweep",
    "test_fresh_starts",
    "test_report",
    "test_no_lapack",
)


def _group(item) -> str:
    if "tiny_amf_run" in item.fixturenames:
        return "tiny_amf"
    return getattr(item.module, "XDIST_GROUP", item.module.__name__)


def pytest_collection_modifyitems(items):
    """Under `--dist loadgroup` (pyproject.toml) each test file runs on one xdist worker; the
    tests that share `tiny_amf_run` (test_trainer, test_parallel) run on one worker, and so do
    the files that name the same `XDIST_GROUP` (test_install, test_render: one compiled
    program). The groups of LONGEST_FIRST are collected first, in its order."""
    rank = {group: i for i, group in enumerate(LONGEST_FIRST)}
    for item in items:
        item.add_marker(pytest.mark.xdist_group(_group(item)))
    items.sort(key=lambda item: rank.get(_group(item), len(rank)))


def _tiny_amf_config(overrides=()):
    """Smoke AMF on the toy env: one warm-up and two training iterations of 128 env steps, in
    episodes of 50 steps (so that episodes end in the run and their statistics are defined)."""
    import dataclasses

    from amf_jax import train

    cfg = train.load_config(
        ["env=toy", "method=amf", "preset=smoke", "env.episode_length=50", *overrides]
    )
    return dataclasses.replace(cfg, warmup_batches=1, total_steps=cfg.batch_size * 2)


@pytest.fixture(scope="session")
def tiny_amf_config():
    """The config builder of the shared tiny AMF run, for variants of it."""
    return _tiny_amf_config


@pytest.fixture(scope="session")
def tiny_amf_run():
    """init, then a warm-up and two training iterations of one jitted `iteration` (seed 0):
    (trainer, states, metrics, step). Shared by test_trainer and test_parallel (one compile)."""
    from amf_jax import trainer as trainer_lib

    trainer = trainer_lib.make_trainer(_tiny_amf_config())
    step = jax.jit(trainer.iteration)
    with fast_compile():  # both users are compile-bound files (test_parallel's other side too)
        states = [jax.jit(trainer.init)(jax.random.PRNGKey(0))]
        metrics = []
        for _ in range(3):
            s, m = step(states[-1])
            states.append(s)
            metrics.append(jax.device_get(m))
    return trainer, states, metrics, step
