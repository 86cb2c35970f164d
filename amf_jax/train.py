"""The command line, `python -m amf_jax.train env=ant method=amf preset=smoke`, and `train(cfg)`.

Argv becomes options and overrides here, `compose.load_config` makes them a `TrainConfig`,
and `train(cfg)` runs it on the host loop (`runner.py`); `-m` or `resume=` of a sweep goes to
`sweep.run`. Exit codes and the one-line errors: docs/cli.md. From Python: `amf_jax.train(cfg)`
(this module is callable), `cfg = amf_jax.train.load_config(["env=hopper", "preset=smoke"])`.
"""

import os
import re
import signal
import sys
import textwrap
import time
import types
from pathlib import Path

import jax
import numpy as np
import yaml

from amf_jax import (
    checkpoint,
    compile_cache,
    compose,
    errors,
    faults,
    interrupt,
    parallel,
    programs,
    progress,
    rundir,
    runner,
    sweep,
)
from amf_jax import config as config_lib
from amf_jax import trainer as trainer_lib

load_config = compose.load_config  # the notebook's entry, `amf_jax.train.load_config`


def _prepare_run_dir(cfg: config_lib.TrainConfig) -> Path:
    """Create the run directory (OSError if it cannot be: a file, no permission, ...)."""
    run_dir = Path(cfg.run_dir)
    if run_dir.exists() and not run_dir.is_dir():
        raise NotADirectoryError(f"run_dir {run_dir} is a file, not a directory")
    run_dir.mkdir(parents=True, exist_ok=True)
    if not os.access(run_dir, os.W_OK | os.X_OK):
        raise PermissionError(f"run_dir {run_dir} is not writable")
    return run_dir


def train(cfg: config_lib.TrainConfig, verbose: bool = True, after_chunk=None) -> dict:
    """Run a whole training on the host loop; returns the last logged row.

    Writes into `cfg.run_dir` config.yaml, run_info.json, metrics.jsonl (a row per training
    iteration and seed), TensorBoard events (`tb/`) and orbax checkpoints (`checkpoints/`; see
    docs/runs.md). Between chunks of `log_every` iterations, calls of one compiled program,
    the host checks for NaN/Inf (NonFiniteError: the chunk's rows logged, its state not
    saved) and SIGINT/SIGTERM (a checkpoint, then runner.Interrupted). With `cfg.resume` the
    run continues from its newest readable checkpoint, metrics.jsonl cut back to it, so the
    rows equal an uninterrupted run's (but sps, compile_s). File problems raise OSError, an
    unreadable checkpoint checkpoint.CheckpointError. after_chunk(state, iteration) -> state
    runs after every chunk (a test hook: `poison_after`).
    """
    cfg = compose.check_resume(cfg)
    if not cfg.resume:
        rundir.check_fresh(Path(cfg.run_dir), cfg.overwrite)
    existed = Path(cfg.run_dir).exists()
    run_dir = _prepare_run_dir(cfg)
    with rundir.lock(run_dir):
        return _train(cfg, run_dir, verbose, after_chunk, existed)


def _stopped_line(run_dir: Path, resumed: int | None):
    if resumed is None:
        return interrupt.nothing_written(run_dir)
    return lambda name: (
        f"amf_jax.train: {name} while compiling: stopped; {run_dir} is as it was (iteration "
        f"{resumed}): resume={run_dir} continues it"
    )


def _whole(tree, v: int):
    return tree  # a run's one variant: the program's outputs as they are


def _train(cfg: config_lib.TrainConfig, run_dir: Path, verbose: bool, after_chunk, existed):
    trainer = trainer_lib.make_trainer(cfg)
    resume_step = checkpoint.latest_step(run_dir) if cfg.resume else None
    total = trainer.total_iterations
    chunk = min(cfg.log_every, total)
    seeds = cfg.seed + np.arange(cfg.num_seeds)
    init, keys = runner.seeds_init(trainer)
    done, purge = 0, None
    if resume_step is not None:
        host, done, purge = runner.restore(run_dir, jax.eval_shape(init, keys))
        if done >= total:  # said before anything is compiled
            print(f"amf_jax.train: {run_dir} is complete (iteration {done}); nothing to run")
            return {}
    resumed = None if resume_step is None else done
    show = progress.make(
        cfg.progress if verbose else "off",
        cfg.num_iterations * cfg.batch_size,
        total,
        cfg.warmup_batches,
        max(0, done - cfg.warmup_batches) * cfg.batch_size,
        cfg.num_seeds,
    )
    sinks = None
    undo = lambda: (show.close(), rundir.unstart(run_dir, existed))  # noqa: E731
    try:
        with interrupt.exit_on_signal(_stopped_line(run_dir, resumed), undo):
            show.note(
                f"compiling: {cfg.env.name} {cfg.method.name}, {total} iterations "
                f"({cfg.warmup_batches} warm-up) of {cfg.batch_size} env steps x "
                f"{cfg.num_seeds} seed(s), {chunk} per chunk -> {run_dir}"
            )
            t0 = time.perf_counter()
            kept = programs.config_parts([cfg])
            if resumed is None:
                host = programs.first_state(init, keys, kept=kept, num_devices=cfg.num_devices)
            # Data parallel: environments split over num_devices devices, the rest replicated.
            env_axis = 0 if cfg.num_seeds == 1 else 1
            state = parallel.place(jax.device_put(host), cfg.num_devices, env_axis)
            del host
            length = runner.program_length(cfg.log_every, total)
            program = runner.make_chunk_program(trainer, length)
            step = programs.compile_chunks(
                program, state, cfg.num_devices, env_axis, length, kept=kept
            )
            compile_s = time.perf_counter() - t0
        # Written once the programs are built, so a stop while compiling changes nothing.
        if resumed is None:  # a fresh run: nothing of an earlier run in this folder survives
            rundir.start_fresh(cfg)
        else:
            rundir.truncate_metrics(run_dir / "metrics.jsonl", done)
        rundir.write_run_info(run_dir, resumed)
        show.note(
            f"compiled in {compile_s:.1f}s"
            + (f" (resumed at iteration {done})" if resumed is not None else "")
        )
        show.begin()
        sinks = runner.Sinks(run_dir, cfg.keep_checkpoints, seeds, purge)

        def stop(v: int, rows: list[dict], bad: str, saved: int) -> None:
            sinks.write(rows)  # the chunk's rows stay in metrics.jsonl, its state is not saved
            where = f"iteration {saved} in {run_dir}" if saved else "none"
            raise runner.NonFiniteError(f"non-finite {bad}; last good checkpoint: {where}")

        update = lambda means, iteration, _: show.update(means[0], iteration)  # noqa: E731
        hooks = runner.Hooks(stop, update, after_chunk=after_chunk)
        out = runner.run(
            cfg, runner.Program(step, _whole, _whole, compile_s), state, done, [sinks], hooks
        )
    finally:
        show.close()
        if sinks is not None:
            sinks.close()
    if out.signum is not None:
        name = signal.Signals(out.signum).name
        if cfg.keep_checkpoints == 0:
            raise runner.Interrupted(
                out.signum,
                f"{name}: no checkpoint (keep_checkpoints=0); the rows of iterations up "
                f"to {out.done} are in {run_dir / 'metrics.jsonl'}, a new run starts afresh",
            )
        raise runner.Interrupted(
            out.signum,
            f"{name}: checkpoint at iteration {out.saved} in {run_dir}; continue with "
            f"python -m amf_jax.train resume={run_dir}",
        )
    if verbose:
        print(
            f"amf_jax.train: finished {run_dir} (iteration {total}); plot it with "
            f"`python -m amf_jax.plot {run_dir}`, view it with `python -m amf_jax.render "
            f"{run_dir}`"
        )
    return out.last[0] or {}


def poison_after(iteration: int):
    """A test hook for `train(cfg, after_chunk=...)`: after the chunk ending at `iteration`
    the policy parameters become NaN, so the next chunk's losses turn non-finite inside the
    program."""

    def hook(state, done: int):
        if done != iteration:
            return state
        params = jax.tree.map(lambda x: x * np.nan, state.policy.params)
        return state._replace(policy=state.policy._replace(params=params))

    return hook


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
    config_dir = Path(config_dir or compose.CONFIG_DIR)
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
    for group in compose.GROUPS:
        choices = ", ".join(compose.group_choices(group, config_dir))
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


_AS_COMMAND = False  # True when run as `python -m amf_jax.train`


def _exit_code(run, oom_advice=None, run_dir=None) -> int:
    """`run()`'s exit code, or the one line and exit code of what it raised. A fault's details
    go to a log file in `run_dir` that the line names (`errors.with_log`)."""
    try:
        return run()
    except config_lib.ConfigError as err:
        print(f"amf_jax.train: bad config: {err}", file=sys.stderr)
        return 2
    except checkpoint.CheckpointError as err:
        print(errors.with_log(f"amf_jax.train: {err}", err, run_dir), file=sys.stderr)
        return 2
    except OSError as err:
        line = f"amf_jax.train: {errors.os_error(err)}"
        print(errors.with_log(line, err, run_dir), file=sys.stderr)
        return 2
    except runner.NonFiniteError as err:
        print(f"amf_jax.train: stopped: {err}", file=sys.stderr)
        return 3
    except runner.Interrupted as err:
        previous = signal.signal(signal.SIGINT, signal.SIG_IGN)  # the line is said whole
        print(f"amf_jax.train: {err}", file=sys.stderr)
        if not _AS_COMMAND:  # a caller in-process gets its handler back; a command ends here
            signal.signal(signal.SIGINT, previous)
        return 128 + err.signum
    except KeyboardInterrupt:  # a second SIGINT: at once (after a save under way, if any)
        where = f"resume={run_dir}" if run_dir else "resume=RUN_DIR"
        print(
            f"amf_jax.train: SIGINT twice: stopped at once; {where} continues from the last "
            "complete checkpoint",
            file=sys.stderr,
        )
        return 128 + signal.SIGINT
    except Exception as err:
        if not errors.is_oom(err):
            raise
        line = errors.resource_line(err, oom_advice or errors.oom_fix())
        print(errors.with_log(line, err, run_dir), file=sys.stderr)
        return 2


def main(argv: list[str] | None = None, after_chunk=None) -> int:
    """The CLI: the exit code of a run, a sweep (`-m`, or resume= of a sweep's folder),
    `--help` or `--cfg job`. after_chunk: `train`'s test hook."""
    argv = sys.argv[1:] if argv is None else argv
    compile_cache.enable()
    if sweep.wants(argv):
        return _exit_code(lambda: sweep.run(argv), "Fewer lanes fit")
    try:
        options, overrides = _options(argv)
        config_dir = Path(options.get("config_dir") or compose.CONFIG_DIR).expanduser().resolve()
        compose.check_config_dir(config_dir)
        if options.get("help"):
            print(usage(config_dir))
            return 0
        cfg = compose.check_resume(compose.load_config(overrides, config_dir))
    except config_lib.ConfigError as err:
        print(f"amf_jax.train: bad config: {err}", file=sys.stderr)
        return 2
    if "cfg" in options:
        print(yaml.safe_dump(config_lib.to_dict(cfg), sort_keys=False), end="")
        return 0

    def run() -> int:
        train(cfg) if after_chunk is None else train(cfg, after_chunk=after_chunk)
        return 0

    return _exit_code(run, run_dir=cfg.run_dir)


class _CallableModule(types.ModuleType):
    """Lets `amf_jax.train(cfg)` call `train(cfg)` while `python -m amf_jax.train` stays a CLI."""

    def __call__(self, cfg: config_lib.TrainConfig, verbose: bool = True) -> dict:
        return train(cfg, verbose)


sys.modules[__name__].__class__ = _CallableModule

if __name__ == "__main__":
    os.environ.setdefault("XLA_FLAGS", "")
    _AS_COMMAND = True
    try:
        code = main()
    except KeyboardInterrupt:  # a second Ctrl-C after the run said how it ended
        code = 128 + signal.SIGINT
    # The run has said how it ended: a Ctrl-C from now on (the second of two) and, after a
    # fault, what the libraries print while the interpreter exits add nothing.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    if code:
        faults.mute_stderr()
    sys.exit(code)
