"""Env steps per second of the raw simulator, this trainer (ppo, amf K=2, K=3) and Brax's PPO.

    python benchmarks/throughput.py                 # CPU, paper settings, delayed Hopper
    python benchmarks/throughput.py --device gpu --preset fast

All in one process and one run, so the ratios share the machine's load:
(a) raw: the vmapped delayed MJX env with random actions, `--unroll` steps per call (the floor);
(b) `method=ppo`, (c) `method=amf` with K = 2 and K = 3: one jitted chunk of `--iterations`
    training iterations, after the warm-up; (a)-(c) are compiled first, then timed call by
    call, interleaved, `--repeats` times before Brax's run and `--repeats` times after it, and
    their rate is over the median call of both rounds (each round's own is kept too), so a
    change of load on a shared machine during Brax's run shows and is shared;
(d) Brax's own PPO (`brax.training.agents.ppo.train`) at matched settings: the same MJX env and
    solver (without the delay wrapper, which Brax's training wrappers would double), num_envs,
    2048 env steps per iteration (paper: batch_size=1 × num_minibatches=32 unrolls of 64),
    10 epochs of 32 minibatches of 64, MLP(64, 64) tanh networks. Brax 0.14.2 calls
    `jax.device_put_replicated`, which JAX removed; this script provides it (here only, never
    in the package) before importing Brax. Its rate is the median of Brax's own
    `training/sps` over its epochs 3 to `--brax-epochs`: its second epoch, too, holds a one-off
    cost. After each of those epochs (a)-(c) are timed once more, so each has a rate beside
    each of Brax's epochs; `ratio_to_brax` is the median over those epochs of their ratio, the
    comparison that a load changing during Brax's run does not skew.
Compile time and steady-state rate are reported separately. JSON goes to
benchmarks/results/throughput_<platform>.json (`throughput_<platform>_<preset>.json` for a
preset other than paper) with machine, device, versions and git commit, rewritten after each
part so that a run cut short keeps what it measured.
"""

import argparse
import dataclasses
import functools
import json
import os
import platform
import statistics
import subprocess
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from bench_env import _make_rollout  # noqa: E402

from amf_jax import train as train_mod  # noqa: E402
from amf_jax import trainer as trainer_lib  # noqa: E402


def _median_time(fn, *args, repeats):
    times = []
    out = None
    for _ in range(repeats):
        t = time.perf_counter()
        out = jax.block_until_ready(fn(*args))
        times.append(time.perf_counter() - t)
    return out, statistics.median(times)


def bench_raw(cfg):
    """Compile the raw rollout; -> (compile_s, steps per call, a function timing one call)."""
    env = trainer_lib.make_env(cfg.env)
    keys = jax.random.split(jax.random.PRNGKey(0), cfg.num_envs)
    t0 = time.perf_counter()
    state = jax.block_until_ready(jax.jit(jax.vmap(env.reset))(keys))
    rollout = jax.jit(_make_rollout(env, cfg.unroll_length))
    key = jax.random.PRNGKey(1)
    compiled = rollout.lower(state, key).compile()
    compile_s = time.perf_counter() - t0
    state, _ = jax.block_until_ready(compiled(state, key))
    return compile_s, cfg.batch_size, lambda: _median_time(compiled, state, key, repeats=1)[1]


def bench_trainer(cfg, iterations):
    """Compile a chunk of `iterations` training iterations past the warm-up; -> (compile_s,
    steps per call, a function timing one call)."""
    trainer = trainer_lib.make_trainer(cfg)
    t0 = time.perf_counter()
    state = jax.jit(trainer.init)(jax.random.PRNGKey(0))
    # Past the warm-up, so every iteration of the chunk learns.
    state = state._replace(iteration=state.iteration + cfg.warmup_batches)

    def chunk(state):
        return jax.lax.scan(lambda s, _: trainer.iteration(s), state, None, length=iterations)

    compiled = jax.jit(chunk).lower(state).compile()
    compile_s = time.perf_counter() - t0
    state, _ = jax.block_until_ready(compiled(state))  # first call: buffers, autotuning
    timer = lambda: _median_time(lambda s: compiled(s)[1], state, repeats=1)[1]  # noqa: E731
    return compile_s, iterations * cfg.batch_size, timer


def _install_device_put_replicated():
    """Brax 0.14.2's PPO calls jax.device_put_replicated (removed from JAX): provide it."""
    if hasattr(jax, "device_put_replicated"):
        return

    def device_put_replicated(x, devices):
        def rep(a):
            a = jnp.asarray(a)
            stacked = jnp.stack([a] * len(devices))
            if hasattr(jax.sharding, "PmapSharding"):  # jax 0.10; gone in 0.11
                sharding = jax.sharding.PmapSharding.default(stacked.shape, 0, devices)
                return jax.device_put(stacked, sharding)
            return jax.device_put(stacked, devices[0])  # pmap over one device shards it

        return jax.tree.map(rep, x)

    jax.device_put_replicated = device_put_replicated


# Brax's first epochs that hold one-off costs: not only its first but also its second, most
# likely a recompile (cause not found): on this CPU its training/sps was 226 against
# 7,500-11,700 for epochs 3-5. Its steady state is the epochs after them.
BRAX_WARM_EPOCHS = 2


def bench_brax(cfg, iterations, epochs=8, between=None):
    """Brax's PPO for `epochs` epochs of `iterations` training iterations; `between(epoch)`,
    if given, runs after each steady epoch (past `BRAX_WARM_EPOCHS`; its time kept out of
    Brax's)."""
    _install_device_put_replicated()
    import flax.linen as nn
    from brax import envs as brax_envs
    from brax.training.agents.ppo import networks as ppo_networks
    from brax.training.agents.ppo import train as brax_ppo

    env = brax_envs.get_environment(cfg.env.name, backend="mjx")
    env.sys = env.sys.tree_replace(  # the same solver setting as amf_jax.envs
        {"opt.iterations": cfg.env.solver_iterations, "opt.ls_iterations": cfg.env.ls_iterations}
    )
    # paper: unrolls of 64, 32 minibatches of 1 x 64; fast: unrolls of 16, 8 of 256 x 16.
    unroll = min(64, cfg.unroll_length)
    num_minibatches = cfg.batch_size // cfg.ppo.minibatch_size
    batch = cfg.ppo.minibatch_size // unroll  # trajectories per minibatch
    stamps = []
    t0 = time.perf_counter()
    paused = 0.0  # seconds spent in `between`, kept out of the stamps

    def progress(step, metrics):
        nonlocal paused
        stamps.append((step, time.perf_counter() - t0 - paused, metrics.get("training/sps")))
        epoch = len(stamps) - 1  # stamps[0]: the initial eval
        if between is not None and epoch > BRAX_WARM_EPOCHS:
            start = time.perf_counter()
            between(epoch)
            paused += time.perf_counter() - start

    network = functools.partial(
        ppo_networks.make_ppo_networks,
        policy_hidden_layer_sizes=tuple(cfg.ppo.hidden),
        value_hidden_layer_sizes=tuple(cfg.ppo.hidden),
        activation=nn.tanh,
    )
    steps_per_iter = batch * num_minibatches * unroll
    brax_ppo.train(
        environment=env,
        num_timesteps=steps_per_iter * iterations * epochs,
        num_evals=epochs + 1,
        episode_length=cfg.env.episode_length,
        num_envs=cfg.num_envs,
        unroll_length=unroll,
        batch_size=batch,
        num_minibatches=num_minibatches,
        num_updates_per_batch=cfg.ppo.epochs,
        network_factory=network,
        learning_rate=cfg.ppo.policy_lr,
        entropy_cost=cfg.ppo.ent_coef,
        discounting=cfg.ppo.gamma,
        gae_lambda=cfg.ppo.gae_lambda,
        clipping_epsilon=cfg.ppo.clip,
        normalize_observations=True,
        num_eval_envs=cfg.num_envs,
        progress_fn=progress,
        seed=0,
    )
    # stamps: after the initial eval, then after each epoch.
    times = [t for _, t, _ in stamps]
    walls = np.diff(times).tolist()  # per epoch, its eval included
    steady = slice(BRAX_WARM_EPOCHS, None)
    wall = statistics.median(walls[steady])
    return {
        "compile_s": times[BRAX_WARM_EPOCHS] - times[0] - BRAX_WARM_EPOCHS * wall,
        "sps": statistics.median(float(r) for _, _, r in stamps[1:][steady]),
        "sps_wall_with_eval": steps_per_iter * iterations / wall,
        "sps_by_epoch": [float(r) for _, _, r in stamps[1:]],
        "epochs": epochs,
        "steps_per_iteration": steps_per_iter,
        "unroll_length": unroll,
        "batch_size": batch,
        "num_minibatches": num_minibatches,
        "note": f"sps: median of Brax's own training/sps (training only) over epochs 3-{epochs} "
        f"of {iterations} iterations each (epochs 1 and 2 compile); sps_wall_with_eval: the "
        "same epochs timed by wall clock between progress callbacks, eval rollouts included",
    }


def _cpu_model():
    """The CPU's model name (Linux's /proc/cpuinfo), else what `platform` knows."""
    try:
        lines = Path("/proc/cpuinfo").read_text().splitlines()
    except OSError:
        lines = []
    names = (line.split(":", 1)[1].strip() for line in lines if line.startswith("model name"))
    return next(names, platform.processor() or platform.machine())


def _git_commit():
    """`$AMF_GIT_COMMIT` if set (the device machine's copy of the tree has no .git, or a stale
    one), else HEAD."""
    if os.environ.get("AMF_GIT_COMMIT"):
        return os.environ["AMF_GIT_COMMIT"]
    try:
        return subprocess.run(
            ["git", "rev-parse", "HEAD"], capture_output=True, text=True, check=True
        ).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return None


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--env", default="hopper")
    parser.add_argument("--preset", default="paper")
    parser.add_argument("--device", default="cpu", choices=("cpu", "gpu"))
    parser.add_argument("--iterations", type=int, default=3, help="iterations per timed chunk")
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--skip", nargs="*", default=[], help="skip: raw ppo amf2 amf3 brax")
    parser.add_argument("--brax-epochs", type=int, default=8, help="Brax's epochs (>= 3)")
    parser.add_argument("--out", default="benchmarks/results")
    args = parser.parse_args()
    if args.brax_epochs <= BRAX_WARM_EPOCHS:
        parser.error(
            f"--brax-epochs {args.brax_epochs}: at least {BRAX_WARM_EPOCHS + 1} "
            f"(its first {BRAX_WARM_EPOCHS} hold one-off costs)"
        )
    if jax.devices()[0].platform != args.device:
        raise SystemExit(f"--device {args.device} but JAX runs on {jax.devices()[0].platform}")
    base = train_mod.load_config([f"env={args.env}", f"preset={args.preset}"])
    ppo_cfg = train_mod.load_config([f"env={args.env}", f"preset={args.preset}", "method=ppo"])
    amf3_cfg = dataclasses.replace(base, method=dataclasses.replace(base.method, num_models=3))
    ours = {
        "raw": lambda: bench_raw(base),
        "ppo": lambda: bench_trainer(ppo_cfg, args.iterations),
        "amf2": lambda: bench_trainer(base, args.iterations),
        "amf3": lambda: bench_trainer(amf3_cfg, args.iterations),
    }
    results = {}
    device = jax.devices()[0]
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    name = "" if args.preset == "paper" else f"_{args.preset}"
    path = out / f"throughput_{device.platform}{name}.json"
    record = {
        "env": args.env,
        "preset": args.preset,
        "num_envs": base.num_envs,
        "batch_size": base.batch_size,
        "results": results,
        "machine": platform.node(),
        "cpu": _cpu_model(),
        "cpu_count": os.cpu_count(),
        "loadavg": None,
        "device": device.device_kind,
        "platform": device.platform,
        "versions": {"jax": jax.__version__, "python": platform.python_version()},
        "git_commit": _git_commit(),
        "note": "sps of raw/ppo/amf2/amf3: env steps over the median time of one call, over "
        "--repeats calls before Brax's run and --repeats after it, the parts interleaved call "
        "by call (sps_before_brax, sps_after_brax: each round's own median); "
        "sps_beside_brax_epochs: one call after each of Brax's steady epochs (3 on), and "
        "ratio_to_brax the median over those epochs of that rate over Brax's training/sps",
    }

    def save():  # rewritten after each part, so a run cut short keeps what it measured
        path.write_text(json.dumps(dict(record, loadavg=os.getloadavg()), indent=2))

    timers, times = {}, {}
    for part, make in ours.items():
        if part in args.skip:
            continue
        compile_s, steps, timers[part] = make()
        results[part] = {"compile_s": compile_s, "steps_per_call": steps}
        times[part] = []
        print(f"{part:6s} compile {compile_s:7.1f} s", flush=True)
        save()

    def timing_round(label):
        for i in range(args.repeats):
            for part in list(timers)[:: 1 if i % 2 == 0 else -1]:
                times[part].append(timers[part]())
        for part in timers:
            r = results[part]
            this_round = times[part][-args.repeats :]
            r[f"sps_{label}"] = r["steps_per_call"] / statistics.median(this_round)
            r["sps"] = r["steps_per_call"] / statistics.median(times[part])
            print(f"{part:6s} {label}: {r[f'sps_{label}']:10.0f} env steps/s", flush=True)
        save()

    paired = {part: [] for part in timers}  # one call per part after each of Brax's epochs

    def beside_brax(epoch):
        for part in list(timers)[:: 1 if epoch % 2 == 0 else -1]:
            paired[part].append(timers[part]())

    timing_round("before_brax")
    if "brax" not in args.skip:
        results["brax"] = bench_brax(base, args.iterations, args.brax_epochs, beside_brax)
        r = results["brax"]
        steady = r["sps_by_epoch"][BRAX_WARM_EPOCHS:]
        for part, seconds in paired.items():
            sps = [results[part]["steps_per_call"] / t for t in seconds]
            results[part]["sps_beside_brax_epochs"] = sps
            results[part]["ratio_to_brax"] = statistics.median(
                a / b for a, b in zip(sps, steady, strict=True)
            )
        print(f"brax   compile {r['compile_s']:7.1f} s   {r['sps']:10.0f} env steps/s", flush=True)
        save()
        timing_round("after_brax")
    for part, r in results.items():
        print(f"{part:6s} {r['sps']:10.0f} env steps/s (compile {r['compile_s']:.1f} s)")
    if "brax" in results:
        ref = results["brax"]["sps"]
        others = {k: v for k, v in results.items() if k != "brax"}
        print(
            "ratios to Brax PPO: "
            + ", ".join(f"{k} {v['sps'] / ref:.2f}x" for k, v in others.items())
        )
        print(
            "paired by Brax's epoch (median): "
            + ", ".join(f"{k} {v['ratio_to_brax']:.2f}x" for k, v in others.items())
        )


if __name__ == "__main__":
    main()
