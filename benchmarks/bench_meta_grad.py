"""Compile and run time of one jitted α meta-gradient (and the full α step) at the paper's sizes.

    python benchmarks/bench_meta_grad.py [--repeats 20]

Paper sizes: batch 2048 = 16 envs × 128 steps, minibatch 64, K = 2, Hopper (obs 11, action 3),
policy MLP(64, 64). The meta-gradient differentiates through the α-fusion over the whole batch,
the normalisation (eq. 16), GAE (associative scan) and one simulated Adam step of the policy.
Writes benchmarks/results/meta_grad_<platform>.json.
"""

import argparse
import json
import statistics
import time
from pathlib import Path

import jax
import jax.numpy as jnp

from amf_jax import fusion, meta, networks, ppo


def problem(t=128, e=16, o=11, a=3, k=2, minibatch=64):
    keys = iter(jax.random.split(jax.random.PRNGKey(0), 16))
    net = networks.make_policy(o, a)
    params = net.init(next(keys))
    tx = ppo.make_optimizer(3e-4, 0.5, 10_000)
    obs = jax.random.normal(next(keys), (t, e, o))
    mean, log_std = net.apply(params, obs)
    action = mean + jnp.exp(log_std) * jax.random.normal(next(keys), mean.shape)
    batch = meta.MetaBatch(
        obs=obs,
        action=action,
        log_prob=networks.gaussian_log_prob(mean, log_std, action),
        reward=jax.random.normal(next(keys), (t, e)),
        termination=(jax.random.uniform(next(keys), (t, e)) < 0.02).astype(jnp.float32),
        truncation=jnp.zeros((t, e)),
        value=jax.random.normal(next(keys), (t, e)),
        next_value=jax.random.normal(next(keys), (t, e)),
        ext_advantage=jax.random.normal(next(keys), (t, e)),
        intrinsic_input=jax.random.normal(next(keys), (k, t, e)),
    )
    spec = meta.MetaSpec(
        policy_apply=net.apply,
        policy_tx=tx,
        fuse=lambda alpha, r: fusion.alpha_fuse(r, alpha, axis=0),
        beta=0.02,
    )
    idx = jax.random.permutation(next(keys), t * e)[:minibatch]
    return meta.PolicyState(params, tx.init(params)), batch, idx, spec


def timed(fn, args, repeats):
    t0 = time.perf_counter()
    compiled = jax.jit(fn).lower(*args).compile()
    compile_s = time.perf_counter() - t0
    jax.block_until_ready(compiled(*args))
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        jax.block_until_ready(compiled(*args))
        times.append(time.perf_counter() - t)
    return compile_s, statistics.median(times), min(times)


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=20)
    parser.add_argument("--out", default="benchmarks/results")
    args = parser.parse_args()
    policy, batch, idx, spec = problem()
    alpha = jnp.asarray(0.0)
    meta_tx = meta.make_meta_optimizer(0.01, 10_000)
    opt = meta_tx.init(alpha)

    def grad_fn(alpha, policy, batch, idx):
        return jax.grad(meta.meta_objective)(alpha, policy, batch, idx, spec)

    def objective_fn(alpha, policy, batch, idx):
        return meta.meta_objective(alpha, policy, batch, idx, spec)

    def step_fn(alpha, opt, policy, batch, idx):
        return meta.meta_step(alpha, opt, policy, batch, idx, spec, meta_tx)

    results = {}
    for name, fn, fargs in (
        ("objective", objective_fn, (alpha, policy, batch, idx)),
        ("grad", grad_fn, (alpha, policy, batch, idx)),
        ("alpha_step", step_fn, (alpha, opt, policy, batch, idx)),
    ):
        c, med, best = timed(fn, fargs, args.repeats)
        results[name] = {"compile_s": c, "run_s_median": med, "run_s_min": best}
    device = jax.devices()[0]
    record = {
        "sizes": {"T": 128, "E": 16, "K": 2, "minibatch": 64, "obs": 11, "action": 3},
        "jax": jax.__version__,
        "device": device.device_kind,
        "platform": device.platform,
        "results": results,
    }
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / f"meta_grad_{device.platform}.json").write_text(json.dumps(record, indent=2))
    print(f"{'what':12s} {'compile_s':>10s} {'median_ms':>10s} {'min_ms':>8s}")
    for name, r in results.items():
        print(
            f"{name:12s} {r['compile_s']:10.2f} {1e3 * r['run_s_median']:10.2f} "
            f"{1e3 * r['run_s_min']:8.2f}"
        )


if __name__ == "__main__":
    main()
