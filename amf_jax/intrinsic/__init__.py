"""Intrinsic-reward methods behind one contract, registered by name (DESIGN.md §3).

Every method is a factory `make(cfg, obs_size, action_size) -> IntrinsicModule`:

- `init(key) -> state`: a NamedTuple of arrays with a fixed structure.
- `update(state, replay_state, obs_stats, key) -> (state, metrics)`: the model phase.
- `reward_input(state, traj, obs_stats) -> [K, T, E]`: per-model values the fusion fuses,
  computed without gradient (for AMF the r^j of eq. 15).
- `fuse(meta_params, inputs [K, T, E]) -> [T, E]`: the fusion before the normalisation (16).
- `meta_params(state)` / `with_meta_params(state, p)`: the meta-learned parameters (α).
- `learns_meta`: whether the trainer takes meta-steps on them.
"""

from collections.abc import Callable
from typing import Any, NamedTuple

from amf_jax.intrinsic import amf, none


class IntrinsicModule(NamedTuple):
    init: Callable
    update: Callable
    reward_input: Callable
    fuse: Callable
    meta_params: Callable
    with_meta_params: Callable
    learns_meta: bool


REGISTRY: dict[str, Callable[..., Any]] = {"amf": amf.make, "ppo": none.make}


def make(cfg, obs_size: int, action_size: int) -> IntrinsicModule:
    """The intrinsic module named by `cfg.method.name` (a validated TrainConfig)."""
    try:
        factory = REGISTRY[cfg.method.name]
    except KeyError:
        raise ValueError(
            f"unknown method {cfg.method.name!r}; allowed: {', '.join(REGISTRY)}"
        ) from None
    return IntrinsicModule(**factory(cfg, obs_size, action_size))
