"""Command line and notebook entry: `python -m amf_jax.train env=ant method=amf preset=smoke`.

Hydra composes `config.yaml` with the groups env, method and preset and any `key=value`
overrides; the result becomes a frozen `TrainConfig` once, here. A bad value, an unusable run
directory or an unreadable checkpoint gets one line on stderr naming the problem, and exit code
2. `--help` lists the groups and the main keys; `--cfg job` prints the composed config.

The configs ship inside the package (`amf_jax/configs` of an installed wheel, mapped from the
repository's `configs/` by pyproject.toml); a source checkout reads its own `configs/`, and
`--config-dir DIR` (or `$AMF_JAX_CONFIG_DIR`) points at a copy of them with edits.

From Python: `amf_jax.train(cfg)` (this module is callable) or `amf_jax.train.train(cfg)`
with `cfg = amf_jax.train.load_config(["env=hopper", "preset=smoke"])`.
"""

import dataclasses
import os
import re
import signal
import sys
import textwrap
import threading
import time
import types
import warnings
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import yaml

from amf_jax import checkpoint, errors, parallel, progress, rundir
from amf_jax import config as config_lib
from amf_jax import logging as log_lib
from amf_jax import trainer as trainer_lib

GROUPS = ("env", "method", "preset")
CONFIG_ENV = "AMF_JAX_CONFIG_DIR"


def _default_config_dir() -> Path:
    """$AMF_JAX_CONFIG_DIR, else the configs shipped in the package, else the checkout's."""
    if os.environ.get(CONFIG_ENV):
        return Path(os.environ[CONFIG_ENV]).expanduser().resolve()
    here = Path(__file__).resolve().parent
    shipped = here / "configs"  # an installed wheel
    return shipped if (shipped / "config.yaml").is_file() else here.parent / "configs"


CONFIG_DIR = _default_config_dir()


def group_choices(group: str, config_dir: Path | None = None) -> list[str]:
    return sorted(p.stem for p in (Path(config_dir or CONFIG_DIR) / group).glob("*.yaml"))


# Overrides that are not keys of the schema: Hydra's own, additions (checked by config._build),
# deletions, and the per-environment tables of the method YAMLs.
_NOT_SCHEMA = ("+", "~", "hydra.", "method_table")


def _check_config_dir(config_dir: Path) -> None:
    if not (config_dir / "config.yaml").is_file():
        raise config_lib.ConfigError(
            "config_dir", f"{config_dir} has no config.yaml (set --config-dir or {CONFIG_ENV})"
        )


def _check_keys(overrides: list[str], config_dir: Path) -> None:
    """Unknown group choices and keys, each named with what is allowed (before Hydra runs)."""
    paths = config_lib.key_paths()
    for item in overrides:
        key, sep, value = item.partition("=")
        if not sep and not key.startswith(("~", "--")):
            raise config_lib.ConfigError(
                key, "an override is key=value, e.g. env=ant or ppo.clip=0.3 (--help lists them)"
            )
        if sep and key in GROUPS and value not in group_choices(key, config_dir):
            allowed = ", ".join(group_choices(key, config_dir))
            raise config_lib.ConfigError(key, f"unknown value {value!r}; allowed: {allowed}")
        if sep and key not in GROUPS and key not in paths and not key.startswith(_NOT_SCHEMA):
            parent = key.rpartition(".")[0]
            level = [p[len(parent) + 1 :] if parent else p for p in paths if p.startswith(parent)]
            raise config_lib.unknown_key(key, sorted({p.partition(".")[0] for p in level}))


def _compose(overrides: list[str], config_dir: Path) -> dict:
    """Hydra's composition of config.yaml with `overrides`, resolved, as a plain dict."""
    from hydra import compose, initialize_config_dir
    from hydra.errors import HydraException
    from omegaconf import OmegaConf
    from omegaconf.errors import OmegaConfBaseException

    try:
        with initialize_config_dir(config_dir=str(config_dir), version_base=None):
            composed = compose("config", overrides=overrides)
        return OmegaConf.to_container(composed, resolve=True)
    except (HydraException, OmegaConfBaseException) as err:
        first = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
        raise config_lib.ConfigError("overrides", first) from None


def load_config(
    overrides: list[str] | None = None, config_dir: str | Path | None = None
) -> config_lib.TrainConfig:
    """Compose the YAML configs with Hydra overrides into a validated TrainConfig.

    With `resume=RUN_DIR` the overrides are composed on top of the run's own `config.yaml`
    (not the defaults), so `resume=RUN ppo.clip=0.3` differs from the run in `ppo.clip` alone
    and `check_resume` names just that; a group choice (`env=...`) applies what that choice
    changes against the run's env and method. Raises ConfigError (a ValueError) naming the
    bad key.
    """
    config_dir = Path(config_dir or CONFIG_DIR)
    _check_config_dir(config_dir)
    overrides = list(overrides or [])
    _check_keys(overrides, config_dir)
    resume = [
        item.partition("=")[2] for item in overrides if item.lstrip("+").startswith("resume=")
    ]
    if resume and resume[-1]:
        values = _resume_values(Path(resume[-1]), overrides, config_dir)
    else:
        values = _compose(overrides, config_dir)
    return config_lib.from_dict(values)


def _parse_overrides(overrides: list[str]) -> list:
    from hydra.core.override_parser.overrides_parser import OverridesParser
    from hydra.errors import HydraException

    try:
        return OverridesParser.create().parse_overrides(overrides)
    except HydraException as err:
        first = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
        raise config_lib.ConfigError("overrides", first) from None


def _leaves(tree: dict, prefix: tuple = ()) -> dict[tuple, object]:
    out = {}
    for key, value in tree.items():
        if isinstance(value, dict):
            out.update(_leaves(value, (*prefix, key)))
        else:
            out[(*prefix, key)] = value
    return out


def _set(tree: dict, path: tuple | list, value) -> None:
    for key in path[:-1]:
        tree = tree.setdefault(key, {})
        if not isinstance(tree, dict):
            raise config_lib.ConfigError(".".join(path), "is not a group of keys")
    tree[path[-1]] = value


def _resume_values(run_dir: Path, overrides: list[str], config_dir: Path) -> dict:
    """The run's `config.yaml` with `overrides` applied on top: group choices as the leaves
    they change (composed with the run's env and method, with and without the choice), then
    `key=value`s as given."""
    values = _saved_config(run_dir)
    parsed = _parse_overrides(overrides)
    choices = [f"{o.key_or_group}={o.value()}" for o in parsed if o.key_or_group in GROUPS]
    if choices:
        run_method = (values.get("method") or {}).get("name", "amf")
        base = [f"env={values['env'].get('name', 'hopper')}", f"method={run_method}"]
        before, after = (
            _leaves(_compose(base, config_dir)),
            _leaves(_compose(base + choices, config_dir)),
        )
        for path, value in after.items():
            if path[0] not in ("preset", "method_table") and before.get(path, object()) != value:
                _set(values, path, value)
    for o in parsed:
        key = o.key_or_group
        if key in GROUPS or key.startswith("hydra."):
            continue
        if o.is_delete():
            raise config_lib.ConfigError(key, "a deletion (~key) cannot apply to a resumed run")
        _set(
            values,
            key.split("."),
            o.value() if key not in ("resume", "run_dir") else str(o.value()),
        )
    return values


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


def chunk_size(done: int, total: int, warmup: int, log_every: int) -> int:
    """Iterations of the next chunk: `log_every`, but a chunk never crosses the end of the
    warm-up or of the run, so the training rows come at warmup + k * log_every and the last
    chunk may be shorter. One compiled program runs every size (`make_chunk_program`)."""
    end = warmup if done < warmup else total
    return min(log_every, end - done)


def seeds_iteration(trainer: trainer_lib.Trainer):
    """`trainer.iteration` vmapped over seeds stacked on axis 0, as `num_seeds` runs them. The
    seeds share the iteration count, so the warm-up test is taken once, unbatched, from seed
    0: a batched predicate would turn the phases' `lax.cond`s into selects of both branches."""
    warmup = trainer.config.warmup_batches

    def step(s):
        warm = s.iteration[0] < warmup
        return jax.vmap(lambda x: trainer.iteration(x, warm))(s)

    return step


def make_chunk_program(trainer: trainer_lib.Trainer, max_length: int):
    """`program(state, n) -> (state, metrics)`: n <= max_length iterations, n a traced int32.

    A `fori_loop` with a traced trip count (a while loop, as `lax.scan` lowers to) instead of
    a scan of fixed length: a chunk cut short at the end of the warm-up or of the run needs no
    second compile. The metrics are the iterations' rows, [max_length, ...] ([seeds,
    max_length, ...] with seeds vmapped), of which the first n are filled.
    """
    cfg = trainer.config
    # Several seeds run side by side in one program; seed i is the run of seed cfg.seed + i.
    step = trainer.iteration if cfg.num_seeds == 1 else seeds_iteration(trainer)

    # Jitted (inlined into the program by XLA) so that the eval_shape below and the loop body
    # share one trace of the iteration: tracing it twice cost half of a cached start (10 s).
    step = jax.jit(step)

    def program(state, n):
        shapes = jax.eval_shape(step, state)[1]
        rows = jax.tree.map(lambda x: jnp.zeros((max_length, *x.shape), x.dtype), shapes)

        def body(i, carry):
            s, rows = carry
            s, m = step(s)
            return s, jax.tree.map(lambda r, x: r.at[i].set(x), rows, m)

        state, rows = jax.lax.fori_loop(0, n, body, (state, rows))
        if cfg.num_seeds > 1:  # [chunk, seeds] -> [seeds, chunk]
            rows = jax.tree.map(lambda m: jnp.swapaxes(m, 0, 1), rows)
        return state, rows

    return program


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
    if not path.is_file():
        raise config_lib.ConfigError("resume", f"{run_dir} has no config.yaml: not a run directory")
    try:
        values = yaml.safe_load(path.read_text())
    except (OSError, UnicodeDecodeError, yaml.YAMLError) as err:
        first = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
        raise config_lib.ConfigError("resume", f"cannot read {path}: {first}") from None
    if not isinstance(values, dict) or not isinstance(values.get("env"), dict):
        raise config_lib.ConfigError("resume", f"{path} is not a run's config (no env group)")
    return values


def check_resume(cfg: config_lib.TrainConfig) -> config_lib.TrainConfig:
    """Check the host-loop keys; for `resume=RUN_DIR`, refuse (ConfigError naming the keys)
    unless the config equals the run's `config.yaml` up to the host-loop keys. The run
    directory becomes RUN_DIR."""
    if not cfg.checkpoint_minutes >= 0:
        raise config_lib.ConfigError(
            "checkpoint_minutes", f"must be >= 0, got {cfg.checkpoint_minutes}"
        )
    if not cfg.resume:
        return cfg
    run_dir = Path(cfg.resume)
    diff = _config_diff(_saved_config(run_dir), config_lib.to_dict(cfg))
    if diff:
        raise config_lib.ConfigError(
            "resume", f"{run_dir} was trained with a different config: {'; '.join(diff)}"
        )
    return dataclasses.replace(cfg, run_dir=str(run_dir))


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


def _prepare_run_dir(cfg: config_lib.TrainConfig) -> Path:
    """Create the run directory (OSError if it cannot be: a file, no permission, ...)."""
    run_dir = Path(cfg.run_dir)
    if run_dir.exists() and not run_dir.is_dir():
        raise NotADirectoryError(f"run_dir {run_dir} is a file, not a directory")
    run_dir.mkdir(parents=True, exist_ok=True)
    if not os.access(run_dir, os.W_OK | os.X_OK):
        raise PermissionError(f"run_dir {run_dir} is not writable")
    return run_dir


def _checkpoint_due(cfg, chunks_since: int, seconds_since: float) -> bool:
    """A checkpoint at the first chunk boundary where both `checkpoint_every` chunks and
    `checkpoint_minutes` of wall time have passed since the last one (or since the start)."""
    return chunks_since >= cfg.checkpoint_every and seconds_since >= 60 * cfg.checkpoint_minutes


def train(cfg: config_lib.TrainConfig, verbose: bool = True) -> dict:
    """Run a whole training on the host loop; returns the last logged row.

    Writes into `cfg.run_dir`: `config.yaml` (the resolved config), `run_info.json` (package
    version, git commit, devices), `metrics.jsonl` (one row per training iteration and seed),
    TensorBoard events under `tb/`, and orbax checkpoints under `checkpoints/`: at the first
    chunk boundary after both `checkpoint_every` chunks and `checkpoint_minutes` of wall time
    (default 1 chunk and 5 minutes: about every 5 minutes), at the end and on a signal (none
    at all with keep_checkpoints=0; a signal then stops the run with nothing to resume). Chunks
    (`log_every` iterations, the last of the warm-up and of the run possibly shorter) are
    calls of one compiled program; the host syncs only between chunks, where it also checks
    for NaN/Inf (NonFiniteError, nothing saved) and for SIGINT/SIGTERM (a checkpoint, then
    Interrupted). With `cfg.resume` the run continues from its newest readable checkpoint
    (a damaged newer one is moved to `damaged_checkpoints/` and named on stderr):
    metrics.jsonl is cut back to that iteration, so the rows equal those of an uninterrupted
    run (all but the wall-clock fields sps, compile_s). File problems raise OSError, an
    unreadable checkpoint checkpoint.CheckpointError.
    """
    cfg = check_resume(cfg)
    if not cfg.resume:
        rundir.check_fresh(Path(cfg.run_dir), cfg.overwrite)
    run_dir = _prepare_run_dir(cfg)
    with rundir.lock(run_dir):
        return _train(cfg, run_dir, verbose)


def _train(cfg: config_lib.TrainConfig, run_dir: Path, verbose: bool) -> dict:
    trainer = trainer_lib.make_trainer(cfg)
    metrics_path = run_dir / "metrics.jsonl"
    resume_step = checkpoint.latest_step(run_dir) if cfg.resume else None
    if resume_step is None:  # a fresh run: nothing of an earlier run in this folder survives
        rundir.start_fresh(cfg)
    total = trainer.total_iterations
    chunk = min(cfg.log_every, total)
    seeds = cfg.seed + np.arange(cfg.num_seeds)
    init = trainer.init if cfg.num_seeds == 1 else jax.vmap(trainer.init)
    keys = (
        jax.random.PRNGKey(cfg.seed) if cfg.num_seeds == 1 else jax.vmap(jax.random.PRNGKey)(seeds)
    )
    done, purge = 0, None
    if resume_step is not None:
        like = jax.eval_shape(init, keys)
        host, record, resume_step, skipped = checkpoint.restore_latest(run_dir, like)
        for step, reason in skipped:
            print(
                f"amf_jax.train: checkpoint {step} is damaged ({reason}); moved to "
                f"{run_dir / checkpoint.DAMAGED_DIR / str(step)}, resuming from {resume_step}",
                file=sys.stderr,
            )
        done = int(record["iteration"])
        if done >= trainer.total_iterations:  # said before anything is compiled
            print(f"amf_jax.train: {run_dir} is complete (iteration {done}); nothing to run")
            return {}
        rundir.truncate_metrics(metrics_path, done)
        purge = int(record["env_steps"]) + 1
    rundir.write_run_info(run_dir, resume_step)
    show = progress.make(
        cfg.progress if verbose else "off",
        cfg.num_iterations * cfg.batch_size,
        total,
        cfg.warmup_batches,
        max(0, done - cfg.warmup_batches) * cfg.batch_size,
        cfg.num_seeds,
    )
    mngr = writer = board = None
    try:
        show.note(
            f"compiling: {cfg.env.name} {cfg.method.name}, {total} iterations "
            f"({cfg.warmup_batches} warm-up) of {cfg.batch_size} env steps x {cfg.num_seeds} "
            f"seed(s), {chunk} per chunk -> {run_dir}"
        )
        t0 = time.perf_counter()
        # Fresh or restored, the state enters the chunk program as host arrays put on the device
        # (no weak types), so both lower to the same program: one compile, one cache entry.
        if resume_step is None:
            host = jax.device_get(jax.jit(init)(keys))
        # Data parallel: environments split over num_devices devices, the rest replicated.
        env_axis = 0 if cfg.num_seeds == 1 else 1
        state = parallel.place(jax.device_put(host), cfg.num_devices, env_axis)
        del host
        placed = parallel.jit_shardings(state, cfg.num_devices, env_axis)
        if placed:  # the iteration count n: replicated, as the metrics
            placed["in_shardings"] = (*placed["in_shardings"], placed["out_shardings"][1])
        program = jax.jit(make_chunk_program(trainer, chunk), donate_argnums=0, **placed)
        compiled = program.lower(state, np.int32(chunk)).compile()
        compile_s = time.perf_counter() - t0
        show.note(
            f"compiled in {compile_s:.1f}s"
            + (f" (resumed at iteration {done})" if resume_step is not None else "")
        )
        show.begin()
        # keep_checkpoints=0: none at all (a state too large to save, e.g. Humanoid's replay).
        mngr = checkpoint.manager(run_dir, cfg.keep_checkpoints) if cfg.keep_checkpoints else None
        writer = log_lib.JsonlWriter(str(metrics_path))
        board = log_lib.TensorBoardWriter(str(run_dir / "tb"), seeds, purge)
        last = _host_loop(cfg, compiled, state, done, compile_s, show, mngr, writer, board)
    finally:
        show.close()
        for sink in (writer, board, mngr):
            if sink is not None:
                sink.close()
    if verbose:
        print(
            f"amf_jax.train: finished {run_dir} (iteration {total}); plot it with "
            f"`python -m amf_jax.plot {run_dir}`, view it with `python -m amf_jax.render "
            f"{run_dir}`"
        )
    return last


def _host_loop(cfg, compiled, state, done, compile_s, show, mngr, writer, board) -> dict:
    """Chunks until the end or a signal; logging, checks and checkpoints between them."""
    run_dir, total = Path(cfg.run_dir), cfg.warmup_batches + cfg.num_iterations
    seeds = cfg.seed + np.arange(cfg.num_seeds)
    poison = int(os.environ.get(POISON_ENV, "-1"))
    last, saved, since, last_save = {}, done, 0, time.monotonic()
    with _Signals() as signals:
        while done < total and signals.received is None:
            n = chunk_size(done, total, cfg.warmup_batches, cfg.log_every)
            t = time.perf_counter()
            state, metrics = compiled(state, np.int32(n))
            metrics = jax.device_get(metrics)
            done, since = done + n, since + 1
            sps = n * cfg.batch_size * cfg.num_seeds / (time.perf_counter() - t)
            rows = []
            for seed, seed_metrics in zip(seeds, _split_seeds(metrics, cfg.num_seeds), strict=True):
                for row in log_lib.rows(seed_metrics, n):
                    row.update(seed=int(seed), sps=sps, compile_s=compile_s)
                    if not row.pop("warmup"):
                        rows.append(row)
            for row in rows:
                writer.write(row)
                board.write(row)
            bad = _first_nonfinite_row(rows)
            due = _checkpoint_due(cfg, since, time.monotonic() - last_save)
            save = due or done >= total or signals.received is not None
            if bad is None and save and mngr is not None:
                bad = _save(mngr, state, done, saved)
                if bad is None:
                    saved, since, last_save = done, 0, time.monotonic()
            if bad is not None:
                where = f"iteration {saved} in {run_dir}" if saved else "none"
                raise NonFiniteError(f"non-finite {bad}; last good checkpoint: {where}")
            last = rows[-1] if rows else last
            show.update(seed_mean(rows) if rows else None, done)
            if done == poison:
                state = _poison(state)
        if signals.received is not None and done < total:
            name = signal.Signals(signals.received).name
            if mngr is None:
                raise Interrupted(
                    signals.received,
                    f"{name}: no checkpoint (keep_checkpoints=0); the rows of iterations up "
                    f"to {done} are in {run_dir / 'metrics.jsonl'}, a new run starts afresh",
                )
            if saved != done:
                _save(mngr, state, done, saved)
                saved = done
            raise Interrupted(
                signals.received,
                f"{name}: checkpoint at iteration {saved} in {run_dir}; continue with "
                f"python -m amf_jax.train resume={run_dir}",
            )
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


# The main keys `--help` lists (their defaults and comments come from config.yaml).
HELP_KEYS = (
    "seed",
    "num_seeds",
    "total_steps",
    "num_envs",
    "unroll_length",
    "run_dir",
    "log_every",
    "resume",
    "overwrite",
    "checkpoint_every",
    "checkpoint_minutes",
    "keep_checkpoints",
    "progress",
)


def usage(config_dir: Path | None = None) -> str:
    """The `--help` text: the groups with their choices and defaults, and the main keys."""
    config_dir = Path(config_dir or CONFIG_DIR)
    text = (config_dir / "config.yaml").read_text()
    defaults = dict(re.findall(r"^\s+-\s+(\w+):\s*(\w+)", text, re.M))
    lines = [
        "usage: python -m amf_jax.train [GROUP=CHOICE | KEY=VALUE ...] [--cfg job]",
        "         [--config-dir DIR] [-m/--multirun ...] [-h/--help]",
        "",
        "Trains PPO with an intrinsic reward (AMF and the paper's baselines) on",
        "delayed-reward MuJoCo tasks. Overrides are Hydra's: `group=choice`, `key=value`,",
        "`a.b.c=value`.",
        "",
        f"groups ({config_dir}):",
    ]
    for group in GROUPS:
        choices = ", ".join(group_choices(group, config_dir))
        text_ = f"{choices} (default {defaults.get(group, '-')})"
        wrapped = textwrap.wrap(text_, 78 - 10)
        lines += [f"  {group if i == 0 else '':<8}{part}" for i, part in enumerate(wrapped)]
    lines += ["", "main keys (default, from config.yaml):"]
    for match in re.finditer(r"^(\w+):[ \t]*([^#\n]*?)[ \t]*(?:#[ \t]*(.*))?$", text, re.M):
        key, value, comment = match.groups()
        if key in HELP_KEYS:
            head = f"  {key}={value}"
            if len(head) > 29:
                lines.append(head)
                head = ""
            wrapped = textwrap.wrap(comment or "", 80 - 31)
            if head or wrapped:
                lines.append(f"{head:<30} {wrapped[0] if wrapped else ''}".rstrip())
            lines += [f"{'':<30} {part}" for part in wrapped[1:]]
    lines += [
        "  ppo.KEY, method.KEY, env.KEY: every key of the App. D hyperparameters",
        "",
        "options:",
        "  --cfg job         print the composed config (with the overrides) and exit",
        "  --config-dir DIR  read the YAML configs from DIR (default: the package's)",
        "  -m, --multirun    a sweep over comma-separated values (amf_jax/sweep.py)",
        "  -h, --help        this text",
        "",
        "examples:",
        "  python -m amf_jax.train env=ant                  # the paper's sizes, 1M steps",
        "  python -m amf_jax.train env=hopper preset=smoke  # tiny: minutes on a CPU",
        "  python -m amf_jax.train resume=runs/ant_amf_s0   # continue a stopped run",
    ]
    return "\n".join(lines)


def _options(argv: list[str]) -> tuple[dict, list[str]]:
    """Split the CLI's options (--help, --cfg job, --config-dir DIR) from the overrides;
    ConfigError for an unknown option or one without its value."""
    options, rest, i = {}, [], 0
    while i < len(argv):
        arg = argv[i]
        name, eq, inline = arg.partition("=") if arg.startswith("--") else (arg, "", "")
        if arg in ("-h", "--help"):
            options["help"] = True
        elif name in ("--cfg", "-c", "--config-dir", "-cd"):
            if not eq:
                i += 1
                if i >= len(argv):
                    raise config_lib.ConfigError(name, "needs a value")
            value = inline if eq else argv[i]
            options["cfg" if name in ("--cfg", "-c") else "config_dir"] = value
        elif arg.startswith("-") and "=" not in arg:
            raise config_lib.ConfigError(
                arg, "unknown option; allowed: --help, --cfg job, --config-dir DIR, -m"
            )
        else:
            rest.append(arg)
        i += 1
    if options.get("cfg", "job") != "job":
        raise config_lib.ConfigError("--cfg", f"{options['cfg']!r}: only `--cfg job` is supported")
    return options, rest


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    from amf_jax import sweep  # `-m`/`--multirun`, or resume= of a sweep: amf_jax/sweep.py

    if sweep.wants(argv):
        return sweep.main(argv)
    try:
        options, overrides = _options(argv)
        config_dir = Path(options.get("config_dir") or CONFIG_DIR).expanduser().resolve()
        _check_config_dir(config_dir)
        if options.get("help"):
            print(usage(config_dir))
            return 0
        cfg = check_resume(load_config(overrides, config_dir))
    except config_lib.ConfigError as err:
        print(f"amf_jax.train: bad config: {err}", file=sys.stderr)
        return 2
    if "cfg" in options:
        print(yaml.safe_dump(config_lib.to_dict(cfg), sort_keys=False), end="")
        return 0
    try:
        train(cfg)
    except config_lib.ConfigError as err:
        print(f"amf_jax.train: bad config: {err}", file=sys.stderr)
        return 2
    except checkpoint.CheckpointError as err:
        print(f"amf_jax.train: {err}", file=sys.stderr)
        return 2
    except OSError as err:
        print(f"amf_jax.train: {errors.os_error(err)}", file=sys.stderr)
        return 2
    except NonFiniteError as err:
        print(f"amf_jax.train: stopped: {err}", file=sys.stderr)
        return 3
    except Interrupted as err:
        print(f"amf_jax.train: {err}", file=sys.stderr)
        return 128 + err.signum
    except Exception as err:
        if not errors.is_oom(err):
            raise
        print(errors.resource_line(err, errors.oom_fix()), file=sys.stderr)
        return 2
    return 0


class _CallableModule(types.ModuleType):
    """Lets `amf_jax.train(cfg)` call `train(cfg)` while `python -m amf_jax.train` stays a CLI."""

    def __call__(self, cfg: config_lib.TrainConfig, verbose: bool = True) -> dict:
        return train(cfg, verbose)


sys.modules[__name__].__class__ = _CallableModule

if __name__ == "__main__":
    os.environ.setdefault("XLA_FLAGS", "")
    sys.exit(main())
