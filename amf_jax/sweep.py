"""Sweeps, Hydra's multirun syntax: `python -m amf_jax.train -m env.beta=0.02,0.002 num_seeds=10`.

Every `key=a,b,c` of a `-m` / `--multirun` command line is one axis of a grid; the grid is the
product of the axes, in the order given. Two kinds of axes:

* **Variants** (the keys of `SWEEPABLE`): floats that enter the computation only as numbers
  (β, the learning rates, α₀, κ, c_reg, ...). All variants of one program are lanes beside the
  seeds in **one compiled program**: the state gets a leading variant axis before the seed
  axis ([V, S, ...], [V, ...] for one seed), and the trainer is built inside the program from
  the variant's config with the swept floats replaced by traced values (`substitute`), under
  `jax.vmap` over variants and seeds. Each variant's concrete config is validated first.
* **Programs** (every other key of the schema, and the groups env, method and preset): keys
  that change shapes or code (env, method, K, fusion, sizes, presets, and floats that a
  component reads as a Python number, e.g. `method.h`, `method.meta_clip`) expand into
  separate programs, run one after another, each with all the variants.

Not sweepable at all: `seed` (the seeds are the lanes of `num_seeds`) and the host-loop keys
(config.HOST_KEYS: run_dir, resume, progress, ...). A bad sweep (an unknown key, a list for
one of those, an empty list or an empty item in a list, a list whose values do not share one
program, e.g. `method.meta_lr=null,0.01`) raises ConfigError naming the key, which the CLI
prints as one line with exit code 2, before anything is written. (Issue 19's "a list for a key
that cannot be swept inside one program combined with one that can" is read as that last case:
its own example, `-m env=hopper,walker2d env.beta=0.02,0.002`, combines program and variant
axes, so that combination runs.)

Layout: `RUN_DIR/<i>/` for variant i (numbered over programs, then variants, as the grid
reads): `config.yaml` (that variant's values, `run_dir: RUN_DIR/<i>`), `run_info.json`,
`metrics.jsonl` (one row per iteration and seed), `tb/seed_<s>/` and `checkpoints/` with the
state of that variant alone ([S, ...]), exactly as a run of `num_seeds=S` writes them; so
`plot`, `render`, `report.py` and `resume=RUN_DIR/<i>` (a plain run from then on) work on it
unchanged. `RUN_DIR/sweep.json` lists the programs and variants with their overrides and
status. RUN_DIR is `run_dir=` if given, else `runs/sweep_<date>_<time>` (the per-run default
`runs/${env.name}_...` would differ between programs). `resume=RUN_DIR` (with `-m` or
without) continues every unfinished program of the sweep from the variants' latest
checkpoints; only host-loop keys may be given beside it.

Variant i, seed s is the run of that variant's values with `seed=s` alone: the same PRNG key
and the same program up to the batching, so the same metrics up to float rounding
(tests/test_sweep.py). A variant whose metrics or state turn NaN/Inf stops being logged and
checkpointed (its last good checkpoint stays, sweep.json says where it stopped), the other
variants go on, and the sweep exits with code 3 at the end; a resume leaves it out.
"""

import dataclasses
import datetime
import itertools
import json
import signal
import sys
import time
from pathlib import Path
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from amf_jax import checkpoint, errors, networks, parallel, rundir
from amf_jax import config as config_lib
from amf_jax import logging as log_lib
from amf_jax import train as train_lib
from amf_jax import trainer as trainer_lib

MULTIRUN_FLAGS = ("-m", "--multirun")
SWEEP_FILE = rundir.SWEEP_FILE

# Floats that only enter the computation as numbers (traced through optax schedules, the
# losses, the trust region and the initialisers): one program for all their variants.
# tests/test_sweep.py traces an iteration with every one of them swept. Others floats are
# read as Python numbers somewhere (`method.h`: float() in intrinsic/icm.py; `method.meta_clip`:
# 0 switches the clip off) and expand into separate programs.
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
    return bool(resume and resume[-1] and (Path(resume[-1]) / SWEEP_FILE).exists())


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


def _get(cfg, key: str):
    for part in key.split("."):
        cfg = getattr(cfg, part)
    return cfg


def substitute(cfg, values: dict):
    """`cfg` with the dotted keys of `values` replaced (nested `dataclasses.replace`); the
    values may be tracers. Raises nothing: the keys come from SWEEPABLE."""
    nested: dict = {}
    for key, value in values.items():
        head, _, rest = key.partition(".")
        if rest:
            nested.setdefault(head, {})[rest] = value
        else:
            nested[head] = value
    return dataclasses.replace(
        cfg,
        **{
            k: substitute(getattr(cfg, k), v) if isinstance(v, dict) else v
            for k, v in nested.items()
        },
    )


def _without(d: dict, keys) -> dict:
    flat = _flatten(d)
    return {k: v for k, v in flat.items() if k not in keys}


def _flatten(d: dict, prefix: str = "") -> dict:
    out = {}
    for k, v in d.items():
        if isinstance(v, dict):
            out.update(_flatten(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out


def check_program(cfgs: list, swept: list[str]) -> None:
    """The variants of one program may differ only in swept keys, each a number in all."""
    for key in swept:
        if not all(isinstance(_get(c, key), float) for c in cfgs):
            got = sorted({repr(_get(c, key)) for c in cfgs})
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
    programs, variants, configs = [], [], []
    for p, prog in enumerate(_grid(grid.programs)):
        members = []
        for var in _grid(grid.variants):
            i = len(variants)
            overrides = {**prog, **var}
            items = [
                *fixed,
                *(f"{k}={v}" for k, v in overrides.items()),
                f"run_dir={run_dir / str(i)}",
            ]
            cfg = train_lib.load_config(items)
            members.append(cfg)
            variants.append(
                {
                    "index": i,
                    "dir": str(i),
                    "program": p,
                    "overrides": overrides,
                    "values": {k: _get(cfg, k.lstrip("+")) for k in swept},
                    "status": "pending",
                }
            )
        check_program(members, [k.lstrip("+") for k in swept])
        configs += members
        programs.append({"keys": prog, "variants": [v["index"] for v in variants[-len(members) :]]})
    return Plan(run_dir, programs, variants, configs)


def _write_sweep(run_dir: Path, argv: list[str], plan_: Plan) -> None:
    record = {
        "argv": [a for a in argv if a not in MULTIRUN_FLAGS],
        "swept": sorted({k for v in plan_.variants for k in v["values"]}),
        "programs": plan_.programs,
        "variants": plan_.variants,
    }
    tmp = run_dir / (SWEEP_FILE + ".tmp")
    tmp.write_text(json.dumps(record, indent=1) + "\n")
    tmp.replace(run_dir / SWEEP_FILE)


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
    record = json.loads((run_dir / SWEEP_FILE).read_text())
    host = [a for a in items if not a.startswith("resume=")]
    configs = []
    for var in record["variants"]:  # each config.yaml was written when the sweep started
        cfg = train_lib.load_config([f"resume={run_dir / var['dir']}", *host])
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
    Path(run_dir).mkdir(parents=True, exist_ok=True)
    with rundir.lock(Path(run_dir)):
        return _run_sweep(plan_, first_argv, verbose, stop_after, resuming)


def _run_sweep(plan_, first_argv, verbose, stop_after, resuming) -> int:
    if not resuming:
        for cfg in plan_.configs:  # every variant's config.yaml at once: a resume reads them
            rundir.write_config(cfg)
    run_dir = plan_.run_dir
    _write_sweep(run_dir, first_argv, plan_)
    rc = 0
    for p, prog in enumerate(plan_.programs):
        members = [plan_.variants[i] for i in prog["variants"]]
        active = [
            v
            for v in members
            if v["status"] not in ("finished",) and "non-finite" not in v["status"]
        ]
        if not active:
            continue
        label = f"program {p + 1}/{len(plan_.programs)}" + "".join(
            f" {k}={v}" for k, v in prog["keys"].items()
        )
        try:
            _run_program(plan_, active, label, verbose, stop_after, resuming)
        except train_lib.Interrupted as err:
            _write_sweep(run_dir, first_argv, plan_)
            print(f"amf_jax.train: {err}", file=sys.stderr)
            return 128 + err.signum
        finally:
            _write_sweep(run_dir, first_argv, plan_)
        if any("non-finite" in v["status"] for v in members):
            rc = 3
    failed = [v for v in plan_.variants if "non-finite" in v["status"]]
    for v in failed:
        print(f"amf_jax.train: stopped: variant {v['index']}: {v['status']}", file=sys.stderr)
    return rc


def _over_lanes(base, num_seeds: int, fn):
    """`fn(trainer, x)` vmapped over variants, then seeds: a function of (values, x) with
    values {key: [V]} and x's leaves [V, S, ...] ([V, ...] for one seed). Each variant's
    trainer is built inside the trace from `base` with its swept values (tracers)."""

    def per_variant(values, x):
        trainer = trainer_lib.make_trainer(substitute(base, values), validated=True)
        one = lambda xs: fn(trainer, xs)  # noqa: E731
        return jax.vmap(one)(x) if num_seeds > 1 else one(x)

    return jax.vmap(per_variant)


class Lanes(NamedTuple):
    """One program of a sweep: V variants x S seeds as lanes (also used by benchmarks).

    init(keys) -> state with leaves [V, S, ...] ([V, ...] for one seed); keys: [V, S, 2].
    iteration(state) -> (state, metrics [V, S, ...]), the lanes' shared warm-up test taken
    outside the vmaps. phase(name) -> the trainer phase `name` ("model", "rollout", "learn")
    over the lanes, its per-lane args batched like the state. These hold the swept values as
    constants. init_with(values, keys) and program(max_length) -> `(state, n, values) ->
    (state, metrics [max_length, V, S, ...])`, train.make_chunk_program over the lanes, take
    them as arguments instead, so sweeps of other values of the same keys reuse the compiled
    program. trainer: the first variant's, concrete (shapes, total_iterations).
    """

    init: object
    iteration: object
    phase: object
    init_with: object
    program: object
    keys: np.ndarray
    values: dict
    trainer: trainer_lib.Trainer


def make_lanes(cfgs: list, swept: list[str]) -> Lanes:
    """The lanes of the variants `cfgs` (validated configs that differ only in `swept`)."""
    base = dataclasses.replace(cfgs[0], resume="")
    num_v, num_s = len(cfgs), base.num_seeds
    dtype = networks.default_float()  # as the configs' Python floats become
    values = {k: np.asarray([_get(c, k) for c in cfgs], dtype) for k in swept}
    seeds = base.seed + np.arange(num_s)
    one = jax.vmap(jax.random.PRNGKey)(seeds) if num_s > 1 else jax.random.PRNGKey(base.seed)
    keys = np.stack([np.asarray(one)] * num_v)
    trainer = trainer_lib.make_trainer(base)

    def init_with(values, keys):
        return _over_lanes(base, num_s, lambda t, k: t.init(k))(values, keys)

    def iteration_with(values, state, warm=None):
        if warm is None:  # all lanes share the iteration count: one unbatched warm-up test
            warm = state.iteration.reshape(-1)[0] < base.warmup_batches
        return _over_lanes(base, num_s, lambda t, x: t.iteration(x, warm))(values, state)

    def phase(name):
        def run(*args):
            step = lambda t, a: getattr(t.phases, name)(*a)  # noqa: E731
            return _over_lanes(base, num_s, step)(values, args)

        return run

    def program(max_length: int):
        lanes_cfg = dataclasses.replace(base, num_seeds=1)  # the lanes' vmaps are inside

        def run(state, n, values):
            step = lambda s, warm=None: iteration_with(values, s, warm)  # noqa: E731
            as_trainer = trainer._replace(iteration=step, config=lanes_cfg)
            return train_lib.make_chunk_program(as_trainer, max_length)(state, n)

        return run

    return Lanes(
        init=lambda keys: init_with(values, keys),
        iteration=lambda state, warm=None: iteration_with(values, state, warm),
        phase=phase,
        init_with=init_with,
        program=program,
        keys=keys,
        values=values,
        trainer=trainer,
    )


def _slice(tree, v: int):
    return jax.tree.map(lambda x: x[v], tree)


def _variant_rows(metrics, v: int, n: int, num_s: int, seeds, extra: dict) -> list[dict]:
    """Variant v's training rows of a chunk; metrics leaves [max_chunk, V, S, ...] (host)."""
    mine = jax.tree.map(lambda x: np.moveaxis(x[:, v], 0, 1) if num_s > 1 else x[:, v], metrics)
    rows = []
    for seed, m in zip(seeds, train_lib._split_seeds(mine, num_s), strict=True):
        for row in log_lib.rows(m, n):
            row.update(seed=int(seed), **extra)
            if not row.pop("warmup"):
                rows.append(row)
    return rows


def _open(cfg, like) -> tuple[object, int, int | None]:
    """A variant's directory: fresh (emptied, config.yaml written) or, with cfg.resume, its
    latest checkpoint read into `like`. -> (host state or None, iteration, purge step)."""
    run_dir = Path(cfg.run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    metrics = run_dir / "metrics.jsonl"
    if not cfg.resume:
        rundir.start_fresh(cfg)
        rundir.write_run_info(run_dir, None)
        return None, 0, None
    step = checkpoint.latest_step(run_dir)
    if step is None:
        raise config_lib.ConfigError("resume", f"{run_dir} has no checkpoint")
    host, record = checkpoint.load(run_dir, like, step)
    done = int(record["iteration"])
    rundir.truncate_metrics(metrics, done)
    rundir.write_run_info(run_dir, done)
    return host, done, int(record["env_steps"]) + 1


def _start(lanes: Lanes, cfgs: list) -> tuple[object, int, list]:
    """The lanes' first state: init, or the variants' checkpoints stacked on the variant axis
    (all at one iteration). -> (host state, iteration, purge steps)."""
    like = None  # the state to restore into: traced only to resume (a fresh start traces init_with)
    if cfgs[0].resume:
        single = jax.vmap(lanes.trainer.init) if cfgs[0].num_seeds > 1 else lanes.trainer.init
        like = jax.eval_shape(single, jnp.asarray(lanes.keys[0]))
    opened = [_open(cfg, like) for cfg in cfgs]
    if not cfgs[0].resume:
        host = jax.jit(lanes.init_with)(lanes.values, lanes.keys)
        return jax.device_get(host), 0, [None] * len(cfgs)
    done = {d for _, d, _ in opened}
    if len(done) != 1:
        raise config_lib.ConfigError(
            "resume", f"the variants' checkpoints are at different iterations {sorted(done)}"
        )
    state = jax.tree.map(lambda *xs: np.stack(xs), *(h for h, _, _ in opened))
    return state, done.pop(), [p for _, _, p in opened]


def _compile(lanes: Lanes, state, base, max_chunk: int):
    """The chunk program of train.make_chunk_program over the lanes, compiled for `state`
    (placed on the devices, environments split over num_devices)."""
    env_axis = 1 + (base.num_seeds > 1)  # [V, S, E] or [V, E]
    state = parallel.place(jax.device_put(state), base.num_devices, env_axis)
    placed = parallel.jit_shardings(state, base.num_devices, env_axis)
    if placed:  # the iteration count n: replicated, as the metrics
        placed["in_shardings"] = (*placed["in_shardings"], placed["out_shardings"][1])
    if placed:  # the swept values: replicated
        placed["in_shardings"] = (*placed["in_shardings"], placed["out_shardings"][1])
    jitted = jax.jit(lanes.program(max_chunk), donate_argnums=0, **placed)
    return state, jitted.lower(state, np.int32(max_chunk), lanes.values).compile()


def _resumes(cfgs: list) -> bool:
    """Whether a program of a resumed sweep continues (all its variants have a checkpoint)
    or starts afresh (none has: it had not started); ConfigError if only some have."""
    have = [checkpoint.latest_step(c.run_dir) is not None for c in cfgs]
    if any(have) and not all(have):
        missing = [c.run_dir for c, h in zip(cfgs, have, strict=True) if not h]
        raise config_lib.ConfigError("resume", f"no checkpoint in {', '.join(missing)}")
    return all(have)


def _run_program(plan_: Plan, members: list[dict], label: str, verbose, stop_after, resuming):
    """One program of the sweep: the variants `members` (records of plan_) as lanes."""
    cfgs = [plan_.configs[v["index"]] for v in members]
    if resuming and _resumes(cfgs):
        cfgs = [dataclasses.replace(c, resume=c.run_dir) for c in cfgs]
    base = cfgs[0]
    t0 = time.perf_counter()
    lanes = make_lanes(cfgs, [k.lstrip("+") for k in members[0]["values"]])
    host, done, purge = _start(lanes, cfgs)
    total = lanes.trainer.total_iterations
    max_chunk = min(base.log_every, total)
    state, compiled = _compile(lanes, host, base, max_chunk)
    del host
    compile_s = time.perf_counter() - t0
    num_v, num_s = len(cfgs), base.num_seeds
    show = _Progress(
        base.progress if verbose else "off",
        total,
        num_v,
        num_s,
        label,
        [v["index"] for v in members],
    )
    show.note(
        f"{label}: compiled in {compile_s:.1f}s: {num_v} variant(s) x {num_s} seed(s) = "
        f"{num_v * num_s} lanes, {total} iterations ({base.warmup_batches} warm-up) of "
        f"{base.batch_size} env steps -> {plan_.run_dir}"
        + (f" (resumed at iteration {done})" if base.resume else "")
    )
    for v in members:
        v["status"] = "running"
    dirs = [Path(c.run_dir) for c in cfgs]
    seeds = base.seed + np.arange(num_s)
    sinks = _Sinks(dirs, base.keep_checkpoints, seeds, purge)
    try:
        step = lambda state, n: compiled(state, n, lanes.values)  # noqa: E731
        ctx = _Context(base, compile_s, members, sinks, show, stop_after, plan_.run_dir)
        _loop(ctx, step, state, done)
    finally:
        show.close()
        sinks.close()


class _Sinks:
    """Per variant: metrics.jsonl, TensorBoard events and the checkpoint manager."""

    def __init__(self, dirs, keep, seeds, purge):
        self.writers = [log_lib.JsonlWriter(str(d / "metrics.jsonl")) for d in dirs]
        self.boards = [
            log_lib.TensorBoardWriter(str(d / "tb"), seeds, p)
            for d, p in zip(dirs, purge, strict=True)
        ]
        self.managers = [checkpoint.manager(d, keep) for d in dirs]

    def write(self, v: int, rows: list[dict]) -> None:
        for row in rows:
            self.writers[v].write(row)
            self.boards[v].write(row)

    def close(self) -> None:
        for sink in (*self.writers, *self.boards, *self.managers):
            sink.close()


class _Context(NamedTuple):
    base: config_lib.TrainConfig
    compile_s: float
    members: list[dict]
    sinks: _Sinks
    show: "_Progress"
    stop_after: int | None
    run_dir: Path


def _loop(ctx: _Context, step, state, done: int) -> None:
    """Chunks until the end, a signal or `stop_after`; per variant between chunks: its rows,
    the NaN/Inf check (a bad variant stops being logged) and its checkpoint."""
    base, compile_s, members, sinks, show, stop_after = ctx[:6]
    total = base.warmup_batches + base.num_iterations
    num_s, seeds = base.num_seeds, base.seed + np.arange(base.num_seeds)
    alive, saved, since, last_save = [True] * len(members), done, 0, time.monotonic()
    with train_lib._Signals() as signals:
        while done < total and signals.received is None:
            n = train_lib.chunk_size(done, total, base.warmup_batches, base.log_every)
            t = time.perf_counter()
            state, metrics = step(state, np.int32(n))
            metrics = jax.device_get(metrics)
            wall = time.perf_counter() - t
            done, since = done + n, since + 1
            stop = signals.received is not None or (stop_after is not None and done >= stop_after)
            due = train_lib._checkpoint_due(base, since, time.monotonic() - last_save)
            save = due or done >= total or stop
            host = jax.device_get(state) if save else None
            extra = {"sps": n * base.batch_size * num_s / wall, "compile_s": compile_s}
            means = [None] * len(members)
            for v, member in enumerate(members):
                if not alive[v]:
                    continue
                rows = _variant_rows(metrics, v, n, num_s, seeds, extra)
                bad = train_lib._first_nonfinite_row(rows)
                if bad is None and save:
                    bad = train_lib._save(sinks.managers[v], _slice(host, v), done, saved)
                if bad is not None:
                    alive[v] = False
                    where = f"iteration {saved}" if saved else "none"
                    member["status"] = f"non-finite {bad}; last good checkpoint: {where}"
                    show.note(f"variant {member['index']}: {member['status']}")
                    continue
                sinks.write(v, rows)
                means[v] = train_lib.seed_mean(rows) if rows else None
            if save:
                saved, since, last_save = done, 0, time.monotonic()
            show.update(means, done, wall / n)
            if stop and done < total and signals.received is None:
                signals.received = signal.SIGTERM
        for v, member in enumerate(members):
            if alive[v]:
                member["status"] = "finished" if done >= total else f"stopped at iteration {saved}"
        if signals.received is not None and done < total:
            name = signal.Signals(signals.received).name
            raise train_lib.Interrupted(
                signals.received,
                f"{name}: checkpoints at iteration {saved} in {ctx.run_dir}/<i>; continue "
                f"with python -m amf_jax.train resume={ctx.run_dir}",
            )


class _Progress:
    """The sweep as a whole: iterations of the program, env steps/s over all lanes, ETA, and
    the best and worst variant's return (mean over its seeds). `bar` (rich), `lines`, `off`."""

    def __init__(self, mode: str, total: int, num_v: int, num_s: int, label: str, indices):
        if mode == "auto":
            mode = "bar" if sys.stdout.isatty() else "lines"
        self._mode, self._total, self._num_s = mode, total, num_s
        self._lanes, self._label, self._indices = num_v * num_s, label, list(indices)
        self._bar = None
        if mode == "bar":
            from rich import progress

            self._bar = progress.Progress(
                progress.TextColumn("[bold]{task.description}"),
                progress.BarColumn(),
                progress.MofNCompleteColumn(),
                progress.TextColumn("it  {task.fields[sps]} env steps/s"),
                progress.TimeRemainingColumn(),
                progress.TextColumn("{task.fields[spread]}"),
                refresh_per_second=4,
            )
            self._bar.start()
            self._task = self._bar.add_task(label, total=total, sps="-", spread="")

    def spread(self, means: list) -> str:
        """`return best R (variant i) worst R (variant j)` over the variants logged."""
        got = [
            (m["episode_return"], i)
            for m, i in zip(means, self._indices, strict=True)
            if m is not None and m.get("episode_return") is not None
        ]
        if not got:
            return "return -"
        (best, i), (worst, j) = max(got), min(got)
        return f"return best {best:.1f} (variant {i}) worst {worst:.1f} (variant {j})"

    def update(self, means: list, done: int, seconds_per_iteration: float) -> None:
        rows = [m for m in means if m is not None]
        # A row's sps is one variant's (its seeds'); the sweep's is that times the variants.
        sps = f"{rows[0]['sps'] * self._lanes / self._num_s:.0f}" if rows else "-"
        eta = datetime.timedelta(seconds=round((self._total - done) * seconds_per_iteration))
        if self._bar is not None:
            self._bar.update(self._task, completed=done, sps=sps, spread=self.spread(means))
        elif self._mode == "lines":
            steps = f"steps {rows[0]['env_steps']}" if rows else "warm-up"
            print(
                f"{self._label}  it {done}/{self._total}  {steps}  {self.spread(means)}  "
                f"sps {sps} ({self._lanes} lanes)  ETA {eta}",
                flush=True,
            )

    def note(self, text: str) -> None:
        if self._bar is not None:
            self._bar.console.print(text)
        elif self._mode != "off":
            print(text, flush=True)

    def close(self) -> None:
        if self._bar is not None:
            self._bar.stop()


def main(argv: list[str]) -> int:
    """The CLI of a sweep (train.main hands `-m` command lines here): exit codes as train's."""
    try:
        return run(argv)
    except config_lib.ConfigError as err:
        print(f"amf_jax.train: bad config: {err}", file=sys.stderr)
        return 2
    except (checkpoint.CheckpointError, OSError) as err:
        text = errors.os_error(err) if isinstance(err, OSError) else str(err)
        print(f"amf_jax.train: {text}", file=sys.stderr)
        return 2
    except Exception as err:
        if not errors.is_oom(err):
            raise
        print(errors.resource_line(err, "Fewer lanes fit"), file=sys.stderr)
        return 2
