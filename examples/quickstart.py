"""From Python: build a trainer, run a few iterations, take the meta-gradient ∇_α J and plot α.

    python examples/quickstart.py --iterations 6 --out alpha.png

Uses `preset=smoke` (4 envs × 32 steps per iteration) so that it runs in a few minutes on a
CPU, compile included; any `load_config` overrides work (`--override env=ant ...`). Two
programs are compiled: the iterations (one `lax.scan`) and the meta-gradient.
"""

import argparse
import functools
import sys

import jax
import jax.numpy as jnp
import matplotlib

matplotlib.use("Agg")  # a file, no display needed
import matplotlib.pyplot as plt  # noqa: E402

import amf_jax  # noqa: E402


def run(iterations: int, overrides: list[str], seed: int = 0) -> dict:
    """Train `iterations` iterations (the warm-up's first) and take ∇_α J at the end.

    Returns the α of every training iteration, the final α and ∇_α J there."""
    cfg = amf_jax.load_config(["env=hopper", "method=amf", "preset=smoke", *overrides])
    trainer = amf_jax.make_trainer(cfg)

    @jax.jit
    def train(state):
        return jax.lax.scan(lambda s, _: trainer.iteration(s), state, None, length=iterations)

    @jax.jit
    def meta_gradient(state):
        # The iteration's batch (model phase + one rollout), then J(α) on its first minibatch.
        state, batch = trainer.collect(state)
        idx = jnp.arange(cfg.ppo.minibatch_size)
        alpha = state.intrinsic.alpha
        grad = jax.grad(amf_jax.meta_objective)(alpha, state.policy, batch, idx, trainer.meta_spec)
        return alpha, grad

    say = functools.partial(print, file=sys.stderr, flush=True)  # progress; the result: stdout
    say(f"compiling and running init and {iterations} iterations ({cfg.env.name}, one program)")
    state = jax.jit(trainer.init)(jax.random.PRNGKey(seed))
    state, metrics = train(state)
    say("compiling and taking the meta-gradient (model phase + one rollout, then ∇_α J)")
    alpha, grad = meta_gradient(state)
    training = metrics["warmup"] == 0
    return {
        "steps": [int(s) for s in metrics["env_steps"][training]],
        "alpha": [float(a) for a in metrics["amf/alpha"][training]],
        "final_alpha": float(alpha),
        "grad": float(grad),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--iterations", type=int, default=6, help="warm-up included")
    parser.add_argument("--out", default="alpha.png")
    parser.add_argument("--override", nargs="*", default=[], help="load_config overrides")
    args = parser.parse_args()
    out = run(args.iterations, args.override)
    fig, ax = plt.subplots(figsize=(5, 3))
    ax.plot(out["steps"], out["alpha"], marker="o")
    ax.set(xlabel="training env steps", ylabel="α", title="α, meta-learned (delayed Hopper)")
    fig.tight_layout()
    fig.savefig(args.out, dpi=100)
    print(f"alpha {out['final_alpha']:.6g}  grad_alpha_J {out['grad']:.6g}  plot {args.out}")


if __name__ == "__main__":
    main()
