"""How long random-action Ant episodes last, in Brax's MJX Ant and in Gym's Ant (the paper's).

Both Ants end an episode when the torso's height z leaves the healthy range [0.2, 1.0].
This records z for ``--steps`` steps of uniform random actions in [-1, 1] from ``--episodes``
reset states, without ending anything, and then finds for each healthy range the first step
at which z leaves it. That is exactly where the env would have ended the episode: neither
env's physics looks at the termination flag, only the reset after it does. Reported per
range: the median and mean episode length, how many episodes end within 150 steps, and how
many end above the range, below it, or reach ``--steps``.

Brax (``--backend brax``, needs this project's install) builds the env as the trainer does
(``amf_jax.envs.make_env``, at each ``--solver`` setting; ``--collide-all`` lets every geom
touch the floor, as Gym's do, instead of Brax's four feet) and steps its unwrapped brax env;
Gym (``--backend gym``) needs ``pip install "gymnasium[mujoco]"`` and steps ``Ant-v4``,
the model of Gym's ``Ant-v2`` (same XML and healthy range) on the ``mujoco`` bindings.

    python benchmarks/ant_episodes.py --backend brax --solver 1/4 4/50
    python benchmarks/ant_episodes.py --backend brax --collide-all \
        --out benchmarks/results/ant_episodes_brax_collide_all.json
    python benchmarks/ant_episodes.py --backend gym

Writes ``benchmarks/results/ant_episodes_<backend>.json`` (``--out`` to change).
"""

import argparse
import json
import math
import os
import platform

import numpy as np

RANGES = {"[0.2, 1.0]": (0.2, 1.0), "[0.2, inf)": (0.2, math.inf), "none": (-math.inf, math.inf)}


def first_exits(z: np.ndarray, low: float, high: float) -> dict:
    """Episode ends for heights z [steps, episodes] (z[t] after step t+1) and a healthy range.

    Returns lengths (the 1-based step of the first z outside [low, high], or ``steps`` when
    z never leaves it) and each episode's cause: "high", "low" or "limit".
    """
    steps = z.shape[0]
    outside = (z < low) | (z > high)
    left = outside.any(axis=0)
    first = np.where(left, outside.argmax(axis=0), steps - 1)  # the last step if it never left
    z_end = z[first, np.arange(z.shape[1])]
    cause = np.where(~left, "limit", np.where(z_end > high, "high", "low"))
    return {"lengths": first + 1, "cause": cause}


def summary(z: np.ndarray) -> dict:
    out = {}
    for name, (low, high) in RANGES.items():
        ends = first_exits(z, low, high)
        lengths = ends["lengths"]
        out[name] = {
            "median_length": float(np.median(lengths)),
            "mean_length": float(lengths.mean()),
            "within_150": int((lengths <= 150).sum()),
            **{c: int((ends["cause"] == c).sum()) for c in ("high", "low", "limit")},
        }
    out["max_z_median"] = float(np.median(z.max(axis=0)))
    out["min_z_median"] = float(np.median(z.min(axis=0)))
    return out


def brax_heights(args, iterations: int, ls_iterations: int) -> np.ndarray:
    import jax

    from amf_jax import envs

    env = envs.make_env(
        "ant", delay=0, solver_iterations=iterations, ls_iterations=ls_iterations
    ).unwrapped
    if args.collide_all:  # every body geom collides with the floor, as in Gym's ant.xml
        brax_contype = np.asarray(env.sys.geom_contype)
        contype = np.ones_like(brax_contype)
        contype[0] = brax_contype[0]  # geom 0 is the floor
        env.sys = env.sys.replace(geom_contype=contype)

    @jax.jit
    def run(key):
        reset_key, act_key = jax.random.split(key)
        state = jax.vmap(env.reset)(jax.random.split(reset_key, args.episodes))

        def body(state, key_t):
            action = jax.random.uniform(
                key_t, (args.episodes, env.action_size), minval=-1.0, maxval=1.0
            )
            state = jax.vmap(env.step)(state, action)
            return state, state.pipeline_state.q[:, 2]  # the free joint's z: torso height

        _, z = jax.lax.scan(body, state, jax.random.split(act_key, args.steps))
        return z

    return np.asarray(run(jax.random.PRNGKey(args.seed)))


def gym_heights(args) -> np.ndarray:
    import gymnasium as gym

    env = gym.make("Ant-v4").unwrapped  # unwrapped: no TimeLimit, no termination check
    rng = np.random.default_rng(args.seed)
    z = np.empty((args.steps, args.episodes))
    for episode in range(args.episodes):
        env.reset(seed=args.seed + episode)
        for t in range(args.steps):
            env.step(rng.uniform(-1.0, 1.0, env.action_space.shape))
            z[t, episode] = env.data.qpos[2]
    return z


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--backend", choices=("brax", "gym"), required=True)
    parser.add_argument("--solver", nargs="+", default=["1/4"], help="brax only: iters/ls")
    parser.add_argument(
        "--collide-all",
        action="store_true",
        help="brax only: every geom collides with the floor (Brax's ant.xml: only the feet)",
    )
    parser.add_argument("--episodes", type=int, default=64)
    parser.add_argument("--steps", type=int, default=1000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", default=None)
    args = parser.parse_args(argv)

    result = {
        "backend": args.backend,
        "episodes": args.episodes,
        "steps": args.steps,
        "seed": args.seed,
        "machine": platform.machine(),
        "settings": {},
    }
    if args.backend == "gym":
        import gymnasium
        import mujoco

        result["versions"] = {"gymnasium": gymnasium.__version__, "mujoco": mujoco.__version__}
        settings = {"Ant-v4": gym_heights(args)}
    else:
        import brax
        import mujoco
        from bench_env import _parse_solver  # a sibling script; needs jax, as brax does

        result["versions"] = {"brax": brax.__version__, "mujoco": mujoco.__version__}
        result["collide_all"] = args.collide_all
        settings = {}
        for text in args.solver:
            iterations, ls_iterations = _parse_solver(text)
            name = f"mjx {text}" + (", all geoms collide" if args.collide_all else "")
            settings[name] = brax_heights(args, iterations, ls_iterations)
    for name, z in settings.items():
        result["settings"][name] = summary(z)
        print(name, json.dumps(result["settings"][name]), flush=True)

    out = args.out or os.path.join(
        os.path.dirname(__file__), "results", f"ant_episodes_{args.backend}.json"
    )
    with open(out, "w") as f:
        json.dump(result, f, indent=1)
        f.write("\n")
    print("wrote", out)


if __name__ == "__main__":
    main()
