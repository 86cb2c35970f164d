"""Command line and notebook entry: `python -m amf_jax.train env=ant method=amf preset=smoke`.

Hydra composes `configs/config.yaml` with the groups env, method and preset and any
`key=value` overrides; the result becomes a frozen `TrainConfig` once, here. A bad value gets
one line on stderr naming the key and what is allowed, and exit code 2.

From Python: `amf_jax.train(cfg)` (this module is callable) or `amf_jax.train.train(cfg)`
with `cfg = amf_jax.train.load_config(["env=hopper", "preset=smoke"])`.
"""

import dataclasses
import datetime
import importlib.metadata
import json
import os
import shutil
import signal
import subprocess
import sys
import threading
import time
import types
import warnings
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import yaml

from amf_jax import checkpoint, parallel, progress
from amf_jax import config as config_lib
from amf_jax import logging as log_lib
from amf_jax import trainer as trainer_lib

CONFIG_DIR = Path(__file__).resolve().parent.parent / "configs"
GROUPS = ("env", "method", "preset")


def group_choices(group: str) -> list[str]:
    return sorted(p.stem for p in (CONFIG_DIR / group).glob("*.yaml"))


# Overrides that are not keys of the schema: Hydra's own, additions (checked by config._build),
# deletions, and the per-environment tables of the method YAMLs.
_NOT_SCHEMA = ("+", "~", "hydra.", "method_table")


def load_config(overrides: list[str] | None = None) -> config_lib.TrainConfig:
    """Compose the YAML configs with Hydra overrides into a validated TrainConfig.

    `resume=RUN_DIR` with nothing but host-loop keys (config.HOST_KEYS) beside it continues
    the run with its own `config.yaml`; with other overrides the composed config must equal
    the run's (`check_resume`). Raises ConfigError (a ValueError) naming the bad key.
    """
    from hydra import compose, initialize_config_dir
    from hydra.errors import HydraException
    from omegaconf import OmegaConf
    from omegaconf.errors import OmegaConfBaseException

    overrides = list(overrides or [])
    pairs = dict(item.lstrip("+").partition("=")[::2] for item in overrides)
    if pairs.get("resume") and set(pairs) <= set(config_lib.HOST_KEYS):
        values = _saved_config(Path(pairs["resume"]))
        for key, value in pairs.items():
            values[key] = yaml.safe_load(value) if key not in ("resume", "run_dir") else value
        return config_lib.from_dict(values)
    paths = config_lib.key_paths()
    for item in overrides:
        key, sep, value = item.partition("=")
        if sep and key in GROUPS and value not in group_choices(key):
            allowed = ", ".join(group_choices(key))
            raise config_lib.ConfigError(key, f"unknown value {value!r}; allowed: {allowed}")
        if sep and key not in GROUPS and key not in paths and not key.startswith(_NOT_SCHEMA):
            parent = key.rpartition(".")[0]
            level = [p[len(parent) + 1 :] if parent else p for p in paths if p.startswith(parent)]
            raise config_lib.unknown_key(key, sorted({p.partition(".")[0] for p in level}))
    try:
        with initialize_config_dir(config_dir=str(CONFIG_DIR), version_base=None):
            composed = compose("config", overrides=overrides)
        values = OmegaConf.to_container(composed, resolve=True)
    except (HydraException, OmegaConfBaseException) as err:
        first = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
        raise config_lib.ConfigError("overrides", first) from None
    return config_lib.from_dict(values)


def _is_number(value) -> bool:
    return isinstance(value, list) or isinstance(value, int | float) and not isinstance(value, bool)


def seed_mean(rows: list[dict]) -> dict:
    """The chunk's last iteration as one row for the progress line: with several seeds, the
    mean over seeds of each number (element-wise for lists, non-finite values left out) and
    `seeds`, the count; with one, that row itself."""
    last = [r for r in rows if r["iteration"] == rows[-1]["iteration"]]
    if len(last) == 1:
        return last[0]
    out = dict(last[-1], seeds=len(last))
    for key in last[-1]:
        if key in ("seed", "iteration", "env_steps"):
            continue
        values = [r.get(key) for r in last]
        present = [v for v in values if v is not None]  # a seed without an episode: None
        if not present or not all(_is_number(v) for v in present):
            continue
        arr = np.array([np.nan if v is None else v for v in values], dtype=float)
        with warnings.catch_warnings():  # all-NaN (e.g. no finished episode): NaN
            warnings.simplefilter("ignore", RuntimeWarning)
            mean = np.nanmean(arr, axis=0)
        out[key] = mean.tolist() if isinstance(present[0], list) else float(mean)
    return out


def _chunk_length(total: int, requested: int) -> int:
    """The largest divisor of `total` not above `requested`, so every chunk compiles once."""
    return max(d for d in range(1, min(requested, total) + 1) if total % d == 0)


class NonFiniteError(RuntimeError):
    """A NaN or ±Inf in a metric or the state; the run stopped before saving it."""


class Interrupted(RuntimeError):
    """SIGINT or SIGTERM arrived; a checkpoint of the last finished chunk was written."""

    def __init__(self, signum: int, message: str):
        super().__init__(message)
        self.signum = signum


# Metrics that are NaN by design: the episode statistics before the first episode ends.
NAN_ALLOWED = ("episode_return", "episode_length", "episode_time_limit")
# Test hook: after the chunk ending at this iteration is checkpointed, the host overwrites the
# policy parameters with NaN, so the next chunk's losses turn non-finite inside the program.
POISON_ENV = "AMF_JAX_TEST_POISON_AFTER"


def _config_diff(saved: dict, now: dict, prefix: str = "") -> list[str]:
    """`key (run: a, now: b)` for every leaf that differs, host-loop keys left out."""
    out = []
    for key in sorted(set(saved) | set(now)):
        name = f"{prefix}{key}"
        if name in config_lib.HOST_KEYS:
            continue
        a, b = saved.get(key, "<missing>"), now.get(key, "<missing>")
        if isinstance(a, dict) and isinstance(b, dict):
            out += _config_diff(a, b, f"{name}.")
        elif (list(a) if isinstance(a, list | tuple) else a) != (
            list(b) if isinstance(b, list | tuple) else b
        ):
            out.append(f"{name} (run: {a}, now: {b})")
    return out


def _saved_config(run_dir: Path) -> dict:
    path = run_dir / "config.yaml"
    if not path.exists():
        raise config_lib.ConfigError("resume", f"{run_dir} has no config.yaml: not a run directory")
    return yaml.safe_load(path.read_text())


def check_resume(cfg: config_lib.TrainConfig) -> config_lib.TrainConfig:
    """For `resume=RUN_DIR`: refuse (ConfigError naming the keys) unless the config equals the
    run's `config.yaml` up to the host-loop keys; the run directory becomes RUN_DIR."""
    if not cfg.resume:
        return cfg
    run_dir = Path(cfg.resume)
    diff = _config_diff(_saved_config(run_dir), config_lib.to_dict(cfg))
    if diff:
        raise config_lib.ConfigError(
            "resume", f"{run_dir} was trained with a different config: {'; '.join(diff)}"
        )
    return dataclasses.replace(cfg, run_dir=str(run_dir))


def _git_commit() -> str | None:
    try:
        root = Path(__file__).resolve().parent.parent
        git = ["git", "-C", str(root)]
        head = subprocess.run(
            [*git, "rev-parse", "HEAD"], capture_output=True, text=True, timeout=10
        )
        dirty = subprocess.run(
            [*git, "status", "--porcelain", "--untracked-files=no"],
            capture_output=True,
            text=True,
            timeout=10,
        )
    except (OSError, subprocess.SubprocessError):
        return None
    if head.returncode:
        return None
    return head.stdout.strip() + ("-dirty" if dirty.stdout.strip() else "")


def _package_version() -> str:
    """The installed distribution's version, or the package's own when run from a source tree."""
    try:
        return importlib.metadata.version("amf_jax")
    except importlib.metadata.PackageNotFoundError:
        import amf_jax

        return amf_jax.__version__


def _write_run_info(run_dir: Path, resumed_at: int | None) -> None:
    """`run_info.json`: package version, git commit, devices; one entry per start of the run."""
    path = run_dir / "run_info.json"
    info = json.loads(path.read_text()) if resumed_at is not None and path.exists() else {}
    info.setdefault("starts", []).append(
        {
            "time": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
            "resumed_at_iteration": resumed_at,
            "amf_jax": _package_version(),
            "git_commit": _git_commit(),
            "jax": jax.__version__,
            "devices": [str(d) for d in jax.devices()],
            "argv": sys.argv,
        }
    )
    path.write_text(json.dumps(info, indent=1) + "\n")


def _truncate_metrics(path: Path, iteration: int) -> int:
    """Keep the rows up to `iteration` (those the checkpoint saw); returns how many were kept."""
    if not path.exists():
        return 0
    kept = [
        line for line in path.read_text().splitlines() if json.loads(line)["iteration"] <= iteration
    ]
    tmp = path.with_suffix(".jsonl.tmp")
    tmp.write_text("".join(line + "\n" for line in kept))
    os.replace(tmp, path)
    return len(kept)


class _Signals:
    """SIGINT/SIGTERM set a flag the host loop reads between chunks; a second one of the same
    signal acts at once (KeyboardInterrupt / termination). Only in the main thread."""

    def __init__(self):
        self.received: int | None = None
        self._old = {}

    def __enter__(self):
        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGINT, signal.SIGTERM):
                self._old[sig] = signal.signal(sig, self._handle)
        return self

    def _handle(self, signum, frame):
        if self.received == signum:
            signal.signal(signum, self._old.get(signum, signal.SIG_DFL))
            signal.raise_signal(signum)
        self.received = signum

    def __exit__(self, *exc):
        for sig, handler in self._old.items():
            signal.signal(sig, handler)


# An iteration's phases in the order they run (trainer.py), so the earliest one is named first.
PHASE_ORDER = ("model/", "rollout/", "intrinsic/", "meta/", "ppo/", "ext/", "amf/")


def _phase_order(key: str) -> tuple[int, str]:
    rank = [i for i, prefix in enumerate(PHASE_ORDER) if key.startswith(prefix)]
    return (rank[0] if rank else len(PHASE_ORDER), key)


def _first_nonfinite_row(rows: list[dict]) -> str | None:
    """`KEYS at iteration N (seed S)`: the metrics that are NaN/Inf (JSON None) in the first
    row that has any, in the order of the iteration's phases (the first is where it appeared,
    the rest where it spread to)."""
    for row in sorted(rows, key=lambda r: (r["iteration"], r["seed"])):
        bad = [
            key
            for key, value in row.items()
            if key not in NAN_ALLOWED
            and any(v is None for v in (value if isinstance(value, list) else [value]))
        ]
        bad.sort(key=_phase_order)
        if bad:
            shown = ", ".join(bad[:6]) + (f" and {len(bad) - 6} more" if len(bad) > 6 else "")
            return f"{shown} at iteration {row['iteration']} (seed {row['seed']})"
    return None


def _split_seeds(metrics: dict, num_seeds: int) -> list[dict]:
    if num_seeds == 1:
        return [metrics]
    return [jax.tree.map(lambda x, i=i: x[i], metrics) for i in range(num_seeds)]


def train(cfg: config_lib.TrainConfig, verbose: bool = True) -> dict:
    """Run a whole training on the host loop; returns the last logged row.

    Writes into `cfg.run_dir`: `config.yaml` (the resolved config), `run_info.json` (package
    version, git commit, devices), `metrics.jsonl` (one row per training iteration and seed),
    TensorBoard events under `tb/`, and orbax checkpoints under `checkpoints/` every
    `checkpoint_every` chunks and at the end. Chunks are one jitted `lax.scan` each; the host
    syncs only between chunks, where it also checks for NaN/Inf (NonFiniteError, nothing
    saved) and for SIGINT/SIGTERM (a checkpoint, then Interrupted). With `cfg.resume` the run
    continues from its latest checkpoint: metrics.jsonl is cut back to that iteration, so the
    rows equal those of an uninterrupted run (all but the wall-clock fields sps, compile_s).
    """
    cfg = check_resume(cfg)
    trainer = trainer_lib.make_trainer(cfg)
    run_dir = Path(cfg.run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    metrics_path = run_dir / "metrics.jsonl"
    resume_step = checkpoint.latest_step(run_dir) if cfg.resume else None
    if resume_step is None:  # a fresh run: nothing of an earlier run in this folder survives
        for name in (checkpoint.CHECKPOINT_DIR, "tb"):
            shutil.rmtree(run_dir / name, ignore_errors=True)
        metrics_path.unlink(missing_ok=True)
        (run_dir / "config.yaml").write_text(
            yaml.safe_dump(config_lib.to_dict(cfg), sort_keys=False)
        )
    _write_run_info(run_dir, resume_step)
    total = trainer.total_iterations
    chunk = _chunk_length(total, cfg.log_every)
    if 2 * chunk <= min(cfg.log_every, total):  # the largest divisor is under half the ask
        print(
            f"amf_jax.train: log_every={cfg.log_every} does not divide the {total} iterations "
            f"(warm-up included); chunks of {chunk} instead, a host sync every {chunk}. A "
            f"total_steps that makes the iterations a multiple of log_every avoids this.",
            file=sys.stderr,
        )

    def run_chunk(state):
        return jax.lax.scan(lambda s, _: trainer.iteration(s), state, None, length=chunk)

    seeds = cfg.seed + np.arange(cfg.num_seeds)
    if cfg.num_seeds == 1:
        init, chunk_fn = trainer.init, run_chunk
        keys = jax.random.PRNGKey(cfg.seed)
    else:  # seeds side by side in one program; seed i is the run of seed cfg.seed + i
        init = jax.vmap(trainer.init)

        def chunk_fn(state):
            def body(s, _):  # the seeds share the iteration count: one unbatched warm-up test
                warm = s.iteration[0] < cfg.warmup_batches
                return jax.vmap(lambda x: trainer.iteration(x, warm))(s)

            state, metrics = jax.lax.scan(body, state, None, length=chunk)  # [chunk, seeds]
            return state, jax.tree.map(lambda m: jnp.swapaxes(m, 0, 1), metrics)

        keys = jax.vmap(jax.random.PRNGKey)(seeds)
    mngr = checkpoint.manager(run_dir, cfg.keep_checkpoints)
    t0 = time.perf_counter()
    # Fresh or restored, the state enters the chunk program as host arrays put on the device
    # (no weak types), so both lower to the same program: one compile, one cache entry.
    if resume_step is None:
        host, done, purge = jax.device_get(jax.jit(init)(keys)), 0, None
    else:
        host, record = checkpoint.restore(mngr, resume_step, jax.eval_shape(init, keys))
        done = int(record["iteration"])
        _truncate_metrics(metrics_path, done)
        purge = int(record["env_steps"]) + 1
    # Data parallel: environments split over num_devices devices, the rest replicated.
    env_axis = 0 if cfg.num_seeds == 1 else 1
    state = parallel.place(jax.device_put(host), cfg.num_devices, env_axis)
    del host
    placed = parallel.jit_shardings(state, cfg.num_devices, env_axis)
    compiled = jax.jit(chunk_fn, donate_argnums=0, **placed).lower(state).compile()
    compile_s = time.perf_counter() - t0
    train_steps = cfg.num_iterations * cfg.batch_size
    show = progress.make(
        cfg.progress if verbose else "off",
        train_steps,
        total,
        cfg.warmup_batches,
        max(0, done - cfg.warmup_batches) * cfg.batch_size,
    )
    show.note(
        f"compiled in {compile_s:.1f}s: {total} iterations ({cfg.warmup_batches} warm-up) "
        f"of {cfg.batch_size} env steps x {cfg.num_seeds} seed(s), {chunk} per chunk -> {run_dir}"
        + (f" (resumed at iteration {done})" if resume_step is not None else "")
    )
    writer = log_lib.JsonlWriter(str(metrics_path))
    board = log_lib.TensorBoardWriter(str(run_dir / "tb"), seeds, purge)
    poison = int(os.environ.get(POISON_ENV, "-1"))
    last, saved, chunks = {}, done, 0
    try:
        with _Signals() as signals:
            while done < total and signals.received is None:
                t = time.perf_counter()
                state, metrics = compiled(state)
                metrics = jax.device_get(metrics)
                done += chunk
                chunks += 1
                sps = chunk * cfg.batch_size * cfg.num_seeds / (time.perf_counter() - t)
                rows = []
                for seed, seed_metrics in zip(
                    seeds, _split_seeds(metrics, cfg.num_seeds), strict=True
                ):
                    for row in log_lib.rows(seed_metrics, chunk):
                        row.update(seed=int(seed), sps=sps, compile_s=compile_s)
                        if not row.pop("warmup"):
                            rows.append(row)
                for row in rows:
                    writer.write(row)
                    board.write(row)
                bad = _first_nonfinite_row(rows)
                if bad is None and (
                    chunks % cfg.checkpoint_every == 0
                    or done >= total
                    or signals.received is not None
                ):
                    bad = _save(mngr, state, done, saved)
                    saved = done if bad is None else saved
                if bad is not None:
                    where = f"iteration {saved} in {run_dir}" if saved else "none"
                    raise NonFiniteError(f"non-finite {bad}; last good checkpoint: {where}")
                last = rows[-1] if rows else last
                show.update(seed_mean(rows) if rows else None, done)
                if done == poison:
                    state = _poison(state)
            if signals.received is not None and done < total:
                if saved != done:
                    _save(mngr, state, done, saved)
                    saved = done
                name = signal.Signals(signals.received).name
                raise Interrupted(
                    signals.received,
                    f"{name}: checkpoint at iteration {saved} in {run_dir}; continue with "
                    f"python -m amf_jax.train resume={run_dir}",
                )
    finally:
        show.close()
        writer.close()
        board.close()
        mngr.close()
    return last


def _save(mngr, state, iteration: int, saved: int) -> str | None:
    """Check the state on the host and checkpoint it; a NaN/Inf leaf is named, not saved."""
    host = jax.device_get(state)
    bad = checkpoint.first_nonfinite(host)
    if bad is not None:
        return f"{bad} in the state by iteration {iteration} (after {saved})"
    env_steps = int(np.max(host.env_steps))
    checkpoint.save(mngr, iteration, host, {"iteration": iteration, "env_steps": env_steps})
    return None


def _poison(state):
    params = jax.tree.map(lambda x: x * np.nan, state.policy.params)
    return state._replace(policy=state.policy._replace(params=params))


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    from amf_jax import sweep  # `-m`/`--multirun`, or resume= of a sweep: amf_jax/sweep.py

    if sweep.wants(argv):
        return sweep.main(argv)
    try:
        cfg = check_resume(load_config(argv))
    except config_lib.ConfigError as err:
        print(f"amf_jax.train: bad config: {err}", file=sys.stderr)
        return 2
    try:
        train(cfg)
    except NonFiniteError as err:
        print(f"amf_jax.train: stopped: {err}", file=sys.stderr)
        return 3
    except Interrupted as err:
        print(f"amf_jax.train: {err}", file=sys.stderr)
        return 128 + err.signum
    return 0


class _CallableModule(types.ModuleType):
    """Lets `amf_jax.train(cfg)` call `train(cfg)` while `python -m amf_jax.train` stays a CLI."""

    def __call__(self, cfg: config_lib.TrainConfig, verbose: bool = True) -> dict:
        return train(cfg, verbose)


sys.modules[__name__].__class__ = _CallableModule

if __name__ == "__main__":
    os.environ.setdefault("XLA_FLAGS", "")
    sys.exit(main())
