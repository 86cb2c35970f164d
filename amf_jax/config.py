"""Frozen config schemas and their checks. Hydra YAML becomes these once, in `amf_jax.compose`.

Every hyperparameter of the paper's App. D is a field here with the paper's value as default.
`validate` is the one place a config's values are checked (ConfigError naming the key); the
library functions take a validated config's values as given. It imports no JAX, so scripts
can read and check configs without it.
"""

import dataclasses
import difflib
import types
import typing
from typing import Any

METHODS = (
    "amf",
    "amf_mse",
    "amf_nn",
    "curiosity",
    "disagreement",
    "hashing",
    "infogain",
    "module",
    "ppo",
    "surprise",
)
FUSIONS = ("alpha", "min", "mean", "max", "fixed")
# The paper's six, by their names in brax's registry; TEST_ENVS: envs.ToyEnv, for tests.
ENV_NAMES = ("hopper", "walker2d", "ant", "halfcheetah", "humanoid", "inverted_pendulum")
TEST_ENVS = ("toy",)
SCHEDULES = ("phase", "step")  # method.model.schedule (model_update.update)
INITS = ("orthogonal", "glorot")  # method.model.init (dynamics.init)
LINE_SEARCHES = ("auto", "parallel", "sequential")  # method.model.line_search (trust_region)
NORMALIZERS = ("differentiate", "hold")  # method.meta_normalizer (meta.MetaSpec)


class ConfigError(ValueError):
    """A bad config value: `key` names it, the message says what is allowed."""

    def __init__(self, key: str, message: str):
        super().__init__(f"{key}: {message}")
        self.key = key


@dataclasses.dataclass(frozen=True)
class EnvConfig:
    name: str = "hopper"
    delay: int = 40
    episode_length: int = 1000
    solver_iterations: int = 1
    ls_iterations: int = 4
    beta: float = 0.02
    alpha_lr: float = 0.01
    budget: int = 3_000_000


@dataclasses.dataclass(frozen=True)
class PPOConfig:
    gamma: float = 0.99
    gae_lambda: float = 0.95
    clip: float = 0.2
    value_coef: float = 0.5
    ent_coef: float = 0.0
    policy_lr: float = 3e-4
    ext_value_lr: float = 1e-4
    epochs: int = 10
    minibatch_size: int = 64
    max_grad_norm: float = 0.5
    normalize_reward: bool = True
    hidden: tuple[int, ...] = (64, 64)


@dataclasses.dataclass(frozen=True)
class DynamicsConfig:
    """Static configuration of the dynamics ensemble and its model phase (App. D)."""

    num_models: int = 2  # K
    hidden: tuple[int, ...] = (64, 64)
    kappa: float = 1e-3  # trust region: E[KL(P_new||P_old)] <= kappa
    c_reg: float = 0.01  # L2 coefficient on all of a model's parameters (eq. 10)
    cg_iters: int = 10
    cg_damping: float = 0.01
    backtrack_iters: int = 10
    backtrack_ratio: float = 0.5
    accept_ratio: float = 1.5  # accept when KL <= accept_ratio * kappa and objective improved
    batch_size: int = 2048  # L': each model's own batch D'_i from the replay buffer
    minibatch_size: int = 64  # L'_mini
    epochs: int = 4  # N'
    optimizer: str = "trust_region"  # or "adam" (an option for speed, never the default)
    adam_lr: float = 1e-3
    schedule: str = "phase"  # "phase": others and q held at l-1 for the phase | "step"
    init: str = "orthogonal"  # "orthogonal" (hidden sqrt(2), output out_init_scale) | "glorot"
    out_init_scale: float = 0.01
    # Speed options of the trust-region step (trust_region_step's docstring):
    line_search: str = "auto"  # "parallel" (all candidates at once) | "sequential" | "auto"
    fisher_every: int = 1  # Fisher-vector products on every n-th sample (authors' code: 5)


@dataclasses.dataclass(frozen=True)
class MethodConfig:
    name: str = "amf"
    num_models: int = 2
    fusion: str = "alpha"
    alpha_init: float = 0.0
    meta_inner: str = "adam"
    meta_eps: float = 1e-5  # Adam's epsilon for alpha (LIRPG's meta-optimiser)
    meta_clip: float = 0.5  # global-norm clip of the alpha gradient (LIRPG); 0 = none
    meta_normalizer: str = "hold"  # eq. 16's denominator inside J: hold | differentiate
    # Beyond the paper (docs/design.md); the defaults are the paper's.
    center: float = 0.0  # c: eq. 16's numerator f - c * mean f (1: the bonus has batch mean 0)
    ensemble_weight: float = 1.0  # w: r^j = w (log q_j - log gamma_j) + learning progress
    model_target: str = "next"
    model: DynamicsConfig = dataclasses.field(default_factory=DynamicsConfig)
    # Baselines (amf_jax/intrinsic/, configs/method/*.yaml say which method reads what).
    meta_lr: float | None = None  # meta-parameter Adam lr; None -> env.alpha_lr
    ext_coef: float = 1.0  # r_total = ext_coef * r_ext + env.beta * r_int (LIRPG module)
    activation: str = "tanh"  # amf_nn: fusion network's hidden activation, tanh | linear
    fusion_hidden: int = 0  # amf_nn: hidden width; 0 -> 2K (App. E)
    h: float = 0.0  # infogain: weight of the homeostatic term (Table 1)
    feature_size: int = 64  # curiosity / infogain: ICM feature width
    forward_weight: float = 0.2  # curiosity / infogain: ICM's (1-w)*L_inverse + w*L_forward
    hash_bits: int = 32  # hashing: k, bits of the SimHash code
    hash_tables: int = 3  # hashing: rows of the count-min sketch
    hash_buckets: int = 1 << 20  # hashing: buckets per row


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    seed: int = 0
    num_seeds: int = 1
    num_devices: int = 1
    total_steps: int = 3_000_000
    num_envs: int = 16
    unroll_length: int = 128
    run_dir: str = "runs/default"
    replay_capacity: int = 1_100_000
    warmup_batches: int = 40
    log_every: int = 5
    # Host-loop keys (amf_jax.runner): they change how a run is kept and shown, not what it
    # computes, so a resume may change them (HOST_KEYS).
    resume: str = ""  # a run directory to continue from its latest checkpoint
    overwrite: bool = False  # a fresh run may replace the run that run_dir holds
    checkpoint_every: int = 1  # chunks between checkpoints (one is also written at the end)
    checkpoint_minutes: float = 5.0  # and wall-clock minutes between them
    keep_checkpoints: int = 3
    progress: str = "auto"  # auto (bar on a terminal, else lines) | bar | lines | off
    env: EnvConfig = dataclasses.field(default_factory=EnvConfig)
    ppo: PPOConfig = dataclasses.field(default_factory=PPOConfig)
    method: MethodConfig = dataclasses.field(default_factory=MethodConfig)

    @property
    def batch_size(self) -> int:
        return self.num_envs * self.unroll_length

    @property
    def num_iterations(self) -> int:
        """Training iterations (the warm-up is extra): ceil(total_steps / batch)."""
        return -(-self.total_steps // self.batch_size)


HOST_KEYS = (
    "run_dir",
    "resume",
    "overwrite",
    "checkpoint_every",
    "checkpoint_minutes",
    "keep_checkpoints",
    "progress",
)


def _positive(key: str, value: Any) -> None:
    if not value > 0:
        raise ConfigError(key, f"must be > 0, got {value}")


def _at_least(key: str, value: Any, low: int) -> None:
    if not value >= low:
        raise ConfigError(key, f"must be >= {low}, got {value}")


def _choice(key: str, value: Any, allowed: tuple) -> None:
    if value not in allowed:
        raise ConfigError(key, f"unknown value {value!r}; allowed: {', '.join(allowed)}")


def validate(cfg: TrainConfig) -> TrainConfig:
    """Check every value the trainer and the host loop rely on; raise ConfigError naming the
    key. Returns `cfg`.

    Every check of a config's values is here and runs on the concrete config, before
    anything is traced: `from_dict` (so `compose.load_config`), `compose.check_resume` and
    `trainer.make_trainer` call it. A sweep checks each variant here, then builds its
    trainers from a config whose swept floats are tracers (`make_trainer(validated=True)`).
    """
    _check_run(cfg)
    _check_env(cfg.env, cfg.method.name)
    _check_ppo(cfg)
    _check_method(cfg.method)
    _check_model(cfg.method.model)
    return cfg


def _check_run(cfg: TrainConfig) -> None:
    for key in (
        "num_seeds",
        "num_devices",
        "total_steps",
        "num_envs",
        "unroll_length",
        "replay_capacity",
        "log_every",
        "checkpoint_every",
    ):
        _positive(key, getattr(cfg, key))
    _choice("progress", cfg.progress, ("auto", "bar", "lines", "off"))
    if cfg.keep_checkpoints < 0:
        raise ConfigError(
            "keep_checkpoints", f"must be >= 0 (0: none written), got {cfg.keep_checkpoints}"
        )
    _at_least("checkpoint_minutes", cfg.checkpoint_minutes, 0)
    if cfg.num_envs % cfg.num_devices:
        raise ConfigError(
            "num_devices", f"{cfg.num_devices} does not divide num_envs = {cfg.num_envs}"
        )
    _at_least("warmup_batches", cfg.warmup_batches, 0)
    if cfg.replay_capacity < cfg.batch_size:
        raise ConfigError(
            "replay_capacity",
            f"{cfg.replay_capacity} is smaller than one batch ({cfg.batch_size})",
        )


def _check_env(env: EnvConfig, method: str) -> None:
    _choice("env.name", env.name, ENV_NAMES + TEST_ENVS)
    for key in ("episode_length", "solver_iterations", "ls_iterations"):
        _positive(f"env.{key}", getattr(env, key))
    _at_least("env.delay", env.delay, 0)
    if method != "ppo":
        _positive("env.beta", env.beta)
        _positive("env.alpha_lr", env.alpha_lr)


def _check_ppo(cfg: TrainConfig) -> None:
    for key in ("epochs", "minibatch_size", "policy_lr", "ext_value_lr", "gamma"):
        _positive(f"ppo.{key}", getattr(cfg.ppo, key))
    if cfg.batch_size % cfg.ppo.minibatch_size:
        raise ConfigError(
            "ppo.minibatch_size",
            f"{cfg.ppo.minibatch_size} does not divide the batch num_envs*unroll_length = "
            f"{cfg.num_envs}*{cfg.unroll_length} = {cfg.batch_size}",
        )


def _check_method(m: MethodConfig) -> None:
    _choice("method.name", m.name, METHODS)
    _choice("method.fusion", m.fusion, FUSIONS)
    _choice("method.meta_inner", m.meta_inner, ("adam", "sgd"))
    _choice("method.model_target", m.model_target, ("next", "delta"))
    _choice("method.meta_normalizer", m.meta_normalizer, NORMALIZERS)
    _choice("method.activation", m.activation, ("tanh", "linear"))
    _positive("method.meta_eps", m.meta_eps)
    _at_least("method.meta_clip", m.meta_clip, 0)
    for key in ("center", "ensemble_weight"):
        value = getattr(m, key)
        if not 0.0 <= value <= 1.0:
            raise ConfigError(f"method.{key}", f"must be in [0, 1], got {value}")
    if m.meta_lr is not None:
        _positive("method.meta_lr", m.meta_lr)
    _at_least("method.ext_coef", m.ext_coef, 0)
    for key in ("feature_size", "hash_bits", "hash_tables", "hash_buckets"):
        _positive(f"method.{key}", getattr(m, key))
    if m.hash_buckets * m.hash_bits >= 2**31:
        raise ConfigError(
            "method.hash_buckets",
            f"hash_buckets * hash_bits = {m.hash_buckets} * {m.hash_bits} "
            "must be < 2**31 (int32 bucket arithmetic)",
        )
    _at_least("method.num_models", m.num_models, 1)  # K; the methods copy it to model.num_models


def _check_model(m: DynamicsConfig) -> None:
    _choice("method.model.optimizer", m.optimizer, ("trust_region", "adam"))
    _choice("method.model.schedule", m.schedule, SCHEDULES)
    _choice("method.model.init", m.init, INITS)
    _positive("method.model.out_init_scale", m.out_init_scale)
    for key in ("batch_size", "minibatch_size", "epochs", "kappa"):
        _positive(f"method.model.{key}", getattr(m, key))
    if m.batch_size % m.minibatch_size:
        raise ConfigError(
            "method.model.minibatch_size",
            f"{m.minibatch_size} does not divide method.model.batch_size = {m.batch_size}",
        )
    if m.optimizer == "trust_region":
        for key in ("cg_iters", "backtrack_iters", "fisher_every"):
            _at_least(f"method.model.{key}", getattr(m, key), 1)
        _choice("method.model.line_search", m.line_search, LINE_SEARCHES)


def key_paths(cls=None, prefix: str = "") -> list[str]:
    """Every leaf key of the config schema, dotted: `num_envs`, `method.model.kappa`, ..."""
    out = []
    for f in dataclasses.fields(cls or TrainConfig):
        if dataclasses.is_dataclass(f.type):
            out += key_paths(f.type, f"{prefix}{f.name}.")
        else:
            out.append(f"{prefix}{f.name}")
    return out


def unknown_key(key: str, allowed: list[str]) -> ConfigError:
    """ConfigError for a key not in the schema, suggesting the nearest valid key (difflib):
    the closest of the keys at the same level (`allowed`) or of all leaf keys by last part."""
    parent, _, name = key.rpartition(".")
    ratio = lambda a, b: difflib.SequenceMatcher(None, a, b).ratio()  # noqa: E731
    options = [(ratio(name, a), f"{parent}.{a}" if parent else a) for a in allowed]
    options += [(ratio(name, p.rpartition(".")[2]), p) for p in key_paths()]
    options += [(ratio(key, p), p) for p in key_paths()]
    best, near = max(options, default=(0.0, ""))
    hint = f"did you mean {near!r}? " if best >= 0.6 else ""
    listed = f"allowed: {', '.join(sorted(allowed))}" if allowed else ""
    return ConfigError(key, f"unknown key; {hint}{listed}".strip())


def _typed(key: str, value: Any, ftype: Any) -> Any:
    """`value` as the field type `ftype` (int, float, str, bool, tuple[int, ...], X | None);
    ConfigError naming the key otherwise. Integral floats (3e6) become ints."""
    if isinstance(ftype, types.UnionType):
        options = typing.get_args(ftype)
        if value is None and type(None) in options:
            return None
        ftype = next(t for t in options if t is not type(None))
    origin = typing.get_origin(ftype)
    if origin is tuple:
        if not isinstance(value, list | tuple):
            raise ConfigError(key, f"expected a list, got {value!r}")
        item = typing.get_args(ftype)[0]
        return tuple(_typed(f"{key}[{i}]", v, item) for i, v in enumerate(value))
    if ftype is bool:
        if not isinstance(value, bool):
            raise ConfigError(key, f"expected true or false, got {value!r}")
        return value
    if ftype is int:
        if isinstance(value, float) and value.is_integer():
            return int(value)
        if not isinstance(value, int) or isinstance(value, bool):
            raise ConfigError(key, f"expected an integer, got {value!r}")
        return value
    if ftype is float:
        if not isinstance(value, int | float) or isinstance(value, bool):
            raise ConfigError(key, f"expected a number, got {value!r}")
        return float(value)
    if ftype is str and not isinstance(value, str):
        raise ConfigError(key, f"expected a string, got {value!r}")
    return value


def _build(cls, values: dict, prefix: str):
    fields = {f.name: f for f in dataclasses.fields(cls)}
    kwargs = {}
    for name, value in values.items():
        if name not in fields:
            raise unknown_key(f"{prefix}{name}", list(fields))
        ftype = fields[name].type
        if dataclasses.is_dataclass(ftype):
            if value is not None and not isinstance(value, dict):
                raise ConfigError(f"{prefix}{name}", f"expected a group of keys, got {value!r}")
            value = _build(ftype, value or {}, f"{prefix}{name}.")
        else:
            value = _typed(f"{prefix}{name}", value, ftype)
        kwargs[name] = value
    return cls(**kwargs)


def from_dict(values: dict) -> TrainConfig:
    """Build and validate a TrainConfig from a plain nested dict (e.g. a resolved Hydra config).

    Keys whose value is a dict become the nested dataclasses; `preset` is ignored (its values
    were merged into the others by Hydra), and so is `method_table`, the per-environment
    tables (Table 1) a method's YAML selects its `env.beta` and `method.h` from.
    """
    values = {k: v for k, v in values.items() if k not in ("preset", "method_table")}
    return validate(_build(TrainConfig, values, ""))


def to_dict(cfg: TrainConfig) -> dict:
    return dataclasses.asdict(cfg)
