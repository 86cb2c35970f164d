"""amf_jax sets its XLA:CPU flags at import (benchmarks/cpu_flags.py measures what they do):
added to the user's flags, never over a value the user gave, only with the jaxlib each was
checked with, and not at all when opted out; with them, the rank-7 reduction that jaxlib
0.10.2's YNNPACK crashes on runs and agrees with NumPy."""

import io
import os
import subprocess
import sys
import textwrap

import jaxlib
import numpy as np
import pytest

import amf_jax

REGION, YNN = amf_jax.CPU_XLA_FLAGS  # the copy insertion's and YNNPACK's
NAME = REGION.split("=")[0]
BOTH = f"{REGION} {YNN}"


def _flags_after_import(env_extra: dict) -> str | None:
    env = {k: v for k, v in os.environ.items() if k not in ("XLA_FLAGS", "AMF_JAX_XLA_DEFAULTS")}
    env.update(env_extra)
    code = "import os, amf_jax; print(repr(os.environ.get('XLA_FLAGS')))"
    out = subprocess.run(
        [sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True
    )
    return eval(out.stdout.strip())  # the repr of a str or None


@pytest.mark.skipif(not jaxlib.__version__.startswith("0.10.2"), reason="flags checked on 0.10.2")
@pytest.mark.parametrize(
    ("env_extra", "expected"),
    [
        ({}, BOTH),
        (
            {"XLA_FLAGS": "--xla_force_host_platform_device_count=2"},
            f"--xla_force_host_platform_device_count=2 {BOTH}",
        ),
        ({"XLA_FLAGS": f"{NAME}=false"}, f"{NAME}=false {YNN}"),
        ({"AMF_JAX_XLA_DEFAULTS": "0"}, None),
    ],
)
def test_cpu_flags_at_import(env_extra, expected):
    assert _flags_after_import(env_extra) == expected


@pytest.mark.parametrize(
    ("environ", "version", "expected"),
    [
        ({}, "0.10.2", BOTH),
        ({"XLA_FLAGS": "--a=1"}, "0.10.0", f"--a=1 {REGION}"),  # YNN's: checked on 0.10.2 only
        ({}, "0.12.0", None),  # untested: XLA aborts on a flag it does not know
        ({}, "", None),
        ({"AMF_JAX_XLA_DEFAULTS": "0"}, "0.10.2", None),
        ({"XLA_FLAGS": f"{NAME}=false"}, "0.10.2", f"{NAME}=false {YNN}"),
        ({"XLA_FLAGS": f"{NAME}=false {YNN}"}, "0.10.2", None),
    ],
)
def test_flags_only_with_the_jaxlib_they_were_checked_with(environ, version, expected):
    assert amf_jax.xla_flags_with_defaults(environ, version) == expected


def test_one_flag_of_the_callers():
    flag = {"--xla_cpu_use_fusion_emitters=false": ("0.10.",)}
    assert amf_jax.xla_flags_with_defaults({}, "0.10.1", flag) == next(iter(flag))
    assert amf_jax.xla_flags_with_defaults({}, "0.11.0", flag) is None


def test_the_reduction_jaxlib_0_10_2s_ynnpack_crashed_on_runs():
    """jax-ml/jax#40412's program (a rank-7 f32 multiply-reduce with a size-1 axis), which
    dies with SIGSEGV on jaxlib 0.10.2 without the YNNPACK flag, in a process that imported
    amf_jax, against NumPy."""
    code = textwrap.dedent(
        """
        import sys, amf_jax, jax, jax.numpy as jnp, numpy as np
        rng = np.random.default_rng(0)
        u, v = (rng.normal(size=(3, 1, 2, 2, 8, 8, 8)).astype(np.float32) for _ in range(2))
        got = np.asarray(jax.jit(lambda a, b: jnp.sum(a * b, axis=3))(u, v))
        np.save(sys.stdout.buffer, np.stack([got, np.sum(u * v, axis=3)]))
        """
    )
    env = {k: v for k, v in os.environ.items() if k not in ("XLA_FLAGS", "AMF_JAX_XLA_DEFAULTS")}
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, check=False)
    assert out.returncode == 0, out.stderr.decode()[-2000:]
    got, want = np.load(io.BytesIO(out.stdout))
    np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-5)
