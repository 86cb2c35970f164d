"""amf_jax sets its XLA:CPU flag at import (benchmarks/cpu_flags.py measures what it does):
added to the user's flags, never over a value the user gave, and not at all when opted out."""

import os
import subprocess
import sys

import pytest

import amf_jax

NAME = amf_jax.CPU_XLA_FLAG.split("=")[0]


def _flags_after_import(env_extra: dict) -> str | None:
    env = {k: v for k, v in os.environ.items() if k not in ("XLA_FLAGS", "AMF_JAX_XLA_DEFAULTS")}
    env.update(env_extra)
    code = "import os, amf_jax; print(repr(os.environ.get('XLA_FLAGS')))"
    out = subprocess.run(
        [sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True
    )
    return eval(out.stdout.strip())  # the repr of a str or None


@pytest.mark.parametrize(
    ("env_extra", "expected"),
    [
        ({}, amf_jax.CPU_XLA_FLAG),
        (
            {"XLA_FLAGS": "--xla_force_host_platform_device_count=2"},
            f"--xla_force_host_platform_device_count=2 {amf_jax.CPU_XLA_FLAG}",
        ),
        ({"XLA_FLAGS": f"{NAME}=false"}, f"{NAME}=false"),
        ({"AMF_JAX_XLA_DEFAULTS": "0"}, None),
    ],
)
def test_cpu_flag_at_import(env_extra, expected):
    assert _flags_after_import(env_extra) == expected


@pytest.mark.parametrize(
    ("environ", "version", "expected"),
    [
        ({}, "0.10.2", amf_jax.CPU_XLA_FLAG),
        ({"XLA_FLAGS": "--a=1"}, "0.10.0", f"--a=1 {amf_jax.CPU_XLA_FLAG}"),
        ({}, "0.12.0", None),  # untested: XLA aborts on a flag it does not know
        ({}, "", None),
        ({"AMF_JAX_XLA_DEFAULTS": "0"}, "0.10.2", None),
        ({"XLA_FLAGS": f"{NAME}=false"}, "0.10.2", None),
    ],
)
def test_flag_only_with_the_jaxlib_it_was_checked_with(environ, version, expected):
    assert amf_jax.xla_flags_with_defaults(environ, version) == expected
