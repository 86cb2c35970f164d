"""amf_jax: adaptive multi-model fusion intrinsic rewards for sparse-reward RL in JAX/Brax.

Public API:
- `make_trainer(cfg)`: pure `init`, `iteration`, `train` (vmappable over seeds), `collect`.
- `meta_objective(alpha, policy, batch, idx, spec)`: J(α); `jax.grad` of it is the α
  meta-gradient.
- `load_config(overrides)`: Hydra-composed, validated `TrainConfig`.
- `train(cfg)`: the host training loop (the CLI's), writing `metrics.jsonl`.
"""

import importlib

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


def __getattr__(name: str):
    # Lazy, so that `python -m amf_jax.train` does not import its own module twice.
    if name == "train":
        return importlib.import_module("amf_jax.train")
    if name == "load_config":
        return importlib.import_module("amf_jax.train").load_config
    raise AttributeError(f"module 'amf_jax' has no attribute {name!r}")
