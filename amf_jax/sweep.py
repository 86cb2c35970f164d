"""Sweeps, Hydra's multirun syntax: `python -m amf_jax.train -m env.beta=0.02,0.002 num_seeds=10`.

Every `key=a,b,c` of a `-m` / `--multirun` command line is one axis of a grid, the product of
the axes in the order given. Keys of `SWEEPABLE` (floats that enter the computation only as
numbers) are **variants**: lanes beside the seeds in one compiled program (`lanes.py`). Every
other key and the groups env, method and preset are **programs**, run one after another, each
with all the variants. `seed` and the host-loop keys cannot be swept; a bad sweep raises
ConfigError naming the key before anything is written.

`RUN_DIR/<overrides>/` (`variants.py`: `env.beta=0.02`) is a variant's run directory, as a
run of `num_seeds=S` writes it (plot, render and `resume=` work on it); `RUN_DIR/sweep.json`
lists the programs and variants (directories, overrides, status). `resume=RUN_DIR` continues
every unfinished program. A variant whose metrics or state turn NaN/Inf stops being logged and
checkpointed, the others go on; the sweep ends with one line per variant (exit code 3 if one
turned NaN/Inf).
"""

import dataclasses
import datetime
import itertools
import signal
import sys
import time
from pathlib import Path
from typing import NamedTuple

import jax
import numpy as np

from amf_jax import compose, interrupt, lanes, parallel, programs, progress, rundir, runner
from amf_jax import config as config_lib
from amf_jax import trainer as trainer_lib
from amf_jax import variants as variants_lib

MULTIRUN_FLAGS = ("-m", "--multirun")
substitute = lanes.substitute  # a config with swept keys replaced, as a variant's trainer sees it

# Floats that only enter the computation as numbers (optax schedules, losses, trust region,
# initialisers; tests/test_sweep.py traces them all swept): one program for all their variants.
# Other floats are read as Python numbers (`method.h`: float() in intrinsic/icm.py;
# `method.meta_clip`: 0 switches the clip off) and expand into separate programs.
SWEEPABLE = (
    "env.beta",
    "env.alpha_lr",
    "ppo.gamma",
    "ppo.gae_lambda",
    "ppo.clip",
    "ppo.value_coef",
    "ppo.ent_coef",
    "ppo.policy_lr",
    "ppo.ext_value_lr",
    "ppo.max_grad_norm",
    "method.alpha_init",
    "method.meta_lr",
    "method.meta_eps",
    "method.ext_coef",
    "method.forward_weight",
    "method.model.kappa",
    "method.model.c_reg",
    "method.model.cg_damping",
    "method.model.adam_lr",
    "method.model.out_init_scale",
    "method.center",
    "method.ensemble_weight",
)
NOT_SWEEPABLE = ("seed", *config_lib.HOST_KEYS)


def wants(argv: list[str]) -> bool:
    """Whether a command line is a sweep: `-m`/`--multirun`, or `resume=` of a sweep's folder."""
    if any(a in MULTIRUN_FLAGS for a in argv):
        return True
    resume = [a.partition("=")[2] for a in argv if a.startswith("resume=")]
    return bool(resume and resume[-1] and (Path(resume[-1]) / variants_lib.SWEEP_FILE).exists())


def split_values(value: str) -> list[str]:
    """Hydra's comma list, `a,b,c`, split at the commas outside brackets and quotes."""
    out, depth, quote, cur = [], 0, "", ""
    for ch in value:
        if quote:
            quote = "" if ch == quote else quote
        elif ch in "'\"":
            quote = ch
        elif ch in "[{(":
            depth += 1
        elif ch in "]})":
            depth -= 1
        elif ch == "," and depth == 0:
            out.append(cur)
            cur = ""
            continue
        cur += ch
    return [*out, cur]


class Grid(NamedTuple):
    """A parsed sweep: `fixed` overrides, and the program and variant axes (key -> values)."""

    fixed: list[str]
    programs: dict[str, list[str]]
    variants: dict[str, list[str]]


def parse(argv: list[str]) -> Grid:
    """Sort a `-m` command line's overrides into fixed ones and the two kinds of axes."""
    fixed, programs, variants = [], {}, {}
    for item in argv:
        if item in MULTIRUN_FLAGS:
            continue
        key, sep, value = item.partition("=")
        name = key.lstrip("+")
        values = split_values(value) if sep else [value]
        if name in variants or name in programs:
            raise config_lib.ConfigError(name, "given twice in the sweep")
        if sep and name in SWEEPABLE and value.strip() == "":
            raise config_lib.ConfigError(name, "empty sweep list")
        if len(values) == 1:
            fixed.append(item)
            continue
        if any(v.strip() == "" for v in values):
            raise config_lib.ConfigError(name, f"empty item in the sweep list {value!r}")
        if name in NOT_SWEEPABLE:
            hint = "use num_seeds=N for seeds side by side" if name == "seed" else "host-loop key"
            raise config_lib.ConfigError(name, f"cannot be swept ({hint}); give one value")
        (variants if name in SWEEPABLE else programs)[key] = values
    return Grid(fixed, programs, variants)


def _grid(axes: dict[str, list[str]]) -> list[dict[str, str]]:
    return [dict(zip(axes, combo, strict=True)) for combo in itertools.product(*axes.values())]


def _without(d: dict, keys) -> dict:
    flat = {".".join(path): v for path, v in compose.flatten(d).items()}
    return {k: v for k, v in flat.items() if k not in keys}


def check_program(cfgs: list, swept: list[str]) -> None:
    """The variants of one program may differ only in swept keys, each a number in all."""
    for key in swept:
        if not all(isinstance(lanes.value(c, key), float) for c in cfgs):
            got = sorted({repr(lanes.value(c, key)) for c in cfgs})
            raise config_lib.ConfigError(
                key, f"the variants of one program need a number in every variant, got {got}"
            )
    ignore = {*swept, "run_dir", "resume"}
    first = _without(config_lib.to_dict(cfgs[0]), ignore)
    for cfg in cfgs[1:]:
        other = _without(config_lib.to_dict(cfg), ignore)
        diff = [k for k in first if first[k] != other.get(k)]
        if diff:
            raise config_lib.ConfigError(
                diff[0], "differs between variants of one program: sweep it as a program key"
            )


class Plan(NamedTuple):
    run_dir: Path
    programs: list[dict]  # {"keys": {k: v}, "variants": [i, ...]}
    variants: list[dict]  # {"index", "dir", "program", "overrides", "values", "status"}
    configs: list  # TrainConfig of every variant, by index


def plan(argv: list[str]) -> Plan:
    """Compose and validate every variant's config (ConfigError on a bad sweep)."""
    grid = parse(argv)
    fixed = [a for a in grid.fixed if not a.startswith("run_dir=")]
    given = [a.partition("=")[2] for a in grid.fixed if a.startswith("run_dir=")]
    stamp = datetime.datetime.now().strftime("%Y%m%d_%H%M%S")
    run_dir = Path(given[-1] if given else f"runs/sweep_{stamp}")
    swept = list(grid.variants)
    progs, values = _grid(grid.programs), _grid(grid.variants)
    names = variants_lib.dir_names([{**prog, **var} for prog in progs for var in values])
    programs, variants, configs = [], [], []
    for p, prog in enumerate(progs):
        members = []
        for var in values:
            i = len(variants)
            overrides = {**prog, **var}
            items = [
                *fixed,
                *(f"{k}={v}" for k, v in overrides.items()),
                f"run_dir={run_dir / names[i]}",
            ]
            cfg = compose.load_config(items)
            members.append(cfg)
            variants.append(
                {
                    "index": i,
                    "dir": names[i],
                    "program": p,
                    "overrides": overrides,
                    "values": {k: lanes.value(cfg, k.lstrip("+")) for k in swept},
                    "status": "pending",
                }
            )
        check_program(members, [k.lstrip("+") for k in swept])
        configs += members
        programs.append({"keys": prog, "variants": [v["index"] for v in variants[-len(members) :]]})
    return Plan(run_dir, programs, variants, configs)


def write_sweep(run_dir: Path, argv: list[str], plan_: Plan) -> None:
    """`RUN_DIR/sweep.json`: the command line, the swept keys, the programs and the variants
    with their status (written whole, then renamed into place)."""
    record = {
        "argv": [a for a in argv if a not in MULTIRUN_FLAGS],
        "swept": sorted({k for v in plan_.variants for k in v["values"]}),
        "programs": plan_.programs,
        "variants": plan_.variants,
    }
    variants_lib.write(run_dir, record)


def _resume_plan(argv: list[str]) -> tuple[Plan, list[str]]:
    """The plan of a sweep folder for `resume=RUN_DIR`, the variants' configs from their
    config.yaml with the host-loop keys of `argv` applied."""
    items = [a for a in argv if a not in MULTIRUN_FLAGS]
    pairs = dict(a.lstrip("+").partition("=")[::2] for a in items)
    bad = [k for k in pairs if k not in config_lib.HOST_KEYS or k == "run_dir"]
    if bad:
        raise config_lib.ConfigError(
            bad[0], "a sweep resumes with its own configs: only host-loop keys beside resume="
        )
    run_dir = Path(pairs["resume"])
    record = variants_lib.read(run_dir)
    host = [a for a in items if not a.startswith("resume=")]
    configs = []
    for var in record["variants"]:  # each config.yaml was written when the sweep started
        cfg = compose.load_config([f"resume={run_dir / var['dir']}", *host])
        configs.append(dataclasses.replace(cfg, run_dir=str(run_dir / var["dir"]), resume=""))
    return Plan(run_dir, record["programs"], record["variants"], configs), record["argv"]


def run(argv: list[str], verbose: bool = True, stop_after: int | None = None) -> int:
    """Run (or with `resume=RUN_DIR` continue) a sweep; the exit code (0, 3, 128 + signal).

    stop_after: stop as on SIGTERM (checkpoints, exit 128 + 15) once a chunk reaches this
    iteration; for tests of resume.
    """
    resuming = any(a.startswith("resume=") and a != "resume=" for a in argv)
    if resuming:
        plan_, first_argv = _resume_plan(argv)
    else:
        plan_, first_argv = plan(argv), argv
    if plan_.configs[0].keep_checkpoints == 0:  # host keys: the same in every variant
        raise config_lib.ConfigError(
            "keep_checkpoints", "must be >= 1 in a sweep (its programs resume from checkpoints)"
        )
    run_dir = plan_.run_dir
    if not resuming:
        for path in (run_dir, *(cfg.run_dir for cfg in plan_.configs)):
            rundir.check_fresh(Path(path), plan_.configs[0].overwrite)
    existed = None if resuming else Path(run_dir).exists()
    Path(run_dir).mkdir(parents=True, exist_ok=True)
    with rundir.lock(Path(run_dir)):
        return _run_sweep(plan_, first_argv, verbose, stop_after, resuming, existed)


def _run_sweep(plan_, first_argv, verbose, stop_after, resuming, existed) -> int:
    if not resuming:
        for cfg in plan_.configs:  # every variant's config.yaml at once: a resume reads them
            rundir.write_config(cfg)
    run_dir = plan_.run_dir
    write_sweep(run_dir, first_argv, plan_)
    rc = 0
    for p, prog in enumerate(plan_.programs):
        members = [plan_.variants[i] for i in prog["variants"]]
        active = [
            v for v in members if v["status"] != "finished" and "non-finite" not in v["status"]
        ]
        if not active:
            continue
        label = f"program {p + 1}/{len(plan_.programs)}" + "".join(
            f" {k}={v}" for k, v in prog["keys"].items()
        )
        # A stop while the first program of a fresh sweep compiles undoes the start.
        first, existed = existed, None
        try:
            _run_program(plan_, active, label, verbose, stop_after, resuming, first)
        except runner.Interrupted as err:
            write_sweep(run_dir, first_argv, plan_)
            print(f"amf_jax.train: {err}", file=sys.stderr)
            return 128 + err.signum
        finally:
            write_sweep(run_dir, first_argv, plan_)
        if any("non-finite" in v["status"] for v in members):
            rc = 3
    if verbose:
        seeds = list(plan_.configs[0].seed + np.arange(plan_.configs[0].num_seeds))
        print("\n".join(variants_lib.summary(run_dir, plan_.variants, seeds)), flush=True)
    failed = [v for v in plan_.variants if "non-finite" in v["status"]]
    for v in failed:
        print(f"amf_jax.train: stopped: variant {v['dir']}: {v['status']}", file=sys.stderr)
    return rc


def _variant_metrics(num_s: int):
    """Variant v's metrics of a chunk: [max_chunk, V, S, ...] -> [S, max_chunk, ...]."""
    if num_s == 1:
        return lambda metrics, v: jax.tree.map(lambda x: x[:, v], metrics)
    return lambda metrics, v: jax.tree.map(lambda x: np.moveaxis(x[:, v], 0, 1), metrics)


def _run_program(plan_: Plan, members, label: str, verbose, stop_after, resuming, existed):
    """One program of the sweep: the variants `members` (records of plan_) as lanes.
    existed: None, or (the first program of a fresh sweep) whether its folder was there
    before the sweep, for what a signal while compiling undoes."""
    cfgs = [plan_.configs[v["index"]] for v in members]
    if resuming and lanes.resumes(cfgs):
        cfgs = [dataclasses.replace(c, resume=c.run_dir) for c in cfgs]
    base, top = cfgs[0], Path(plan_.run_dir)
    if existed is None:
        stop = (
            interrupt.sweep_resumable(top, label),
            lambda: (top / rundir.LOCK).unlink(missing_ok=True),
        )
    else:
        written = [top / variants_lib.SWEEP_FILE, *(Path(c.run_dir) for c in plan_.configs)]
        stop = interrupt.nothing_written(top), lambda: rundir.unstart(top, existed, written)
    t0 = time.perf_counter()
    one = len(cfgs) == 1  # a program of one variant runs as the plain run: its rows, bit for bit
    with interrupt.exit_on_signal(*stop):  # "compiling" said inside: a signal then is its
        if verbose and base.progress != "off":
            print(f"compiling: {label}, {len(cfgs)} variant(s) -> {top}", flush=True)
        if one:
            trainer = trainer_lib.make_trainer(base)
            kept = programs.config_parts([base])
            host, done, purge = lanes.start_one(trainer, base, kept)
        else:
            lanes_ = lanes.make_lanes(cfgs, [k.lstrip("+") for k in members[0]["values"]])
            trainer = lanes_.trainer
            kept = lanes.kept_parts(cfgs, lanes_.values)
            host, done, purge = lanes.start(lanes_, cfgs, kept)
        total = trainer.total_iterations
        max_chunk = runner.program_length(base.log_every, total)
        env_axis = (base.num_seeds > 1) + (not one)  # [V, S, E], [V, E], [S, E] or [E]
        state = parallel.place(jax.device_put(host), base.num_devices, env_axis)
        del host
        if one:
            program, args = runner.make_chunk_program(trainer, max_chunk), ()
        else:
            program, args = lanes_.program(max_chunk), (lanes_.values,)
        step = programs.compile_chunks(
            program, state, base.num_devices, env_axis, max_chunk, *args, kept=kept
        )
    compile_s = time.perf_counter() - t0
    num_v, num_s = len(cfgs), base.num_seeds
    mode = base.progress if verbose else "off"
    show = progress.Sweep(mode, total, num_v, num_s, label, [v["index"] for v in members])
    show.note(
        f"{label}: compiled in {compile_s:.1f}s: {num_v} variant(s) x {num_s} seed(s) = "
        f"{num_v * num_s} lanes, {total} iterations ({base.warmup_batches} warm-up) of "
        f"{base.batch_size} env steps -> {plan_.run_dir}"
        + (f" (resumed at iteration {done})" if base.resume else "")
    )
    for v in members:
        v["status"] = "running"

    def dropped(v: int, rows, bad: str, saved: int) -> None:
        where = f"iteration {saved}" if saved else "none"
        members[v]["status"] = f"non-finite {bad}; last good checkpoint: {where}"
        show.note(f"variant {members[v]['dir']}: {members[v]['status']}")

    seeds = base.seed + np.arange(num_s)
    sinks = []
    try:
        for cfg, p in zip(cfgs, purge, strict=True):
            sinks.append(runner.Sinks(Path(cfg.run_dir), base.keep_checkpoints, seeds, p))
        if one:
            metrics_of = of_state = lambda tree, v: tree  # noqa: E731
        else:
            metrics_of = _variant_metrics(num_s)
            of_state = lambda host, v: jax.tree.map(lambda x: x[v], host)  # noqa: E731
        program = runner.Program(step, metrics_of, of_state, compile_s)
        hooks = runner.Hooks(dropped, show.update, stop_after)
        out = runner.run(base, program, state, done, sinks, hooks)
    finally:
        show.close()
        for sink in sinks:
            sink.close()
    for v in members:
        if not v["status"].startswith("non-finite"):
            v["status"] = "finished" if out.signum is None else f"stopped at iteration {out.saved}"
    if out.signum is not None:
        raise runner.Interrupted(
            out.signum,
            f"{signal.Signals(out.signum).name}: checkpoints at iteration {out.saved} in the "
            f"variants of {plan_.run_dir}; continue with python -m amf_jax.train "
            f"resume={plan_.run_dir}",
        )
