"""One program of a sweep: V variants x S seeds as lanes of one compiled program.

The state gets a leading variant axis before the seed axis ([V, S, ...], [V, ...] for one
seed), and each variant's trainer is built inside the trace from the first variant's config
with the swept floats replaced by traced values (`substitute`), under `jax.vmap` over variants
and seeds.
"""

import dataclasses
from pathlib import Path
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from amf_jax import checkpoint, networks, programs, rundir, runner
from amf_jax import config as config_lib
from amf_jax import trainer as trainer_lib


def value(cfg, key: str):
    """The value of a dotted key of a config: `value(cfg, "ppo.clip")`."""
    for part in key.split("."):
        cfg = getattr(cfg, part)
    return cfg


def substitute(cfg, values: dict):
    """`cfg` with the dotted keys of `values` replaced (nested `dataclasses.replace`); the
    values may be tracers. Raises nothing: the keys come from sweep.SWEEPABLE."""
    nested: dict = {}
    for key, val in values.items():
        head, _, rest = key.partition(".")
        if rest:
            nested.setdefault(head, {})[rest] = val
        else:
            nested[head] = val
    return dataclasses.replace(
        cfg,
        **{
            k: substitute(getattr(cfg, k), v) if isinstance(v, dict) else v
            for k, v in nested.items()
        },
    )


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
    (state, metrics [max_length, V, S, ...])`, runner.make_chunk_program over the lanes, take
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
    values = {k: np.asarray([value(c, k) for c in cfgs], dtype) for k in swept}
    trainer = trainer_lib.make_trainer(base)
    keys = np.stack([np.asarray(runner.seeds_init(trainer)[1])] * num_v)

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
            return runner.make_chunk_program(as_trainer, max_length)(state, n)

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


def _fresh(cfg) -> None:
    """A variant's directory made, emptied of an earlier run, config.yaml and run_info written."""
    Path(cfg.run_dir).mkdir(parents=True, exist_ok=True)
    rundir.start_fresh(cfg)
    rundir.write_run_info(Path(cfg.run_dir), None)


def _reopen(cfg, like) -> tuple[object, int, int]:
    """A variant's newest checkpoint read into `like`, its metrics cut back to it, a start
    added to run_info. -> (host state, iteration, TensorBoard purge step)."""
    host, done, purge = runner.restore(Path(cfg.run_dir), like)
    rundir.truncate_metrics(Path(cfg.run_dir) / "metrics.jsonl", done)
    rundir.write_run_info(Path(cfg.run_dir), done)
    return host, done, purge


def start(lanes_: Lanes, cfgs: list, kept: str) -> tuple[object, int, list]:
    """The lanes' first state: init (each variant's directory emptied, its config.yaml
    written; its program kept under `kept`, `kept_parts`), or the variants' checkpoints
    stacked on the variant axis (all at one iteration). -> (host state, iteration,
    TensorBoard purge steps)."""
    if not cfgs[0].resume:
        for cfg in cfgs:
            _fresh(cfg)
        host = programs.first_state(
            lanes_.init_with, lanes_.values, lanes_.keys, kept=kept, num_devices=cfgs[0].num_devices
        )
        return host, 0, [None] * len(cfgs)
    single, _ = runner.seeds_init(lanes_.trainer)
    like = jax.eval_shape(single, jnp.asarray(lanes_.keys[0]))
    opened = [_reopen(cfg, like) for cfg in cfgs]
    done = {d for _, d, _ in opened}
    if len(done) != 1:
        raise config_lib.ConfigError(
            "resume", f"the variants' checkpoints are at different iterations {sorted(done)}"
        )
    state = jax.tree.map(lambda *xs: np.stack(xs), *(h for h, _, _ in opened))
    return state, done.pop(), [p for _, _, p in opened]


def kept_parts(cfgs: list, values: dict) -> str:
    """What a program of the lanes of `cfgs` is kept under (amf_jax.programs): the variants'
    configs and the swept keys, whose values it takes as arguments."""
    return programs.config_parts(cfgs) + repr(sorted(values))


def resumes(cfgs: list) -> bool:
    """Whether a program of a resumed sweep continues (all its variants have a checkpoint)
    or starts afresh (none has: it had not started); ConfigError if only some have."""
    have = [checkpoint.latest_step(c.run_dir) is not None for c in cfgs]
    if any(have) and not all(have):
        missing = [c.run_dir for c, h in zip(cfgs, have, strict=True) if not h]
        raise config_lib.ConfigError("resume", f"no checkpoint in {', '.join(missing)}")
    return all(have)


def start_one(trainer: trainer_lib.Trainer, cfg, kept: str) -> tuple[object, int, list]:
    """`start` for a program of one variant, which runs as a plain run does (no variant axis,
    the variant's values as constants): its rows are the plain run's, bit for bit."""
    init, keys = runner.seeds_init(trainer)
    if not cfg.resume:
        _fresh(cfg)
        return programs.first_state(init, keys, kept=kept, num_devices=cfg.num_devices), 0, [None]
    host, done, purge = _reopen(cfg, jax.eval_shape(init, keys))
    return host, done, [purge]
