"""amf_jax: adaptive multi-model fusion intrinsic rewards for sparse-reward RL in JAX/Brax.

Public API:
- `make_trainer(cfg)`: pure `init`, `iteration`, `train` (vmappable over seeds), `collect`.
- `meta_objective(alpha, policy, batch, idx, spec)`: J(α); `jax.grad` of it is the α
  meta-gradient.
- `load_config(overrides)`: Hydra-composed, validated `TrainConfig`.
- `train(cfg)`: the host training loop (the CLI's), writing `metrics.jsonl`.
"""

import importlib
import os

# XLA:CPU's default copy insertion copies the replay buffers twice per iteration (the model
# phase samples them and the rollout writes them in one program); its region analysis does not:
# the same metrics to the bit, faster (docs/performance.md, "The CPU XLA flag"). Set here,
# before any backend exists; a flag the user gave wins, and AMF_JAX_XLA_DEFAULTS=0 leaves
# XLA_FLAGS alone. XLA:GPU ignores XLA:CPU's flags, but XLA aborts on a flag it does not know,
# so the flag is set only with the jaxlib versions it was checked with (FLAG_JAXLIB).
CPU_XLA_FLAG = "--xla_cpu_copy_insertion_use_region_analysis=true"
FLAG_JAXLIB = ("0.10.",)


def xla_flags_with_defaults(environ, jaxlib_version: str) -> str | None:
    """XLA_FLAGS with CPU_XLA_FLAG added, or None to leave XLA_FLAGS as it is (opted out,
    an untested jaxlib, or the user set the flag)."""
    flags = environ.get("XLA_FLAGS", "")
    if environ.get("AMF_JAX_XLA_DEFAULTS", "1") == "0" or not jaxlib_version.startswith(
        FLAG_JAXLIB
    ):
        return None
    if CPU_XLA_FLAG.split("=")[0] in flags:
        return None
    return f"{flags} {CPU_XLA_FLAG}".strip()


def _jaxlib_version() -> str:
    from importlib import metadata

    try:
        return metadata.version("jaxlib")
    except metadata.PackageNotFoundError:
        return ""


if (_flags := xla_flags_with_defaults(os.environ, _jaxlib_version())) is not None:
    os.environ["XLA_FLAGS"] = _flags

from amf_jax.config import TrainConfig  # noqa: E402  (after the flag: a module may make arrays)
from amf_jax.meta import MetaBatch, MetaSpec, PolicyState, meta_objective  # noqa: E402
from amf_jax.trainer import make_trainer  # noqa: E402

__version__ = "0.1.0"
__all__ = [
    "MetaBatch",
    "MetaSpec",
    "PolicyState",
    "TrainConfig",
    "load_config",
    "make_trainer",
    "meta_objective",
    "train",
]


def __getattr__(name: str):
    # Lazy, so that `python -m amf_jax.train` does not import its own module twice.
    if name == "train":
        return importlib.import_module("amf_jax.train")
    if name == "load_config":
        return importlib.import_module("amf_jax.train").load_config
    raise AttributeError(f"module 'amf_jax' has no attribute {name!r}")
