"""Plots of runs and sweeps: `python -m amf_jax.plot RUN_DIR_OR_SWEEP... [--out DIR]`.

Writes PNGs (matplotlib, Agg), each where the runs log what it needs: `learning_curves.png`
(the undelayed return against env steps, mean ± σ over seeds, one panel per env; Fig. 2),
`alpha.png` (learned α; Fig. 3a), `return_vs_k.png` (final return against K; Fig. 3c–d),
`bonus.png` (the parts of AMF's r^j, per model j) and `behaviour.png` (return, forward
velocity and time-limit fraction, per seed). docs/runs.md ("Plots") says what each shows.

A sweep's folder stands for its variants. Runs are grouped by their `config.yaml` with the
keys that don't change the experiment left out (`IGNORED`: seed, run_dir, host-loop keys),
never by folder names; a run with `num_seeds > 1` brings all its seeds, and runs that repeat a
seed of one config are drawn apart. A group's label is its method and the keys whose values
differ between the groups of that method shown; seeds are compared at the steps all reached.
"""

import argparse
import contextlib
import gzip
import json
import sys
import textwrap
import warnings
from pathlib import Path

import numpy as np
import yaml

from amf_jax import compose, variants
from amf_jax import config as config_lib

# The host-loop keys (how a run is kept and shown) never tell experiments apart.
IGNORED = ("seed", "num_seeds", *config_lib.HOST_KEYS, "log_every", "num_devices")
FINAL_ROWS = 5

METRICS = "metrics.jsonl"
# The committed runs (benchmarks/results) keep their metrics gzipped, to keep the tree small.
METRICS_GZ = METRICS + ".gz"


def metrics_path(run_dir: str | Path) -> Path | None:
    """A run's metrics: metrics.jsonl as the trainer writes it, else metrics.jsonl.gz as
    `benchmarks/experiments.py --import` stores it; None when there is neither."""
    for name in (METRICS, METRICS_GZ):
        if (path := Path(run_dir) / name).is_file():
            return path
    return None


def read_metrics(run_dir: str | Path) -> str:
    """The text of a run's metrics.jsonl (gunzipped where it is stored compressed)."""
    path = metrics_path(run_dir)
    if path is None:
        raise FileNotFoundError(f"no {METRICS} or {METRICS_GZ} in {run_dir}")
    data = path.read_bytes()
    return (gzip.decompress(data) if path.name == METRICS_GZ else data).decode()


def load_run(run_dir: str | Path) -> tuple[dict, dict[int, list[dict]]]:
    """(flat config, {seed: rows}) of a run directory (config.yaml and its metrics)."""
    run_dir = Path(run_dir)
    tree = compose.flatten(yaml.safe_load((run_dir / "config.yaml").read_text()))
    config = {".".join(k): tuple(v) if isinstance(v, list) else v for k, v in tree.items()}
    seeds: dict[int, list[dict]] = {}
    for line in read_metrics(run_dir).splitlines():
        if line.strip():
            row = json.loads(line)
            seeds.setdefault(int(row.get("seed", config.get("seed", 0))), []).append(row)
    return config, seeds


def expand(paths) -> list[Path]:
    """`paths` with each sweep's folder replaced by its variants that have metrics."""
    return [
        d
        for path in map(Path, paths)
        for d in (variants.variant_dirs(path) if variants.read(path) else [path])
        if d == path or metrics_path(d) is not None
    ]


def _apart(group: dict) -> list[dict]:
    """The group, or one group per run directory where two runs hold one seed (the same
    experiment run twice, e.g. on two platforms): a group's seeds are distinct."""
    runs = list(dict.fromkeys(run for run, _ in group["seeds"]))
    if len({seed for _, seed in group["seeds"]}) == len(group["seeds"]):
        return [group]
    print(
        f"amf_jax.plot: {', '.join(runs)} repeat a seed of one config: drawn apart", file=sys.stderr
    )
    names = [Path(r).name for r in runs]
    names = names if len(set(names)) == len(names) else runs  # labels must differ
    parts = [{k: v for k, v in group["seeds"].items() if k[0] == run} for run in runs]
    return [{**group, "run": n, "seeds": p} for n, p in zip(names, parts, strict=True)]


def group_runs(run_dirs) -> list[dict]:
    """Groups of runs with equal configs (IGNORED keys aside), in the order first seen; runs
    that repeat a seed of one config are groups of their own (`run`: the folder's name).

    Each: {"config": flat config, "seeds": {(run_dir, seed): rows}, "label": str}.
    """
    groups: dict[tuple, dict] = {}
    for run_dir in dict.fromkeys(map(str, run_dirs)):  # a folder given twice counts once
        config, seeds = load_run(run_dir)
        key = tuple(sorted((k, repr(v)) for k, v in config.items() if k not in IGNORED))
        group = groups.setdefault(key, {"config": config, "seeds": {}})
        for seed, rows in seeds.items():
            group["seeds"][(run_dir, seed)] = rows
    out = [part for group in groups.values() for part in _apart(group)]
    kind = lambda g: tuple(g["config"].get(k, "?") for k in ("method.name", "env.name"))  # noqa: E731
    for g in out:  # the keys that tell apart the groups of one method and env (panels are per
        # env; a ppo run's unused method.fusion or a baseline's own beta would clutter the legend)
        peers = [h for h in out if kind(h) == kind(g)]
        keys = sorted({k for h in peers for k in h["config"] if k not in IGNORED})
        extra = [
            f"{k}={_short(g['config'].get(k))}"
            for k in keys
            if k not in ("method.name", "env.name")
            and len({repr(h["config"].get(k)) for h in peers}) > 1
        ]
        extra = ", ".join([*extra, g["run"]] if "run" in g else extra)
        g["label"] = kind(g)[0] + (f" ({extra})" if extra else "")
    return out


def _short(value) -> str:
    return ",".join(map(str, value)) if isinstance(value, tuple) else str(value)


def _value(row: dict, key: str, index: int | None) -> float:
    value = row.get(key)
    if index is not None or isinstance(value, list):
        ok = isinstance(value, list) and index is not None and index < len(value)
        value = value[index] if ok else None
    return np.nan if value is None else float(value)


def seed_series(group: dict, key: str, index: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(env_steps [T], values [seeds, T]) of metric `key` (element `index` of a list metric),
    at the env steps every seed reached; None (non-finite) values are NaN."""
    series = [
        {r["env_steps"]: _value(r, key, index) for r in rows if key in r}
        for rows in group["seeds"].values()
    ]
    steps = sorted(set.intersection(*(set(s) for s in series))) if series else []
    y = np.array([[s[t] for t in steps] for s in series], dtype=float).reshape(len(series), -1)
    return np.asarray(steps, dtype=float), y


def curve(
    group: dict, key: str, index: int | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
    """(env_steps [T], mean [T], std [T], seeds) of metric `key` (element `index` of a list
    metric) over the group's seeds, at the env steps every seed reached; None (non-finite)
    values are left out of the mean and of the sample σ (`sample_std`)."""
    steps, y = seed_series(group, key, index)
    with np.errstate(invalid="ignore"), _quiet():
        mean, std = np.nanmean(y, axis=0), sample_std(y, axis=0)
    return steps, mean, std, y.shape[0]


def sample_std(y: np.ndarray, axis: int | None = None) -> np.ndarray:
    """The sample σ (ddof = 1) along `axis`, NaNs left out; 0 for a single finite value."""
    y = np.asarray(y, dtype=float)
    n = np.sum(np.isfinite(y), axis=axis)
    with np.errstate(invalid="ignore"), _quiet():
        return np.sqrt(np.nanvar(y, axis=axis) * n / np.maximum(n - 1, 1))


def final_return(group: dict, rows: int = FINAL_ROWS) -> np.ndarray:
    """Each seed's mean episode return over its last `rows` rows. -> [seeds]."""
    out = []
    for seed_rows in group["seeds"].values():
        tail = [
            r["episode_return"] for r in seed_rows[-rows:] if r.get("episode_return") is not None
        ]
        out.append(np.mean(tail) if tail else np.nan)
    return np.asarray(out, dtype=float)


@contextlib.contextmanager
def _quiet():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        yield


def _by_env(groups: list[dict]) -> dict[str, list[dict]]:
    out: dict[str, list[dict]] = {}
    for g in groups:
        out.setdefault(str(g["config"].get("env.name", "?")), []).append(g)
    return out


def _panels(plt, n: int):
    cols = min(n, 3)
    rows = -(-n // cols)
    # Constrained layout makes room for each panel's legend below it (`_band_plot`), which a
    # second row would otherwise cover.
    fig, axes = plt.subplots(
        rows, cols, figsize=(5.2 * cols, 3.8 * rows), squeeze=False, layout="constrained"
    )
    for ax in axes.flat[n:]:
        ax.set_visible(False)
    return fig, list(axes.flat[:n])


def label_colours(envs: dict[str, list[dict]]) -> dict[str, str]:
    """One matplotlib cycle colour per group label over all panels, in first-seen order, so a
    method keeps its colour from env to env (a panel's own cycle would restart at C0)."""
    colours: dict[str, str] = {}
    for gs in envs.values():
        for g in gs:
            colours.setdefault(g["label"], f"C{len(colours) % 10}")
    return colours


def _band_plot(plt, groups: list[dict], key: str, ylabel: str, path: Path) -> Path | None:
    envs = {e: [g for g in gs if curve(g, key)[0].size] for e, gs in _by_env(groups).items()}
    envs = {e: gs for e, gs in envs.items() if gs}
    if not envs:
        return None
    fig, axes = _panels(plt, len(envs))
    colours = label_colours(envs)
    for ax, (env, gs) in zip(axes, envs.items(), strict=True):
        for g in gs:
            x, mean, std, n = curve(g, key)
            label = textwrap.fill(f"{g['label']} [{n} seed{'s' * (n > 1)}]", 64)
            colour = colours[g["label"]]
            ax.plot(x, mean, lw=1.6, label=label, color=colour)
            ax.fill_between(x, mean - std, mean + std, color=colour, alpha=0.2, lw=0)
        ax.set_title(env)
        ax.set_xlabel("env steps")
        ax.set_ylabel(ylabel)
        ax.ticklabel_format(axis="x", style="sci", scilimits=(0, 3))
        ax.grid(alpha=0.3)
        # Below the axes: labels that name several differing keys would cover the curves.
        ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(0.0, -0.18))
    fig.savefig(path, dpi=120, bbox_inches="tight")
    plt.close(fig)
    return path


BONUS_PANELS = (
    ("intrinsic/ensemble_term", "ensemble term log q_j − log γ_j"),
    ("intrinsic/progress", "progress log P_j − log P_j^(l−1)"),
    ("intrinsic/largest_fraction", "fraction of steps r^j is largest"),
    ("model/param_norm_sq", "‖φ_j‖²"),
)
BEHAVIOUR_PANELS = (
    ("episode_return", "return (last 100 episodes)"),
    ("rollout/forward_velocity", "forward velocity per step"),
    ("episode_time_limit", "episodes reaching the time limit"),
)


def _num_models(group: dict, key: str) -> int:
    for rows in group["seeds"].values():
        for r in rows:
            if isinstance(r.get(key), list):
                return len(r[key])
    return 0


def _grid_plot(plt, groups: list[dict], panels, path: Path, per_seed: bool) -> Path | None:
    """One row per group that logs the second panel's key (the first's for a single panel),
    one column per (key, title)."""
    needs = panels[min(1, len(panels) - 1)][0]
    groups = [g for g in groups if curve(g, needs)[0].size]
    if not groups:
        return None
    fig, axes = plt.subplots(
        len(groups), len(panels), figsize=(4.2 * len(panels), 2.9 * len(groups)), squeeze=False
    )
    for row, g in zip(axes, groups, strict=True):
        # The run folders name a row better than a label of every differing key.
        name = ", ".join(sorted({Path(run).name for run, _ in g["seeds"]}))
        for ax, (key, title) in zip(row, panels, strict=True):
            if per_seed:
                x, y = seed_series(g, key)
                for values in y:
                    ax.plot(x, values, lw=0.8, alpha=0.7)
            else:
                for j in range(_num_models(g, key)):
                    x, mean, std, _ = curve(g, key, j)
                    (line,) = ax.plot(x, mean, lw=1.4, label=f"j = {j + 1}")
                    ax.fill_between(x, mean - std, mean + std, color=line.get_color(), alpha=0.2)
                ax.legend(fontsize=7)
            ax.set_title(f"{name}: {title}", fontsize=8)
            ax.ticklabel_format(axis="x", style="sci", scilimits=(0, 3))
            ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def _learns_alpha(config: dict) -> bool:
    return config.get("method.name") != "ppo" and config.get("method.fusion") == "alpha"


def _k_of(config: dict) -> int | None:
    """K on Fig. 3c's axis: PPO 0, surprise its one model, AMF with learned α its K; None for
    every other run (a static fusion, another method), which is not a point of that axis."""
    name = config.get("method.name")
    if name == "ppo":
        return 0
    if name == "surprise" or (name == "amf" and _learns_alpha(config)):
        k = config.get("method.num_models")
        return None if k is None else int(k)
    return None


def k_axis(groups: list[dict]) -> dict[str, dict[int, np.ndarray]]:
    """{env: {K: final return per seed}} for the environments with runs at two or more K.

    One group per K: where two groups land on one K (e.g. AMF at two values of β), the
    environment is left out with a warning instead of pooling different experiments."""
    panels = {}
    for env, gs in _by_env(groups).items():
        ks: dict[int, list[dict]] = {}
        for g in gs:
            k = _k_of(g["config"])
            if k is not None:
                ks.setdefault(k, []).append(g)
        if len(ks) < 2:
            continue
        shared = {k: v for k, v in ks.items() if len(v) > 1}
        if shared:
            k, v = min(shared.items())
            labels = ", ".join(g["label"] for g in v)
            print(f"amf_jax.plot: no K plot for {env}: K = {k} has {labels}", file=sys.stderr)
        else:
            panels[env] = {k: final_return(v[0]) for k, v in sorted(ks.items())}
    return panels


def _k_plot(plt, groups: list[dict], path: Path) -> Path | None:
    panels = k_axis(groups)
    if not panels:
        return None
    fig, axes = _panels(plt, len(panels))
    for ax, (env, ks) in zip(axes, panels.items(), strict=True):
        k = np.array(list(ks))
        with _quiet():
            mean = np.array([np.nanmean(v) for v in ks.values()])
            std = np.array([sample_std(v) for v in ks.values()])
        ax.errorbar(k, mean, yerr=std, fmt="o-", capsize=4)
        ax.set_xticks(k)
        ax.set_title(env)
        ax.set_xlabel("K (number of models; 0 = PPO)")
        ax.set_ylabel(f"final return (last {FINAL_ROWS} rows)")
        ax.grid(alpha=0.3)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def plot(run_dirs, out_dir: str | Path) -> list[Path]:
    """Draw every plot that the runs support into `out_dir`; returns the PNG paths."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    groups = group_runs(expand(run_dirs))
    learns_alpha = [g for g in groups if _learns_alpha(g["config"])]
    curves_png = out_dir / "learning_curves.png"
    paths = [
        _band_plot(plt, groups, "episode_return", "return (last 100 episodes)", curves_png),
        _band_plot(plt, learns_alpha, "amf/alpha", "α", out_dir / "alpha.png"),
        _k_plot(plt, groups, out_dir / "return_vs_k.png"),
        _grid_plot(plt, groups, BONUS_PANELS, out_dir / "bonus.png", per_seed=False),
        _grid_plot(plt, groups, BEHAVIOUR_PANELS, out_dir / "behaviour.png", per_seed=True),
    ]
    return [p for p in paths if p is not None]


def main(argv: list[str] | None = None) -> int:
    first_line = __doc__.partition("\n")[0]
    parser = argparse.ArgumentParser(prog="python -m amf_jax.plot", description=first_line)
    parser.add_argument("runs", nargs="+", help="run directories or sweep folders")
    parser.add_argument("--out", help="folder for the PNGs (default: the first one given)")
    args = parser.parse_args(argv)
    missing = [str(r) for r in expand(args.runs) if metrics_path(r) is None]
    missing += [r for r in args.runs if not expand([r])]  # a sweep with no variant run yet
    if missing:
        print(f"amf_jax.plot: no metrics.jsonl(.gz) in {', '.join(missing)}", file=sys.stderr)
        return 2
    for path in plot(args.runs, args.out or args.runs[0]):
        print(path)
    return 0


if __name__ == "__main__":
    sys.exit(main())
