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
import typing

# amf_jax's XLA:CPU flags, each with the jaxlib versions it was checked with (XLA aborts on a
# flag it does not know). Set here, before any backend exists; a flag the user gave wins, and
# AMF_JAX_XLA_DEFAULTS=0 leaves XLA_FLAGS alone. XLA:GPU ignores XLA:CPU's flags.
# - Region analysis: XLA:CPU's default copy insertion copies the replay buffers twice per
#   iteration (the model phase samples them and the rollout writes them in one program); its
#   region analysis does not: the same metrics to the bit, faster.
# - No reductions in YNNPACK fusions: jaxlib 0.10.2's YNNPACK crashes on some rank-7 reductions
#   (jax-ml/jax#39257, #40412, fixed upstream after 0.10.2), as the init of a Hopper sweep at the
#   paper's sizes does (variants x seeds x envs over MJX's per-body 6 x 6 blocks): SIGSEGV.
# docs/performance.md, "The CPU XLA flags", has the measurements.
CPU_XLA_FLAGS = {
    "--xla_cpu_copy_insertion_use_region_analysis=true": ("0.10.",),
    "--xla_cpu_experimental_ynn_fusion_type=-reduce": ("0.10.2",),
}


def xla_flags_with_defaults(environ, jaxlib_version: str, flags=None) -> str | None:
    """XLA_FLAGS with `flags` ({flag: jaxlib version prefixes}, default CPU_XLA_FLAGS) added
    where this jaxlib is among the flag's versions and the user did not set the flag; None to
    leave XLA_FLAGS as it is (opted out, or nothing to add)."""
    if environ.get("AMF_JAX_XLA_DEFAULTS", "1") == "0":
        return None
    given = environ.get("XLA_FLAGS", "")
    added = [
        flag
        for flag, versions in (CPU_XLA_FLAGS if flags is None else flags).items()
        if jaxlib_version.startswith(versions) and flag.split("=")[0] not in given
    ]
    return " ".join([given, *added]).strip() if added else None


def _jaxlib_version() -> str:
    from importlib import metadata

    try:
        return metadata.version("jaxlib")
    except metadata.PackageNotFoundError:
        return ""


if (_flags := xla_flags_with_defaults(os.environ, _jaxlib_version())) is not None:
    os.environ["XLA_FLAGS"] = _flags

if typing.TYPE_CHECKING:  # for type checkers; at run time the names come from __getattr__
    from amf_jax.compose import load_config
    from amf_jax.config import TrainConfig
    from amf_jax.meta import MetaBatch, MetaSpec, PolicyState, meta_objective
    from amf_jax.trainer import make_trainer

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

# Where each public name lives. They are imported on first use, so that a JAX-free module
# (`amf_jax.config`, `amf_jax.compose`, `amf_jax.variants`) imports without JAX.
_HOMES = {
    "MetaBatch": "amf_jax.meta",
    "MetaSpec": "amf_jax.meta",
    "PolicyState": "amf_jax.meta",
    "meta_objective": "amf_jax.meta",
    "TrainConfig": "amf_jax.config",
    "load_config": "amf_jax.compose",
    "make_trainer": "amf_jax.trainer",
}


def __getattr__(name: str):
    if name == "train":  # the module, which is callable (and `python -m amf_jax.train`)
        return importlib.import_module("amf_jax.train")
    if name in _HOMES:
        return getattr(importlib.import_module(_HOMES[name]), name)
    raise AttributeError(f"module 'amf_jax' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted({*globals(), *__all__})
