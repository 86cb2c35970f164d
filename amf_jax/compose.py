"""Hydra composition of the YAML configs into a `TrainConfig`, and the merging of a resume.

`load_config(overrides)` composes `config.yaml` with the groups env, method and preset and
`key=value` overrides; with `resume=RUN_DIR` the overrides apply on top of that run's own
`config.yaml` instead, and `check_resume` refuses a config that differs from the run's in more
than the host-loop keys. Every problem is a ConfigError naming the key.

The configs ship inside the package (`amf_jax/configs` of an installed wheel, mapped from the
repository's `configs/` by pyproject.toml); a source checkout reads its own `configs/`, and
`$AMF_JAX_CONFIG_DIR` (or the CLI's `--config-dir DIR`) points at a copy of them with edits.
"""

import dataclasses
import os
from pathlib import Path

import yaml

from amf_jax import config as config_lib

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

# Overrides that are not keys of the schema: Hydra's own, additions (checked by config._build),
# deletions, and the per-environment tables of the method YAMLs.
_NOT_SCHEMA = ("+", "~", "hydra.", "method_table")


def group_choices(group: str, config_dir: Path | None = None) -> list[str]:
    """The choices of a config group: the names of its YAML files."""
    return sorted(p.stem for p in (Path(config_dir or CONFIG_DIR) / group).glob("*.yaml"))


def check_config_dir(config_dir: Path) -> None:
    """ConfigError unless `config_dir` holds a config.yaml."""
    if not (config_dir / "config.yaml").is_file():
        raise config_lib.ConfigError(
            "config_dir", f"{config_dir} has no config.yaml (set --config-dir or {CONFIG_ENV})"
        )


def _first_line(err: BaseException) -> str:
    return str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__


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


# Path keys whose values may hold `=` and `,` (a sweep's variant directories are named
# `key=value+key=value`), which Hydra's grammar reads only inside quotes.
PATH_KEYS = ("run_dir", "resume")


def quote_paths(overrides: list[str]) -> list[str]:
    """`overrides` with a PATH_KEYS value that holds `=` or `,` single-quoted for Hydra."""
    out = []
    for item in overrides:
        key, _, value = item.partition("=")
        special = any(c in value for c in "=,") and not any(c in value for c in "'\"\\")
        out.append(f"{key}='{value}'" if key.lstrip("+") in PATH_KEYS and special else item)
    return out


def _compose(overrides: list[str], config_dir: Path) -> dict:
    """Hydra's composition of config.yaml with `overrides`, resolved, as a plain dict."""
    from hydra import compose, initialize_config_dir
    from hydra.errors import HydraException
    from omegaconf import OmegaConf
    from omegaconf.errors import OmegaConfBaseException

    try:
        with initialize_config_dir(config_dir=str(config_dir), version_base=None):
            composed = compose("config", overrides=quote_paths(overrides))
        return OmegaConf.to_container(composed, resolve=True)
    except (HydraException, OmegaConfBaseException) as err:
        raise config_lib.ConfigError("overrides", _first_line(err)) from None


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
    check_config_dir(config_dir)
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
        return OverridesParser.create().parse_overrides(quote_paths(overrides))
    except HydraException as err:
        raise config_lib.ConfigError("overrides", _first_line(err)) from None


def flatten(tree: dict, prefix: tuple = ()) -> dict[tuple, object]:
    """The leaves of a nested dict by their key paths: {("ppo", "clip"): 0.2, ...}."""
    out = {}
    for key, value in tree.items():
        if isinstance(value, dict):
            out.update(flatten(value, (*prefix, key)))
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
    values = saved_config(run_dir)
    parsed = _parse_overrides(overrides)
    choices = [f"{o.key_or_group}={o.value()}" for o in parsed if o.key_or_group in GROUPS]
    if choices:
        run_method = (values.get("method") or {}).get("name", "amf")
        base = [f"env={values['env'].get('name', 'hopper')}", f"method={run_method}"]
        before, after = (
            flatten(_compose(base, config_dir)),
            flatten(_compose(base + choices, config_dir)),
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


def saved_config(run_dir: Path) -> dict:
    """A run directory's `config.yaml` as a dict; ConfigError when it is missing or unreadable."""
    path = run_dir / "config.yaml"
    if not path.is_file():
        raise config_lib.ConfigError("resume", f"{run_dir} has no config.yaml: not a run directory")
    try:
        values = yaml.safe_load(path.read_text())
    except (OSError, UnicodeDecodeError, yaml.YAMLError) as err:
        raise config_lib.ConfigError("resume", f"cannot read {path}: {_first_line(err)}") from None
    if not isinstance(values, dict) or not isinstance(values.get("env"), dict):
        raise config_lib.ConfigError("resume", f"{path} is not a run's config (no env group)")
    return values


def config_diff(saved: dict, now: dict, prefix: str = "") -> list[str]:
    """`key (run: a, now: b)` for every leaf that differs, host-loop keys left out."""
    out = []
    for key in sorted(set(saved) | set(now)):
        name = f"{prefix}{key}"
        if name in config_lib.HOST_KEYS:
            continue
        a, b = saved.get(key, "<missing>"), now.get(key, "<missing>")
        if isinstance(a, dict) and isinstance(b, dict):
            out += config_diff(a, b, f"{name}.")
        elif (list(a) if isinstance(a, list | tuple) else a) != (
            list(b) if isinstance(b, list | tuple) else b
        ):
            out.append(f"{name} (run: {a}, now: {b})")
    return out


def check_resume(cfg: config_lib.TrainConfig) -> config_lib.TrainConfig:
    """`config.validate` the config; for `resume=RUN_DIR`, refuse (ConfigError naming the keys)
    unless it equals the run's `config.yaml` up to the host-loop keys. The run directory
    becomes RUN_DIR."""
    config_lib.validate(cfg)
    if not cfg.resume:
        return cfg
    run_dir = Path(cfg.resume)
    diff = config_diff(saved_config(run_dir), config_lib.to_dict(cfg))
    if diff:
        raise config_lib.ConfigError(
            "resume", f"{run_dir} was trained with a different config: {'; '.join(diff)}"
        )
    return dataclasses.replace(cfg, run_dir=str(run_dir))
