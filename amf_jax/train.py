"""Command line and notebook entry: `python -m amf_jax.train env=ant method=amf preset=smoke`.

Hydra composes `configs/config.yaml` with the groups env, method and preset and any
`key=value` overrides; the result becomes a frozen `TrainConfig` once, here. A bad value gets
one line on stderr naming the key and what is allowed, and exit code 2.

From Python: `amf_jax.train(cfg)` (this module is callable) or `amf_jax.train.train(cfg)`
with `cfg = amf_jax.train.load_config(["env=hopper", "preset=smoke"])`.
"""

import math
import os
import sys
import time
import types
from pathlib import Path

import jax
import numpy as np
import yaml

from amf_jax import config as config_lib
from amf_jax import logging as log_lib
from amf_jax import trainer as trainer_lib

CONFIG_DIR = Path(__file__).resolve().parent.parent / "configs"
GROUPS = ("env", "method", "preset")


def group_choices(group: str) -> list[str]:
    return sorted(p.stem for p in (CONFIG_DIR / group).glob("*.yaml"))


def load_config(overrides: list[str] | None = None) -> config_lib.TrainConfig:
    """Compose the YAML configs with Hydra overrides into a validated TrainConfig.

    Raises ConfigError (a ValueError) naming the bad key.
    """
    from hydra import compose, initialize_config_dir
    from hydra.errors import HydraException
    from omegaconf import OmegaConf
    from omegaconf.errors import OmegaConfBaseException

    overrides = list(overrides or [])
    for item in overrides:
        key, sep, value = item.partition("=")
        if sep and key in GROUPS and value not in group_choices(key):
            allowed = ", ".join(group_choices(key))
            raise config_lib.ConfigError(key, f"unknown value {value!r}; allowed: {allowed}")
    try:
        with initialize_config_dir(config_dir=str(CONFIG_DIR), version_base=None):
            composed = compose("config", overrides=overrides)
        values = OmegaConf.to_container(composed, resolve=True)
    except (HydraException, OmegaConfBaseException) as err:
        first = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
        raise config_lib.ConfigError("overrides", first) from None
    return config_lib.from_dict(values)


def _chunk_length(total: int, requested: int) -> int:
    """The largest divisor of `total` not above `requested`, so every chunk compiles once."""
    return max(d for d in range(1, min(requested, total) + 1) if total % d == 0)


def train(cfg: config_lib.TrainConfig, verbose: bool = True) -> dict:
    """Run a whole training on the host loop; returns the last logged row.

    Writes `config.yaml` and `metrics.jsonl` (one row per training iteration) into
    `cfg.run_dir` and a line per chunk on stdout. Chunks are one jitted `lax.scan` each; the
    host syncs only between chunks.
    """
    trainer = trainer_lib.make_trainer(cfg)
    run_dir = Path(cfg.run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    (run_dir / "config.yaml").write_text(yaml.safe_dump(config_lib.to_dict(cfg), sort_keys=False))
    metrics_path = run_dir / "metrics.jsonl"
    if metrics_path.exists():
        metrics_path.unlink()
    writer = log_lib.JsonlWriter(str(metrics_path))
    total = trainer.total_iterations
    chunk = _chunk_length(total, cfg.log_every)

    def run_chunk(state):
        return jax.lax.scan(lambda s, _: trainer.iteration(s), state, None, length=chunk)

    seeds = cfg.seed + np.arange(cfg.num_seeds)
    if cfg.num_seeds == 1:
        init, chunk_fn = trainer.init, run_chunk
        keys = jax.random.PRNGKey(cfg.seed)
    else:  # seeds side by side in one program; seed i is the run of seed cfg.seed + i
        init, chunk_fn = jax.vmap(trainer.init), jax.vmap(run_chunk)
        keys = jax.vmap(jax.random.PRNGKey)(seeds)
    t0 = time.perf_counter()
    state = jax.jit(init)(keys)
    compiled = jax.jit(chunk_fn, donate_argnums=0).lower(state).compile()
    compile_s = time.perf_counter() - t0
    if verbose:
        print(
            f"compiled in {compile_s:.1f}s: {total} iterations ({cfg.warmup_batches} warm-up) "
            f"of {cfg.batch_size} env steps x {cfg.num_seeds} seed(s), {chunk} per chunk "
            f"-> {run_dir}",
            flush=True,
        )
    last = {}
    for _ in range(math.ceil(total / chunk)):
        t = time.perf_counter()
        state, metrics = compiled(state)
        metrics = jax.device_get(metrics)
        elapsed = time.perf_counter() - t
        sps = chunk * cfg.batch_size * cfg.num_seeds / elapsed
        per_seed = (
            [metrics]
            if cfg.num_seeds == 1
            else [jax.tree.map(lambda x, i=i: x[i], metrics) for i in range(cfg.num_seeds)]
        )
        for seed, seed_metrics in zip(seeds, per_seed, strict=True):
            for row in log_lib.rows(seed_metrics, chunk):
                row.update(seed=int(seed), sps=sps, compile_s=compile_s)
                if not row.pop("warmup"):
                    writer.write(row)
                    last = row
        if verbose and last:
            log_lib.headline(last, total)
        elif verbose:
            print(f"warm-up {int(np.max(metrics['iteration']))}/{cfg.warmup_batches}", flush=True)
    writer.close()
    return last


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    try:
        cfg = load_config(argv)
    except config_lib.ConfigError as err:
        print(f"amf_jax.train: bad config: {err}", file=sys.stderr)
        return 2
    train(cfg)
    return 0


class _CallableModule(types.ModuleType):
    """Lets `amf_jax.train(cfg)` call `train(cfg)` while `python -m amf_jax.train` stays a CLI."""

    def __call__(self, cfg: config_lib.TrainConfig, verbose: bool = True) -> dict:
        return train(cfg, verbose)


sys.modules[__name__].__class__ = _CallableModule

if __name__ == "__main__":
    os.environ.setdefault("XLA_FLAGS", "")
    sys.exit(main())
