"""Data-parallel training over the local devices with `jax.sharding` (GSPMD).

The environments of the batch are split across devices along the num_envs axis; everything
else (networks, optimiser states, ensemble, replay buffer, statistics) is replicated. The
trainer's program is unchanged: XLA partitions it from the input shardings, so each device
steps its own environments and the minibatch gradients become all-reduced sums. The results
are those of one device up to float rounding (reductions are summed in another order).

One host only: `place` puts the state with `jax.device_put`; docs/performance.md ("Several
devices") says what a multi-host run would need.
"""

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

AXIS = "data"


def make_mesh(num_devices: int) -> Mesh:
    devices = jax.devices()
    if num_devices > len(devices):
        raise ValueError(f"num_devices={num_devices} but only {len(devices)} devices: {devices}")
    return Mesh(np.asarray(devices[:num_devices]), (AXIS,))


def state_shardings(state, mesh: Mesh, env_axis: int = 0):
    """NamedShardings for a TrainState: the per-environment fields (env_state and the
    discounted return of the reward normaliser) split on `env_axis`, the rest replicated.

    env_axis is 0 for one seed and 1 when seeds are vmapped (leading seed axis).
    """
    replicated = NamedSharding(mesh, PartitionSpec())
    split = NamedSharding(mesh, PartitionSpec(*([None] * env_axis), AXIS))
    shardings = jax.tree.map(lambda _: replicated, state)
    return shardings._replace(
        env_state=jax.tree.map(lambda _: split, state.env_state), discounted_return=split
    )


def place(state, num_devices: int, env_axis: int = 0):
    """Put a TrainState on `num_devices` devices, environments split across them."""
    if num_devices == 1:
        return state
    mesh = make_mesh(num_devices)
    return jax.device_put(state, state_shardings(state, mesh, env_axis))


def jit_shardings(state, num_devices: int, env_axis: int = 0) -> dict:
    """`jax.jit` keywords for a program `state -> (state, metrics)` on `num_devices` devices.

    The state comes out with the shardings it went in with (left to itself, XLA's propagation
    may choose others, e.g. split a per-env array that went in replicated, and a compiled
    program refuses an input laid out unlike its compile-time argument: the second call of
    the chunk program would fail); metrics come out replicated. Empty for one device.
    """
    if num_devices == 1:
        return {}
    mesh = make_mesh(num_devices)
    shardings = state_shardings(state, mesh, env_axis)
    return {
        "in_shardings": (shardings,),
        "out_shardings": (shardings, NamedSharding(mesh, PartitionSpec())),
    }
