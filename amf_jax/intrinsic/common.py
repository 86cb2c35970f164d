"""Pieces the intrinsic methods share: the newest replay window, an Adam fit over shuffled
minibatches (one `lax.scan`) written for one network and batched with `vmap` at the call site,
and the contract's fields of a one-bonus method. Their MLP is `networks.mlp_init`/`mlp_apply`."""

from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import optax

from amf_jax import networks, ppo, replay

mlp_apply = networks.mlp_apply  # re-exported: the method tests call common.mlp_apply


def newest(state: replay.ReplayState, n: int) -> replay.Transitions:
    """The n most recently pushed transitions (oldest first). Leaves [n, ...].

    While the buffer holds fewer than n, the window wraps into unfilled (zero) slots; the
    trainer's warm-up fills far more than one window before the first model phase.
    """
    capacity = state.obs.shape[0]
    idx = (state.insert - n + jnp.arange(n)) % capacity
    return replay.Transitions(state.obs[idx], state.action[idx], state.next_obs[idx])


def fit(
    params: Any,
    opt_state: Any,
    tx: optax.GradientTransformation,
    loss_fn: Callable[[Any, Any], jax.Array],
    data: Any,
    key: jax.Array,
    epochs: int,
    minibatch_size: int,
) -> tuple[Any, Any, jax.Array]:
    """`epochs` passes of Adam (or any `tx`) over `data` in shuffled minibatches.

    Args:
      params, opt_state: the network and its optimiser state.
      tx: the optimiser.
      loss_fn: loss_fn(params, minibatch) -> [] (minibatch: leaves [M, ...]).
      data: pytree of [N, ...] leaves; N must be a multiple of minibatch_size.
      key: PRNG key for the shuffles.

    Returns:
      (params, opt_state, mean minibatch loss over the phase).
    """
    n = jax.tree.leaves(data)[0].shape[0]
    idx = ppo.minibatch_indices(key, n, minibatch_size, epochs)

    def step(carry, i):
        p, s = carry
        loss, g = jax.value_and_grad(loss_fn)(p, jax.tree.map(lambda a: a[i], data))
        updates, s = tx.update(g, s, p)
        return (optax.apply_updates(p, updates), s), loss

    (params, opt_state), losses = jax.lax.scan(step, (params, opt_state), idx)
    return params, opt_state, jnp.mean(losses)


def bonus_method(init: Callable, update: Callable, reward_input: Callable) -> dict:
    """The contract's fields for a method with one bonus and no meta-parameters.

    reward_input returns [1, T, E]; the "fusion" of one value is the value itself. The state
    must have a `meta` placeholder field so the meta-parameter structure is fixed.
    """
    return dict(
        init=init,
        update=update,
        reward_input=reward_input,
        fuse=lambda meta_params, inputs: inputs[0],
        meta_params=lambda state: state.meta,
        with_meta_params=lambda state, p: state._replace(meta=p),
        learns_meta=False,
    )
