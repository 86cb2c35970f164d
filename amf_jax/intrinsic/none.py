"""`method=ppo`: no intrinsic reward (K = 0 in the paper's Fig. 3c–d)."""

from typing import NamedTuple

import jax
import jax.numpy as jnp


class NoneState(NamedTuple):
    """No state beyond a placeholder meta-parameter, so the structure is fixed."""

    meta: jax.Array


def make(cfg, obs_size: int, action_size: int) -> dict:
    del cfg, obs_size, action_size

    def update(state, replay_state, obs_stats, key):
        return state, {}

    def reward_input(state, traj, obs_stats):
        return jnp.zeros((1,) + traj.reward.shape)

    return dict(
        init=lambda key: NoneState(jnp.zeros(())),
        update=update,
        reward_input=reward_input,
        fuse=lambda meta_params, inputs: jnp.zeros(inputs.shape[1:]),
        meta_params=lambda state: state.meta,
        with_meta_params=lambda state, p: state._replace(meta=p),
        learns_meta=False,
        replay_window=0,
    )
