"""The host loop of runs and sweeps: compile, chunks, rows, checkpoints, signals, NaN guard.

One compiled chunk program runs V variants x S seeds (a plain run: one variant, no variant
axis). Between chunks the host takes each variant's rows, checks them and its state for
NaN/Inf, writes them into the variant's sinks (`Sinks`: metrics.jsonl, TensorBoard, the
checkpoint manager), checkpoints when due and reads SIGINT/SIGTERM. What a non-finite variant
means (stop the run, or drop that variant) is the caller's, through a callback.
"""

import signal
import sys
import threading
import time
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from amf_jax import checkpoint
from amf_jax import logging as log_lib
from amf_jax import trainer as trainer_lib

# Metrics that are NaN by design: the episode statistics before the first episode ends.
NAN_ALLOWED = ("episode_return", "episode_length", "episode_time_limit")
# An iteration's phases in the order they run (trainer.py), so the earliest one is named first.
PHASE_ORDER = ("model/", "rollout/", "intrinsic/", "meta/", "ppo/", "ext/", "amf/")


class NonFiniteError(RuntimeError):
    """A NaN or ±Inf in a metric or the state; the run stopped before saving it."""


class Interrupted(RuntimeError):
    """SIGINT or SIGTERM arrived; a checkpoint of the last finished chunk was written."""

    def __init__(self, signum: int, message: str):
        super().__init__(message)
        self.signum = signum


def chunk_size(done: int, total: int, warmup: int, log_every: int) -> int:
    """Iterations of the next chunk: `log_every`, but a chunk never crosses the end of the
    warm-up or of the run, so the training rows come at warmup + k * log_every and the last
    chunk may be shorter. One compiled program runs every size (`make_chunk_program`)."""
    end = warmup if done < warmup else total
    return min(log_every, end - done)


ROWS_AT_LEAST = 32  # rows of the smallest compiled chunk program


def program_length(log_every: int, total: int) -> int:
    """The `max_length` a run compiles its chunk program for: `log_every` rounded up to a
    power of two and to at least ROWS_AT_LEAST, at most `total`. Chunks run n <= max_length
    iterations of the same loop body, so runs that differ in `log_every` alone (a resume that
    changes it, too) share one program, and its rows stay small beside an iteration's work."""
    return min(total, max(ROWS_AT_LEAST, 1 << max(0, log_every - 1).bit_length()))


def seeds_init(trainer: trainer_lib.Trainer):
    """(init, keys) of a run's seeds: `trainer.init`, vmapped over seeds when num_seeds > 1,
    and the keys of seeds cfg.seed + i."""
    cfg = trainer.config
    if cfg.num_seeds == 1:
        return trainer.init, jax.random.PRNGKey(cfg.seed)
    seeds = cfg.seed + np.arange(cfg.num_seeds)
    return jax.vmap(trainer.init), jax.vmap(jax.random.PRNGKey)(seeds)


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
    # share one trace of the iteration.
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


def restore(run_dir: Path, like) -> tuple[object, int, int]:
    """The newest readable checkpoint of `run_dir` read into `like`; a damaged newer one is
    moved aside and named on stderr. -> (host state, iteration, TensorBoard purge step)."""
    host, record, step, skipped = checkpoint.restore_latest(run_dir, like)
    for bad, reason in skipped:
        print(
            f"amf_jax.train: checkpoint {bad} is damaged ({reason}); moved to "
            f"{run_dir / checkpoint.DAMAGED_DIR / str(bad)}, resuming from {step}",
            file=sys.stderr,
        )
    return host, int(record["iteration"]), int(record["env_steps"]) + 1


class Signals:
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


def _phase_order(key: str) -> tuple[int, str]:
    rank = [i for i, prefix in enumerate(PHASE_ORDER) if key.startswith(prefix)]
    return (rank[0] if rank else len(PHASE_ORDER), key)


def first_nonfinite_row(rows: list[dict]) -> str | None:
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


def checkpoint_due(cfg, chunks_since: int, seconds_since: float) -> bool:
    """A checkpoint at the first chunk boundary where both `checkpoint_every` chunks and
    `checkpoint_minutes` of wall time have passed since the last one (or since the start)."""
    return chunks_since >= cfg.checkpoint_every and seconds_since >= 60 * cfg.checkpoint_minutes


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


def _rows(metrics: dict, n: int, seeds, extra: dict) -> list[dict]:
    """A variant's training rows of a chunk, seed by seed; metrics [S, chunk, ...] (host;
    [chunk, ...] for one seed). The warm-up's rows are left out."""
    per_seed = (
        [metrics]
        if len(seeds) == 1
        else [jax.tree.map(lambda x, i=i: x[i], metrics) for i in range(len(seeds))]
    )
    rows = []
    for seed, seed_metrics in zip(seeds, per_seed, strict=True):
        for row in log_lib.rows(seed_metrics, n):
            row.update(seed=int(seed), **extra)
            if not row.pop("warmup"):
                rows.append(row)
    return rows


class Sinks:
    """One variant's outputs in its run directory: metrics.jsonl, TensorBoard events under
    `tb/` (`purge` drops the events past a resumed checkpoint) and the checkpoint manager
    (None with keep=0)."""

    def __init__(self, run_dir: Path, keep: int, seeds, purge: int | None):
        self.checkpoints = checkpoint.manager(run_dir, keep) if keep else None
        self._writer = log_lib.JsonlWriter(str(run_dir / "metrics.jsonl"))
        self._board = log_lib.TensorBoardWriter(str(run_dir / "tb"), seeds, purge)

    def write(self, rows: list[dict]) -> None:
        """The rows into metrics.jsonl and TensorBoard, synced to disk when this returns."""
        # One sink after the other: a failed flush leaves nothing pending for `close` to retry.
        for sink in (self._writer, self._board):
            for row in rows:
                sink.write(row)
            sink.flush()

    @staticmethod
    def nonfinite(host, iteration: int, saved: int) -> str | None:
        """The NaN/Inf leaf of the host state that keeps it from being saved, or None."""
        bad = checkpoint.first_nonfinite(host)
        return (
            None if bad is None else f"{bad} in the state by iteration {iteration} (after {saved})"
        )

    def save(self, host, iteration: int, saved: int) -> str | None:
        """Checkpoint the host state; a NaN/Inf leaf is named (`saved`: the last good
        checkpoint's iteration), not saved."""
        bad = self.nonfinite(host, iteration, saved)
        if bad is not None:
            return bad
        env_steps = int(np.max(host.env_steps))
        checkpoint.save(
            self.checkpoints, iteration, host, {"iteration": iteration, "env_steps": env_steps}
        )
        return None

    def close(self) -> None:
        for sink in (self._writer, self._board, self.checkpoints):
            if sink is not None:
                sink.close()


class Program(NamedTuple):
    """A compiled chunk program and how to read one variant's part of what it returns.

    step(state, n) -> (state, metrics); metrics_of(metrics, v) -> variant v's, [S, chunk, ...]
    ([chunk, ...] for one seed); state_of(host state, v) -> variant v's, as a run of its
    config holds it; compile_s: the seconds the program took to build (logged in every row).
    """

    step: Callable
    metrics_of: Callable
    state_of: Callable
    compile_s: float


class Hooks(NamedTuple):
    """What the caller decides: on_nonfinite(v, rows, what, saved) when variant v's rows or
    state turn non-finite (it is logged and checkpointed no more; `saved` is the iteration of
    the last checkpoint); update(means, iteration, seconds per iteration) after each chunk
    (means: each variant's `seed_mean`, None for a dropped one or in the warm-up); stop_after:
    stop as on SIGTERM once a chunk reaches it; after_chunk(state, iteration) -> state, a test
    hook."""

    on_nonfinite: Callable
    update: Callable
    stop_after: int | None = None
    after_chunk: Callable | None = None


class Outcome(NamedTuple):
    """Where the loop stopped: the iteration done and saved (the last checkpoint), the signal
    that stopped it (None: it ran to the end or every variant was dropped), and each variant's
    last row (None if it logged none)."""

    done: int
    saved: int
    signum: int | None
    last: list


def run(cfg, program: Program, state, done: int, sinks: list[Sinks], hooks: Hooks) -> Outcome:
    """Chunks from iteration `done` until the end, a signal, `stop_after` or no variant left.

    Per variant between chunks: its rows, the NaN/Inf check, its checkpoint when due (both
    `checkpoint_every` chunks and `checkpoint_minutes` since the last), at the end and on a
    signal, and then its rows into its sinks. `cfg`: the host-loop keys, shared by the variants.
    """
    total = cfg.warmup_batches + cfg.num_iterations
    seeds = cfg.seed + np.arange(cfg.num_seeds)
    alive, last = list(range(len(sinks))), [None] * len(sinks)
    keeps = sinks[0].checkpoints is not None
    saved, since, last_save = done, 0, time.monotonic()
    with Signals() as signals:
        while done < total and signals.received is None and alive:
            n = chunk_size(done, total, cfg.warmup_batches, cfg.log_every)
            t = time.perf_counter()
            state, metrics = program.step(state, np.int32(n))
            metrics = jax.device_get(metrics)
            wall = time.perf_counter() - t
            done, since = done + n, since + 1
            stop = signals.received is not None or (
                hooks.stop_after is not None and done >= hooks.stop_after
            )
            due = checkpoint_due(cfg, since, time.monotonic() - last_save)
            save = keeps and (due or done >= total or stop)
            host = jax.device_get(state) if save else None
            extra = {
                "sps": n * cfg.batch_size * cfg.num_seeds / wall,
                "compile_s": program.compile_s,
            }
            means = [None] * len(sinks)
            for v in list(alive):
                rows = _rows(program.metrics_of(metrics, v), n, seeds, extra)
                part = program.state_of(host, v) if save else None
                bad = first_nonfinite_row(rows)
                if bad is None and save:
                    bad = sinks[v].nonfinite(part, done, saved)
                if bad is not None:
                    alive.remove(v)
                    hooks.on_nonfinite(v, rows, bad, saved)
                    continue
                # The rows are on disk before the checkpoint that counts them, so a fault or a
                # kill in between leaves rows past the newest checkpoint (a resume drops them),
                # never a checkpoint whose rows are missing.
                sinks[v].write(rows)
                if save:
                    sinks[v].save(part, done, saved)
                means[v] = seed_mean(rows) if rows else None
                last[v] = rows[-1] if rows else last[v]
            if save:
                saved, since, last_save = done, 0, time.monotonic()
            hooks.update(means, done, wall / n)
            if stop and done < total and signals.received is None:
                signals.received = signal.SIGTERM
            if hooks.after_chunk is not None:
                state = hooks.after_chunk(state, done)
        signum = signals.received if done < total else None
        if signum is not None and keeps and saved != done and alive:
            host = jax.device_get(state)
            bad = [sinks[v].save(program.state_of(host, v), done, saved) for v in alive]
            saved = done if all(b is None for b in bad) else saved
    return Outcome(done, saved, signum, last)
