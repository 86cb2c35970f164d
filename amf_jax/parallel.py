"""Data-parallel training over the local devices with `jax.sharding` (GSPMD).

The environments of the batch are split across devices along the num_envs axis; everything
else (networks, optimiser states, ensemble, replay buffer, statistics) is replicated. The
trainer's program is unchanged: XLA partitions it from the input shardings, so each device
steps its own environments and the minibatch gradients become all-reduced sums. The results
are those of one device up to float rounding (reductions are summed in another order).

Multi-host (not tested here): start the same command on every host after
`jax.distributed.initialize(coordinator_address, num_processes, process_id)`; `jax.devices()`
then lists every host's devices and the same mesh spans them.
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
    """NamedShardings for a TrainState: env_state split on `env_axis`, the rest replicated.

    env_axis is 0 for one seed and 1 when seeds are vmapped (leading seed axis).
    """
    replicated = NamedSharding(mesh, PartitionSpec())
    split = NamedSharding(mesh, PartitionSpec(*([None] * env_axis), AXIS))
    shardings = jax.tree.map(lambda _: replicated, state)
    return shardings._replace(env_state=jax.tree.map(lambda _: split, state.env_state))


def place(state, num_devices: int, env_axis: int = 0):
    """Put a TrainState on `num_devices` devices, environments split across them."""
    if num_devices == 1:
        return state
    mesh = make_mesh(num_devices)
    return jax.device_put(state, state_shardings(state, mesh, env_axis))
