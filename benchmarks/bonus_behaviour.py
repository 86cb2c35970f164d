"""What the intrinsic bonus pays for, read from the newest checkpoint of runs.

    python benchmarks/bonus_behaviour.py RUN_DIR [RUN_DIR ...] [--rollouts 8] [--out FILE]

A RUN_DIR is a plain run or one variant of a sweep (`SWEEP/method.center=1`). For each seed,
`--rollouts` fresh rollouts of the checkpointed policy (the checkpoint's models and α, no
update between them), the bonus r_int on them as the learn phase computes it (eq. 16, the
`method.center` numerator included), and over those steps [N, T, E]:

- `velocity_corr`: Pearson r of r_int with the env's forward velocity (0 where either is
  constant, as in envs without one);
- `falls_z`: r_int's mean on the steps that end an episode by a fall (termination), minus
  its mean over all steps, in units of its std (0 without a fall);
- `forward_velocity`, `falls_per_1000_steps`, `reward_mean`, `reward_std`.

A bonus that pays for standing still has velocity_corr < 0 and falls_z < 0.
"""

import argparse
import json
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np


def behaviour(r_int: jax.Array, velocity: jax.Array, termination: jax.Array) -> dict:
    """The statistics above of the steps of r_int, velocity, termination (each [...], the
    same shape; termination 0/1)."""
    r, v, d = (jnp.ravel(x).astype(jnp.float32) for x in (r_int, velocity, termination))
    dr, dv = r - jnp.mean(r), v - jnp.mean(v)
    scale = jnp.sqrt(jnp.sum(dr**2) * jnp.sum(dv**2))
    falls = jnp.sum(d)
    std = jnp.std(r)
    at_falls = jnp.sum(r * d) / jnp.maximum(falls, 1.0)
    return {
        "velocity_corr": jnp.where(
            scale > 0, jnp.sum(dr * dv) / jnp.where(scale > 0, scale, 1.0), 0.0
        ),
        "falls_z": jnp.where((falls > 0) & (std > 0), (at_falls - jnp.mean(r)) / std, 0.0),
        "forward_velocity": jnp.mean(v),
        "falls_per_1000_steps": 1000.0 * falls / r.size,
        "reward_mean": jnp.mean(r),
        "reward_std": std,
    }


def bonus(spec, state, traj) -> jax.Array:
    """r_int [T, E] of a rollout `traj` of one seed's `state`, as `phases.learn_phase` has it."""
    from amf_jax import meta, phases

    batch, _ = phases.make_batch(spec, state, traj)
    return meta.intrinsic_reward(spec.module.meta_params(state.intrinsic), batch, spec.meta)


def probe(spec, state, key: jax.Array, rollouts: int) -> dict:
    """`behaviour` of `rollouts` rollouts of one seed's `state` (scanned, state not updated
    but for its envs and replay buffer, which the rollout phase moves on)."""
    from amf_jax import phases

    def one(state, key_t):
        state, traj = phases.rollout_phase(spec, state, key_t)
        return state, (bonus(spec, state, traj), traj.forward_velocity, traj.termination)

    _, steps = jax.lax.scan(one, state, jax.random.split(key, rollouts))
    return behaviour(*steps)


def read(run_dir: Path, rollouts: int, seed: int = 0) -> dict:
    """`probe` of every seed of the newest checkpoint of `run_dir`: {key: [S] list}."""
    from amf_jax import compose, runner, train_state
    from amf_jax import trainer as trainer_lib

    cfg = compose.load_config([f"resume={run_dir}"])
    trainer = trainer_lib.make_trainer(cfg)
    init, keys = runner.seeds_init(trainer)
    host, iteration, _ = runner.restore(run_dir, jax.eval_shape(init, keys))
    spec = train_state.make_spec(trainer.config)
    fn = lambda s, k: probe(spec, s, k, rollouts)  # noqa: E731
    key = jax.random.PRNGKey(seed)
    if cfg.num_seeds > 1:
        fn, key = jax.vmap(fn), jax.random.split(key, cfg.num_seeds)
    out = jax.device_get(jax.jit(fn)(jax.device_put(host), key))
    return {
        "run_dir": str(run_dir),
        "iteration": iteration,
        "rollouts": rollouts,
        **{k: np.atleast_1d(v).tolist() for k, v in out.items()},
    }


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run_dirs", nargs="+", type=Path)
    parser.add_argument("--rollouts", type=int, default=8)
    parser.add_argument("--out", default="")
    args = parser.parse_args(argv)
    records = []
    for run_dir in args.run_dirs:
        record = read(run_dir, args.rollouts)
        records.append(record)
        means = {k: round(float(np.mean(v)), 3) for k, v in record.items() if isinstance(v, list)}
        print(f"{run_dir}: iteration {record['iteration']}, seed means {means}", flush=True)
    if args.out:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(json.dumps(records, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
