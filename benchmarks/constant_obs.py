"""The observation entries of a brax env that do not change over random steps from a reset.

Such an entry is 0 once normalised, so the policy weights it feeds never get a gradient and
the policy's Adam keeps second moments of exactly 0 there (why Humanoid's α meta-gradient was
NaN before `meta._floor_second_moments`; REPORT.md section 8).

    python benchmarks/constant_obs.py humanoid --steps 40 --seed 0
"""

import argparse

import jax
import jax.numpy as jnp
import numpy as np
from brax import envs


def unchanged(obs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(indices, values) of the columns of obs [time, entries] equal to their first row at
    every row."""
    idx = np.flatnonzero(np.all(obs == obs[0], axis=0))
    return idx, obs[0, idx]


def constant_entries(env, steps: int, seed: int) -> tuple[np.ndarray, np.ndarray, int]:
    """(indices, values, observation size): the observation entries of env (a brax env or
    its name, made with the MJX backend) equal at the reset and at every one of `steps` steps
    of uniform random actions in [-1, 1] (no auto-reset)."""
    if isinstance(env, str):
        env = envs.get_environment(env, backend="mjx")
    key_reset, key = jax.random.split(jax.random.PRNGKey(seed))
    step = jax.jit(env.step)
    state = jax.jit(env.reset)(key_reset)
    obs = [state.obs]
    for k in jax.random.split(key, steps):
        state = step(state, jax.random.uniform(k, (env.action_size,), minval=-1.0, maxval=1.0))
        obs.append(state.obs)
    o = np.asarray(jnp.stack(obs))
    return (*unchanged(o), o.shape[1])


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("env", help="a brax env name, e.g. humanoid")
    parser.add_argument("--steps", type=int, default=40)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    idx, values, size = constant_entries(args.env, args.steps, args.seed)
    print(f"{args.env}: {idx.size} of {size} observation entries unchanged over {args.steps} steps")
    for i, v in zip(idx, values, strict=True):
        print(f"  [{i}] = {v:.6g}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
