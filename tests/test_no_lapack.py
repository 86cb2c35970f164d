"""No LAPACK calls of our own in the compiled programs. On the CPU, LAPACK custom calls that
run at once deadlock XLA's thread pool on a 2-core machine: `method=amf num_seeds=10` hung in
its init, both pool threads waiting inside lapack_sgeqrf (the QR of
`jax.nn.initializers.orthogonal`, which the dynamics models used). The trainer's init and
iteration of every method, vmapped over seeds, may hold only MJX's own Cholesky
factorisation and solve (`potrf`, `trsm`: the mass matrix in the physics step). The inits are
lowered on the toy env, which has no physics: there they may hold none; MJX's own calls are
checked on Hopper's iteration, whose reset-pool refresh runs the reset's physics too."""

import re

import jax
import numpy as np
import pytest

from amf_jax import train, trainer

METHODS = ("amf", "surprise", "curiosity", "hashing", "infogain", "module", "disagreement")
MJX_OWN = {"potrf", "trsm"}


def _lapack_calls(text: str) -> set[str]:
    """The LAPACK routines a lowered program calls, without their type letter: {"potrf", ...}"""
    return {name[1:] for name in re.findall(r"@lapack_([a-z]+)_ffi", text)}


def _lowered(method: str, part: str, env: str = "hopper") -> str:
    cfg = train.load_config([f"env={env}", f"method={method}", "preset=smoke", "num_seeds=2"])
    tr = trainer.make_trainer(cfg)
    keys = jax.vmap(jax.random.PRNGKey)(np.arange(2))
    init = jax.vmap(tr.init)
    if part == "init":
        return jax.jit(init).lower(keys).as_text()
    return jax.jit(jax.vmap(tr.iteration)).lower(jax.eval_shape(init, keys)).as_text()


@pytest.mark.parametrize("method", METHODS)
def test_init_calls_no_lapack(method):
    assert _lapack_calls(_lowered(method, "init", env="toy")) == set()


@pytest.mark.slow
def test_amf_iteration_calls_no_lapack_but_mjx_cholesky():
    assert _lapack_calls(_lowered("amf", "iteration")) <= MJX_OWN


def test_the_check_sees_the_qr_of_jax_orthogonal_initialiser():
    init = jax.nn.initializers.orthogonal()
    keys = jax.vmap(jax.random.PRNGKey)(np.arange(2))
    text = jax.jit(jax.vmap(lambda k: init(k, (8, 8)))).lower(keys).as_text()
    assert "geqrf" in _lapack_calls(text)
