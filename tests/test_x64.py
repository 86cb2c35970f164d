"""float64 (issue 21, item 6): with `jax_enable_x64` on, as one turns it on in a notebook to
check gradients, the README's Python snippet runs and `jax.grad(amf_jax.meta_objective)` is a
finite float64. Each check runs in a subprocess, so x64 does not leak into the other tests."""

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

README = Path(__file__).resolve().parent.parent / "README.md"

pytestmark = pytest.mark.compile_bound  # conftest.fast_compile: XLA's optimisations off


def _snippet() -> str:
    """The README's `From Python` code block."""
    text = README.read_text()
    section = text[text.index("## From Python") :]
    return re.search(r"```python\n(.*?)```", section, re.S).group(1)


def _run_x64(code: str) -> dict:
    """Run `code` with x64 on in a fresh interpreter; it prints one JSON line last."""
    env = {**os.environ, "JAX_ENABLE_X64": "1"}
    proc = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=1200, env=env
    )
    assert proc.returncode == 0, proc.stderr[-4000:]
    return json.loads(proc.stdout.strip().splitlines()[-1])


CHECKS = """
import json
import numpy as np
assert jax.config.jax_enable_x64
def floats(tree):
    return sorted({x.dtype.name for x in jax.tree.leaves(tree)
                   if np.issubdtype(x.dtype, np.floating)})
f32 = [jax.tree_util.keystr(p) for p, x in jax.tree_util.tree_flatten_with_path(state)[0]
       if x.dtype == np.float32]
print(json.dumps({"grad": float(grad), "grad_dtype": grad.dtype.name, "batch": floats(batch),
                  "state": {k: floats(v) for k, v in state._asdict().items()}, "f32": f32}))
"""


@pytest.mark.slow
def test_readme_snippet_and_meta_gradient_under_x64():
    code = _snippet()
    assert "jax.grad(amf_jax.meta_objective)" in code
    out = _run_x64(code + CHECKS)
    # The default float is float64 under x64: the meta-gradient, the batch and the state
    # (env states, replay buffer, models, q, alpha, statistics) follow it.
    assert out["grad_dtype"] == "float64"
    assert out["grad"] == out["grad"] and abs(out["grad"]) < float("inf")
    assert out["batch"] == ["float64"]
    assert out["f32"] == []  # nothing stays float32: the networks' Dense parameters neither
    for field in ("env_state", "replay", "intrinsic", "obs_stats", "episodes"):
        assert out["state"][field] == ["float64"], (field, out["state"][field])
