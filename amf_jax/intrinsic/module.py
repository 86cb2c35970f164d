"""`method=module`: LIRPG's learned intrinsic reward r_η(s, a) ∈ [−1, 1] (Zheng et al. 2018).

r_η = tanh(MLP_η([s; a])) with MLP(64, 64, tanh) (`method.model.hidden`) of the normalised
observation the policy saw and the (clipped) action the env received; η is the meta-parameter,
learned by the same meta-step as AMF's α: the inner policy step on
r_total = ext_coef·r_ext + β·r_η, the outer objective the extrinsic surrogate at θ̃(η). Adam
at `method.meta_lr` (LIRPG's MuJoCo default for the module, 1e-4), decaying linearly.
No normalisation (16): r_η is already bounded (App. D).

App. D's variants: "Module 0" (ext_coef 0, β 1), "Module 0.01" (ext_coef 0.01, β 1), and on
InvertedPendulum ext_coef 1.0, β 0.003. configs/method/module.yaml picks per environment the
variant the paper reports as better (Module 0 on Hopper and Walker2d, Module 0.01 elsewhere);
`method.ext_coef=0` or `0.01` selects one explicitly.
"""

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from amf_jax import networks


class ModuleState(NamedTuple):
    """eta: the intrinsic-reward network η (tuple of {"w", "b"} layers)."""

    eta: Any


class ModuleInput(NamedTuple):
    """obs: [T, E, O] normalised observations; action: [T, E, A] actions the env received."""

    obs: jax.Array
    action: jax.Array


def intrinsic_reward(eta: Any, inputs: ModuleInput) -> jax.Array:
    """r_η(s, a) = tanh(MLP_η([s; a])) ∈ [−1, 1]. -> [T, E]."""
    x = jnp.concatenate([inputs.obs, inputs.action], axis=-1)
    return jnp.tanh(networks.mlp_apply(eta, x)[..., 0])


def make(cfg, obs_size: int, action_size: int) -> dict:
    sizes = (obs_size + action_size, *cfg.method.model.hidden, 1)

    def metrics(state, inputs):
        del inputs
        norm = jnp.sqrt(sum(jnp.sum(x**2) for x in jax.tree.leaves(state.eta)))
        return {"module/eta_norm": norm}

    return dict(
        init=lambda key: ModuleState(networks.mlp_init(key, sizes)),
        update=lambda state, replay_state, obs_stats, key: (state, {}),
        reward_input=lambda state, traj, obs_stats: ModuleInput(traj.obs, traj.env_action),
        fuse=intrinsic_reward,
        meta_params=lambda state: state.eta,
        with_meta_params=lambda state, p: state._replace(eta=p),
        metrics=metrics,
        learns_meta=True,
        normalize=False,
        replay_window=0,
    )
