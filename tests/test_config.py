"""Configs: Table 1 / App. D values as printed, and one-line errors for bad values."""

import dataclasses
import subprocess
import sys

import pytest

from amf_jax import config as config_lib
from amf_jax import train

# Paper Table 1, Single Surprise row (shared by the proposed method), and App. D's α rates.
TABLE1_BETA = {
    "ant": 0.00001,
    "hopper": 0.02,
    "halfcheetah": 0.0003,
    "humanoid": 0.1,
    "inverted_pendulum": 0.0001,
    "walker2d": 0.02,
}
ALPHA_LR = {
    "hopper": 0.01,
    "halfcheetah": 0.01,
    "humanoid": 0.01,
    "inverted_pendulum": 0.01,
    "ant": 0.001,
    "walker2d": 0.001,
}
BUDGET = {"hopper": 3e6, "walker2d": 3e6, "inverted_pendulum": 3e6}


@pytest.mark.parametrize("env", sorted(TABLE1_BETA))
def test_env_configs_carry_the_papers_values(env):
    cfg = train.load_config([f"env={env}"])
    assert cfg.env.name == env and cfg.env.delay == 40
    assert cfg.env.beta == TABLE1_BETA[env]
    assert cfg.env.alpha_lr == ALPHA_LR[env]
    assert cfg.total_steps == BUDGET.get(env, 1e6)


def test_paper_defaults_are_app_d():
    cfg = train.load_config([])
    p, m = cfg.ppo, cfg.method
    assert (p.gamma, p.gae_lambda, p.clip, p.value_coef, p.ent_coef) == (0.99, 0.95, 0.2, 0.5, 0.0)
    assert (p.policy_lr, p.ext_value_lr, p.epochs, p.minibatch_size) == (3e-4, 1e-4, 10, 64)
    assert cfg.batch_size == 2048 and cfg.replay_capacity == 1_100_000
    assert cfg.warmup_batches == 40 and m.alpha_init == 0.0 and m.num_models == 2
    mm = m.model
    assert (mm.kappa, mm.c_reg, mm.batch_size, mm.minibatch_size, mm.epochs) == (
        1e-3,
        0.01,
        2048,
        64,
        4,
    )
    assert mm.optimizer == "trust_region" and p.hidden == (64, 64) and mm.hidden == (64, 64)


@pytest.mark.parametrize(
    "overrides, key, allowed",
    [
        (["env=pong"], "env", "hopper"),
        (["method=foo"], "method", "amf"),
        (["preset=huge"], "preset", "smoke"),
        (["method.num_models=0"], "method.num_models", ">= 1"),
        (["total_steps=0"], "total_steps", "> 0"),
        (["total_steps=-5"], "total_steps", "> 0"),
        (["env.beta=0"], "env.beta", "> 0"),
        (["env.beta=-0.1"], "env.beta", "> 0"),
        (["ppo.minibatch_size=100"], "ppo.minibatch_size", "does not divide"),
        (["method.model.minibatch_size=100"], "method.model.minibatch_size", "does not divide"),
        (["method.fusion=median"], "method.fusion", "min"),
        (["+foo=1"], "foo", "unknown key"),
        (["foo=1"], "foo", "unknown key"),
        (["num_env=8"], "num_env", "did you mean 'num_envs'?"),
        (["ppo.clp=0.1"], "ppo.clp", "did you mean 'ppo.clip'?"),
        (["method.model.kapa=1"], "method.model.kapa", "did you mean 'method.model.kappa'?"),
        (["+num_model=3"], "num_model", "did you mean 'method.num_models'?"),
        (["metod.num_models=3"], "metod.num_models", "did you mean 'method.num_models'?"),
        (["total_steps=abc"], "total_steps", "expected an integer, got 'abc'"),
        (["num_envs=2.5"], "num_envs", "expected an integer, got 2.5"),
        (["ppo.clip=wide"], "ppo.clip", "expected a number"),
        (["ppo.hidden=[64,x]"], "ppo.hidden[1]", "expected an integer"),
        (["env.name=[1]"], "env.name", "expected a string"),
        (["checkpoint_every=0"], "checkpoint_every", "> 0"),
        (["keep_checkpoints=-1"], "keep_checkpoints", ">= 0 (0: none written)"),
        (["progress=fancy"], "progress", "allowed: auto, bar, lines, off"),
    ],
)
def test_bad_values_name_the_key_and_what_is_allowed(overrides, key, allowed):
    with pytest.raises(config_lib.ConfigError) as err:
        train.load_config(overrides)
    assert err.value.key == key
    assert allowed in str(err.value)
    assert "\n" not in str(err.value)


def test_integral_floats_are_ints_and_ints_are_floats():
    cfg = train.load_config(["total_steps=3e6", "ppo.clip=1"])
    assert cfg.total_steps == 3_000_000 and isinstance(cfg.total_steps, int)
    assert cfg.ppo.clip == 1.0 and isinstance(cfg.ppo.clip, float)


def test_cli_bad_config_is_one_line_exit_2_no_traceback():
    proc = subprocess.run(
        [sys.executable, "-m", "amf_jax.train", "env=pong", "method.num_models=0"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert lines[-1].startswith("amf_jax.train: bad config: env: unknown value 'pong'")
    assert "Traceback" not in proc.stderr
    for name in ("hopper", "walker2d", "ant", "halfcheetah", "humanoid", "inverted_pendulum"):
        assert name in lines[-1]


def _with(cfg, key: str, value):
    """`cfg` with the dotted `key` replaced by `value` (nested dataclasses.replace)."""
    head, _, rest = key.partition(".")
    new = _with(getattr(cfg, head), rest, value) if rest else value
    return dataclasses.replace(cfg, **{head: new})


@pytest.mark.parametrize(
    "key, value, message",
    [
        ("method.model.minibatch_size", 100, "100 does not divide method.model.batch_size = 2048"),
        ("method.model.kappa", 0.0, "must be > 0, got 0.0"),
        ("method.model.epochs", 0, "must be > 0, got 0"),
        ("method.model.optimizer", "sgd", "unknown value 'sgd'; allowed: trust_region, adam"),
        ("method.model.schedule", "epoch", "unknown value 'epoch'; allowed: phase, step"),
        ("method.model.init", "xavier", "unknown value 'xavier'; allowed: orthogonal, glorot"),
        ("method.model.cg_iters", 0, "must be >= 1, got 0"),
        ("method.model.backtrack_iters", 0, "must be >= 1, got 0"),
        ("method.model.fisher_every", 0, "must be >= 1, got 0"),
        (
            "method.model.line_search",
            "fast",
            "unknown value 'fast'; allowed: auto, parallel, sequential",
        ),
        (
            "method.meta_normalizer",
            "freeze",
            "unknown value 'freeze'; allowed: differentiate, hold",
        ),
        ("method.meta_inner", "rmsprop", "unknown value 'rmsprop'; allowed: adam, sgd"),
        ("checkpoint_minutes", -1.0, "must be >= 0, got -1.0"),
        ("checkpoint_minutes", float("nan"), "must be >= 0, got nan"),
        ("env.solver_iterations", 0, "must be > 0, got 0"),
        ("env.ls_iterations", 0, "must be > 0, got 0"),
    ],
)
def test_validate_is_where_each_value_is_checked(key, value, message):
    """The checks the library functions leave to config.validate, in its one-line form."""
    with pytest.raises(config_lib.ConfigError) as err:
        config_lib.validate(_with(config_lib.TrainConfig(), key, value))
    assert err.value.key == key and str(err.value) == f"{key}: {message}"


def test_trust_region_options_are_checked_only_for_the_trust_region():
    cfg = _with(config_lib.TrainConfig(), "method.model.optimizer", "adam")
    for key, value in (("cg_iters", 0), ("backtrack_iters", 0), ("line_search", "fast")):
        cfg = _with(cfg, f"method.model.{key}", value)
    assert config_lib.validate(cfg) is cfg
    assert config_lib.validate(config_lib.TrainConfig()) == config_lib.TrainConfig()
