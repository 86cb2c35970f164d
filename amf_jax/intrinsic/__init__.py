"""Intrinsic-reward methods behind one contract, registered by name (docs/design.md §2–3).

Every method is a factory `make(cfg, obs_size, action_size) -> dict` of the fields of
:class:`IntrinsicModule`, which :func:`make` completes with the defaults of the optional ones.
One meta-step (`meta.meta_step`) serves every method with `learns_meta`; the trainer has no
method-specific code path.
"""

from collections.abc import Callable
from typing import Any, NamedTuple

import jax.numpy as jnp

from amf_jax.intrinsic import (
    amf,
    amf_mse,
    amf_nn,
    disagreement,
    hashing,
    icm,
    module,
    none,
    surprise,
)


class IntrinsicModule(NamedTuple):
    """One intrinsic-reward method as pure functions and static flags.

    - `init(key) -> state`: a NamedTuple of arrays with a fixed structure.
    - `update(state, replay_state, obs_stats, key) -> (state, metrics)`: the model phase,
      before the rollout (Alg. 1 line 8). Methods the paper runs without a replay buffer
      (curiosity, infogain, disagreement) train on its newest transitions only, i.e. the
      previous rollout.
    - `reward_input(state, traj, obs_stats) -> inputs`: what the fusion fuses, without
      gradient; [K, T, E] for the model-error methods (for AMF the r^j of eq. 15), any pytree
      otherwise.
    - `fuse(meta_params, inputs) -> [T, E]`: the intrinsic reward before the normalisation
      (16); the meta-gradient flows through it into `meta_params`.
    - `meta_params(state)` / `with_meta_params(state, p)`: the meta-learned parameters (α, the
      fusion network ξ, the module's η: any pytree; a placeholder where nothing is learned).
    - `metrics(state, inputs) -> dict` (optional): flat dict of scalar (or [K]) arrays.
    - `diagnostics(state, traj, obs_stats) -> dict` (optional, default none): metrics that
      need the rollout itself (AMF's decomposition of r^j into its ensemble and progress
      parts).
    - `learns_meta`: whether the trainer takes meta-steps on `meta_params`.
    - `normalize` (optional, default True): whether eq. 16 applies (False for the LIRPG
      module, whose r_η is already in [−1, 1], App. D).
    - `replay_window` (optional, default None): how many of the newest transitions `update`
      reads, or None where it samples the whole buffer. The trainer then keeps only that many
      (at least one rollout) instead of `replay_capacity`: 0 for PPO and the module, which
      read none, the model batch for curiosity, infogain and disagreement. The results are
      the same; the state, its checkpoints and a sweep's memory lose the unread buffer.
    """

    init: Callable
    update: Callable
    reward_input: Callable
    fuse: Callable
    meta_params: Callable
    with_meta_params: Callable
    metrics: Callable
    diagnostics: Callable
    learns_meta: bool
    normalize: bool
    replay_window: int | None


REGISTRY: dict[str, Callable[..., Any]] = {
    "amf": amf.make,
    "amf_mse": amf_mse.make,
    "amf_nn": amf_nn.make,
    "curiosity": icm.make_curiosity,
    "disagreement": disagreement.make,
    "hashing": hashing.make,
    "infogain": icm.make_infogain,
    "module": module.make,
    "ppo": none.make,
    "surprise": surprise.make,
}


def input_metrics(state, inputs) -> dict:
    """Default metrics: the batch mean of each of the K inputs, when they are one [K, T, E]."""
    del state
    if hasattr(inputs, "ndim") and inputs.ndim == 3:
        return {"intrinsic/input_mean": jnp.mean(inputs, axis=(1, 2))}
    return {}


def make(cfg, obs_size: int, action_size: int) -> IntrinsicModule:
    """The intrinsic module named by `cfg.method.name` (a validated TrainConfig)."""
    try:
        factory = REGISTRY[cfg.method.name]
    except KeyError:
        raise ValueError(
            f"unknown method {cfg.method.name!r}; allowed: {', '.join(REGISTRY)}"
        ) from None
    fields = {
        "metrics": input_metrics,
        "diagnostics": lambda *_: {},
        "normalize": True,
        "replay_window": None,
    }
    fields.update(factory(cfg, obs_size, action_size))
    return IntrinsicModule(**fields)
