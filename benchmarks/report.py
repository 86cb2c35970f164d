"""Regenerate the plots and tables of benchmarks/results/REPORT.md from the committed runs.

    python benchmarks/report.py            # plots under benchmarks/results/report/, tables in place

The runs are `benchmarks/results/runs/<experiment>/` (config.yaml, metrics.jsonl.gz, wall.json),
brought back from the device by `benchmarks/experiments.py`. For each section below, the plots
are drawn by `amf_jax.plot` from the section's runs, and the table between the markers
`<!-- table:SECTION -->` and `<!-- /table -->` of REPORT.md is rewritten: per group of runs
(its method, and an AMF variant's fusion and K): the seeds, the env steps reached, the final
return (each seed's last logged mean of its last 100 episodes) as mean ± σ over seeds, the same
at the env steps every run of the section reached, with Welch's t-test p-value there against
the section's reference run (its AMF run, but for the diagnostics); at the end, the episode
length, the undelayed extrinsic reward per env step, the normalised intrinsic reward (means
over seeds) and the learned α (mean ± σ); and the run's wall time and device.
Text outside the markers is left alone.

β grids (issue 19): the section `beta_<env>` between `<!-- table:beta_<env> -->` and
`<!-- /table -->` gets, for each β sweep of that env (`experiments.SWEEPS`,
`runs/<sweep>/<variant>/`), one row per variant (its β, seeds, final return mean ± σ), the selected
variant in bold, headed by the selection protocol (`SELECTION_PROTOCOL`); the chosen β's runs
on seeds 0-9 (`experiments.CHOSEN`) follow in a table of their own, as the other sections'.

β sensitivity (issue 22 point 5): `<!-- table:sens_<env> -->` gets, for each sweep
`sens_<env>_<method>` (`experiments.SENSITIVITY`: Table 1's β × {10, 1, 0.1} on seeds 0-14 in
one program, or one program per β, `experiments.SENSITIVITY_PARTS`), one row per β run: its
score on the selection seeds 10-14, the chosen β in bold, and its final return and behaviour on
the reported seeds 0-9 only; then Welch's tests on seeds 0-9: each method's chosen β against
Table 1's, and AMF against Surprise at Table 1's β and at each one's chosen β.
`<!-- table:sens_progress -->` gets one line: how many of the sweeps' runs (sweep × β) have
finished, and the β each sweep not yet whole still has to run.

Platform checks (`PLATFORM_CHECKS`): `<!-- table:platform_<name> -->` gets one paragraph
comparing two runs of one program and seeds made on two platforms row by row
(`platform_rows`).

Beyond the paper (issue 52): `<!-- table:beyond_<env>_<budget> -->` gets the arms of the
centring and ensemble-weight runs and their claims rows, from `report_beyond.py`.
"""

import argparse
import json
import re
import sys
from pathlib import Path

import experiments  # benchmarks/ is the script's directory
import numpy as np
from scipy import stats

from amf_jax import plot as plot_lib

RESULTS = Path(__file__).resolve().parent / "results"

# Issue 22's protocol: (env, experiment suffix, label) of the six Fig. 2 envs at their budgets
# (experiments.py names Hopper, Walker2d and InvertedPendulum `_3m`, HalfCheetah and Humanoid
# `_1m`; Ant's runs have no suffix).
PROTOCOL_ENVS = (
    ("hopper", "_3m", "Hopper at 3M"),
    ("walker2d", "_3m", "Walker2d at 3M"),
    ("ant", "", "Ant at 1M"),
    ("halfcheetah", "_1m", "HalfCheetah at 1M"),
    ("humanoid", "_1m", "Humanoid at 1M"),
    ("inverted_pendulum", "_3m", "InvertedPendulum at 3M"),
)

# section -> (experiments, the reference group's experiment for the t-tests)
SECTIONS = {
    "ppo_core": (["hopper_nodelay_ppo"], None),
    "fig2_hopper": (
        [f"hopper_{m}" for m in ("amf", "ppo", "surprise", "curiosity", "hashing", "disagreement")],
        "hopper_amf",
    ),
    "fig2_walker2d": (
        [
            f"walker2d_{m}"
            for m in ("amf", "ppo", "surprise", "curiosity", "hashing", "disagreement")
        ],
        "walker2d_amf",
    ),
    "diag_hopper_beta": (
        ["hopper_amf_beta0.002", "hopper_amf", "hopper_ppo"],
        "hopper_amf_beta0.002",
    ),
    "diag_platform": (["hopper_amf_cpu", "hopper_amf"], "hopper_amf_cpu"),
    "fig3a_halfcheetah": (["halfcheetah_amf"], None),
    # Issue 18, "What drives AMF's bonus": the faithful defaults, eq. 16 held inside J, the
    # first version's defaults, surprise and PPO, all on one GPU.
    **{
        f"bonus_{env}": (
            [
                f"{env}_amf_faithful",
                f"{env}_amf_faithful_hold",
                f"{env}_amf_first_version",
                f"{env}_surprise_faithful",
                f"{env}_ppo_gpu",
            ],
            f"{env}_amf_faithful",
        )
        for env in ("hopper", "walker2d")
    },
    # Issue 22, the paper's protocol with the faithful defaults: every PROTOCOL_ENVS env at
    # its budget, all eight Fig. 2 methods (whichever have been run).
    **{
        f"protocol_{env}": (
            [f"{env}_{m}{suffix}" for m in experiments.FIG2_METHODS],
            f"{env}_amf{suffix}",
        )
        for env, suffix, _ in PROTOCOL_ENVS
    },
    # Humanoid's AMF made before the inner Adam step's mend (α frozen at 0 by NaN
    # meta-gradients) beside Surprise on the same H100.
    "diag_humanoid_alpha": (
        ["humanoid_amf_1m_nan_meta", "humanoid_surprise_1m"],
        "humanoid_amf_1m_nan_meta",
    ),
    # The same program and seeds on two card models: Disagreement on an H100 (stopped
    # part-way) and on an H200 (whole), compared at the steps both reached.
    "diag_humanoid_platform": (
        ["humanoid_disagreement_1m_h100_part", "humanoid_disagreement_1m_h200"],
        "humanoid_disagreement_1m_h100_part",
    ),
    # Fig. 3d at the paper's protocol (HalfCheetah 1M): return against K = 0 (PPO), 1
    # (Surprise), 2 (AMF), 3.
    "fig3d_halfcheetah": (
        [
            "halfcheetah_amf_1m",
            "halfcheetah_ppo_1m",
            "halfcheetah_surprise_1m",
            "halfcheetah_amf_k3_1m",
        ],
        "halfcheetah_amf_1m",
    ),
    "fig3bd_walker2d": (
        [
            "walker2d_amf",
            "walker2d_amf_min",
            "walker2d_amf_mean",
            "walker2d_amf_max",
            "walker2d_surprise",
            "walker2d_amf_k3",
            "walker2d_ppo",
        ],
        "walker2d_amf",
    ),
}


# marker -> (run, run) of one program and seeds on two platforms, compared row by row.
PLATFORM_CHECKS = {
    "platform_humanoid": ("humanoid_disagreement_1m_h100_part", "humanoid_disagreement_1m_h200"),
}
# Logged values that time the run rather than compute it.
TIMING_KEYS = ("sps", "compile_s", "wall_s")


def platform_rows(a: Path, b: Path) -> str:
    """One paragraph: of the rows (seed, iteration) both runs logged, how many agree in every
    logged value but the timings (TIMING_KEYS); the first iteration where any differs, with one
    seed's return there on each; and, at the last iteration both logged, the median and largest
    relative difference of a seed's return and the seeds' mean ± σ on each, with Welch's p."""
    rows = {}
    for run in (a, b):
        if plot_lib.metrics_path(run) is None:
            return f"`{run.name}` is not run."
        _, by_seed = plot_lib.load_run(run)
        rows[run] = {(s, r["iteration"]): r for s, rs in by_seed.items() for r in rs}
    common = sorted(rows[a].keys() & rows[b].keys(), key=lambda k: (k[1], k[0]))
    if not common:
        return f"`{a.name}` and `{b.name}` logged no row in common."

    def same(x: dict, y: dict) -> bool:
        keys = (x.keys() | y.keys()) - set(TIMING_KEYS)
        return all(x.get(k) == y.get(k) for k in keys)

    differ = [k for k in common if not same(rows[a][k], rows[b][k])]
    text = (
        f"Of the {len(common):,} rows (seed × logged iteration) that `{a.name}` and `{b.name}` "
        f"both logged, {len(common) - len(differ):,} agree in every logged value but the timings"
    )
    if not differ:
        return text + "."
    seed, it = differ[0]
    ra, rb = rows[a][(seed, it)]["episode_return"], rows[b][(seed, it)]["episode_return"]
    last = common[-1][1]
    at_last = [
        (rows[a][k]["episode_return"], rows[b][k]["episode_return"]) for k in common if k[1] == last
    ]
    x, y = np.asarray(at_last, dtype=float).T
    rel = np.abs(x - y) / np.abs(y)
    return text + (
        f"; the first to differ is iteration {it} (seed {seed}: return {ra:.1f} against "
        f"{rb:.1f}). At iteration {last}, the last both logged, a seed's return differs by "
        f"{100 * np.median(rel):.1f} % in the median ({100 * rel.max():.1f} % at most) and the "
        f"{len(x)} seeds' returns are {_mean_std(x)} against {_mean_std(y)} (Welch p = "
        f"{stats.ttest_ind(x, y, equal_var=False).pvalue:.2g})."
    )


# The README's figure: the paper's protocol (issue 22), every Fig. 2 method made so far, one
# panel per env, each from one platform (InvertedPendulum an H200, Humanoid an H100, the others
# the CPU).
SUMMARY = [
    f"{env}_{m}{suffix}" for env, suffix, _ in PROTOCOL_ENVS for m in experiments.FIG2_METHODS
]


def summary_figure(runs: Path, path: Path) -> Path | None:
    """The learning curves of the SUMMARY runs present, one panel per env, as `path`."""
    import shutil
    import tempfile

    present = [runs / n for n in SUMMARY if plot_lib.metrics_path(runs / n)]
    if not present:
        return None
    with tempfile.TemporaryDirectory() as tmp:
        drawn = {p.name: p for p in plot_lib.plot(present, tmp)}
        path.parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(drawn["learning_curves.png"], path)
    return path


BETA_ENVS = ("hopper", "walker2d")
TABLE1_BETA = 0.02  # configs/env/{hopper,walker2d}.yaml: Table 1, the middle SENSITIVITY_BETAS
# The behaviour cells' last column (`_behaviour_cells`), in every table that has them.
ENSEMBLE_COLUMN = "ensemble term / progress (largest, range over seeds)"
SELECTION_PROTOCOL = (
    "Selection protocol: each β of the grid ({grid}) ran on seeds 100–104 as one sweep per "
    "method (`python -m amf_jax.train -m env.beta=...`, every β a variant beside the seeds in "
    "one program); the β with the highest mean over those seeds of the final return (each "
    "seed's last mean of 100 episodes) is chosen (bold), and only the chosen β is run and "
    "reported on seeds 0–9 (the `*_chosen_beta` runs below), so no reported seed took part in "
    "the choice."
)


def sweep_table(sweeps: list[str], runs: Path) -> str:
    """One row per variant of each β sweep present under `runs`, the selected one in bold, with
    its forward velocity and time-limit fraction (a return of standing still told apart from
    one of hopping)."""
    header = ["sweep", "variant", "β", "seeds", "env steps", "final return"]
    header += ["forward velocity", "time-limit episodes", "status"]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for sweep in sweeps:
        path = runs / sweep / experiments.SWEEP_FILE
        if not path.exists():
            continue
        record = json.loads(path.read_text())
        try:
            chosen = experiments.select_variant(runs / sweep)["index"]
        except ValueError:  # not finished: nothing selected yet
            chosen = None
        for var in record["variants"]:
            run_dir = runs / sweep / var["dir"]
            if not plot_lib.metrics_path(run_dir):
                continue
            _, rows_by_seed = plot_lib.load_run(run_dir)
            mark = (lambda x: f"**{x}**") if var["index"] == chosen else str  # noqa: E731
            cells = [
                f"`{sweep}`",
                str(var["index"]),
                mark(f"{var['values']['env.beta']:g}"),
                ", ".join(str(s) for s in rows_by_seed),
                f"{reached(rows_by_seed):,}",
                mark(_mean_std(returns_at(rows_by_seed))),
                *_motion_cells(rows_by_seed),
                var["status"],
            ]
            lines.append("| " + " | ".join(cells) + " |")
    grid = ", ".join(f"{b:g}" for b in experiments.BETA_GRID)
    return SELECTION_PROTOCOL.format(grid=grid) + "\n\n" + "\n".join(lines)


SENSITIVITY_PROTOCOL = (
    "Selection protocol: three β, Table 1's β × {{10, 1, 0.1}} ({betas}), ran on seeds "
    "{first}–{last} in one program per method (`python -m amf_jax.train -m env.beta=...`); the β "
    "with the highest mean final return over seeds {select} is chosen (bold), and seeds {report} "
    "of every β are reported, so no reported seed took part in the choice."
)


def _seed_range(seeds) -> str:
    return f"{min(seeds)}–{max(seeds)}"


def _of_seeds(rows_by_seed: dict, seeds) -> dict:
    """The rows of the seeds in `seeds` only."""
    return {s: rows for s, rows in rows_by_seed.items() if s in seeds}


def sensitivity_table(env: str, runs: Path) -> str:
    """β sensitivity (issue 22 point 5): one row per variant of each `sens_<env>_<method>`
    sweep present under `runs`, scored on the selection seeds and reported on the others
    (`experiments.SENSITIVITY_SELECT`, `SENSITIVITY_REPORT`), the chosen β in bold; then Welch
    comparisons on the reported seeds, AMF − Surprise at Table 1's β and at each one's chosen
    β. A sweep not finished (or made of parts, not all of them in) has no chosen β."""
    select, report = experiments.SENSITIVITY_SELECT, experiments.SENSITIVITY_REPORT
    header = [
        "method",
        "β",
        f"selection score (seeds {_seed_range(select)})",
        f"final return (seeds {_seed_range(report)})",
        "env steps",
        "forward velocity",
        "time-limit episodes",
        "min q",
        ENSEMBLE_COLUMN,
        "status",
    ]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    reported = {}  # (method, "table1" | "chosen") -> (β, the reported seeds' rows)
    split = []  # sweeps run one β per program (experiments.SENSITIVITY_PARTS)
    for method in ("amf", "surprise"):
        sweep = runs / f"sens_{env}_{method}"
        if not (sweep / experiments.SWEEP_FILE).exists():
            continue
        record = json.loads((sweep / experiments.SWEEP_FILE).read_text())
        if record.get("parts"):
            names = ", ".join(f"`{part['name']}`" for part in record["parts"].values())
            split.append(f"`{sweep.name}` ({names})")
        try:
            chosen = experiments.select_variant(sweep, select)["index"]
        except ValueError:  # not finished: nothing chosen yet
            chosen = None
        for var in record["variants"]:
            if not plot_lib.metrics_path(sweep / var["dir"]):
                continue
            config, rows_by_seed = plot_lib.load_run(sweep / var["dir"])
            rows, beta = _of_seeds(rows_by_seed, report), var["values"]["env.beta"]
            if beta == TABLE1_BETA:
                reported[method, "table1"] = (beta, rows)
            if var["index"] == chosen:
                reported[method, "chosen"] = (beta, rows)
            mark = (lambda x: f"**{x}**") if var["index"] == chosen else str  # noqa: E731
            score = returns_at(_of_seeds(rows_by_seed, select))
            cells = [
                _method(config),
                mark(f"{beta:g}" + (" (Table 1)" if beta == TABLE1_BETA else "")),
                mark(f"{np.nanmean(score):.0f}") if np.isfinite(score).any() else "",
                _mean_std(returns_at(rows)) if rows else "",
                f"{reached(rows):,}" if rows else "",
                *(_behaviour_cells(rows) if rows else [""] * 4),
                var["status"],
            ]
            lines.append("| " + " | ".join(cells) + " |")
    protocol = SENSITIVITY_PROTOCOL.format(
        betas=", ".join(f"{b:g}" for b in experiments.SENSITIVITY_BETAS),
        first=min(*select, *report),
        last=max(*select, *report),
        select=_seed_range(select),
        report=_seed_range(report),
    )
    if split:
        protocol += (
            " Run instead one β per program (`experiments.SENSITIVITY_PARTS`, 15 lanes each, the "
            "same lanes up to float rounding): " + "; ".join(split) + "."
        )
    return protocol + "\n\n" + "\n".join(lines) + _sensitivity_welch(reported, report)


def sensitivity_progress(runs: Path) -> str:
    """One line: how many of the β-sensitivity runs (a sweep of `experiments.SENSITIVITY` at
    one β, a part of `experiments.SENSITIVITY_PARTS`) have finished under `runs`, read off each
    sweep's `sweep.json` variant statuses, and for each sweep not yet whole the β still to run
    (a sweep without its `sweep.json` has none of its β in)."""
    betas = experiments.SENSITIVITY_BETAS
    done, missing = 0, []
    for name in experiments.SENSITIVITY:
        path = runs / name / experiments.SWEEP_FILE
        record = json.loads(path.read_text()) if path.exists() else {"variants": []}
        finished = {
            var["values"]["env.beta"] for var in record["variants"] if var["status"] == "finished"
        }
        left = [beta for beta in betas if beta not in finished]
        done += len(betas) - len(left)
        if left:
            missing.append(f"`{name}` at β {', '.join(f'{b:g}' for b in left)}")
    total = len(experiments.SENSITIVITY) * len(betas)
    line = f"Progress: {done} of {total} runs (sweep × β) have finished"
    if not missing:
        return line + "; every sweep is whole."
    return line + "; still to run: " + "; ".join(missing) + "."


def _sensitivity_welch(reported: dict, seeds) -> str:
    """Welch's tests on the reported seeds, at the env steps both sides reached: each method's
    chosen β − Table 1's β, then AMF − Surprise at Table 1's β and at each method's chosen β;
    "" where no pair is there."""

    def line(label: str, a: dict, b: dict) -> str:
        common = min(reached(a), reached(b))
        diff, low, high, p = welch(returns_at(a, common), returns_at(b, common))
        return (
            f"- {label} (seeds {_seed_range(seeds)}, at {common:,} env steps, Welch): "
            f"{diff:+.0f} [{low:+.0f}, {high:+.0f}] (95 % CI), p = {p:.2g}"
        )

    out = []
    for method, name in (("amf", "AMF"), ("surprise", "Surprise")):
        if (method, "chosen") not in reported or (method, "table1") not in reported:
            continue
        (beta, chosen), (_, table1) = reported[method, "chosen"], reported[method, "table1"]
        if beta == TABLE1_BETA:
            out.append(f"- {name}: the chosen β is Table 1's {TABLE1_BETA:g}")
        else:
            out.append(line(f"{name}, chosen β = {beta:g} − Table 1's β", chosen, table1))
    for which in ("table1", "chosen"):
        (beta_a, amf), (beta_s, surprise) = (
            reported.get((m, which), (None, {})) for m in ("amf", "surprise")
        )
        if not amf or not surprise:
            continue
        label = f"at Table 1's β = {TABLE1_BETA:g}"
        if which == "chosen":
            label = f"each at its chosen β ({beta_a:g}, {beta_s:g})"
        out.append(line(f"AMF − Surprise, {label}", amf, surprise))
    return "\n\n" + "\n".join(out) if out else ""


def returns_at(rows_by_seed: dict, steps: int | None = None) -> np.ndarray:
    """Each seed's last logged `episode_return` (the mean of its last 100 episodes) at or
    before `steps` env steps (None: its last row). -> [seeds]"""
    out = []
    for rows in rows_by_seed.values():
        logged = [
            r
            for r in rows
            if r.get("episode_return") is not None and (steps is None or r["env_steps"] <= steps)
        ]
        out.append(logged[-1]["episode_return"] if logged else np.nan)
    return np.asarray(out, dtype=float)


def reached(rows_by_seed: dict) -> int:
    """The env steps every seed of the run reached."""
    return int(min(rows[-1]["env_steps"] for rows in rows_by_seed.values()))


def _method(config: dict) -> str:
    """The method, with the fusion and K where an amf variant differs from fusion=alpha, K=2."""
    name = config.get("method.name", "?")
    if name != "amf":
        return name
    extra = [f"fusion={config['method.fusion']}"] if config["method.fusion"] != "alpha" else []
    extra += [f"K={config['method.num_models']}"] if config["method.num_models"] != 2 else []
    return f"amf ({', '.join(extra)})" if extra else "amf"


def _last(rows_by_seed: dict, key: str) -> np.ndarray:
    """Each seed's last logged value of `key` (NaN where it has none). -> [seeds]"""
    return np.asarray(
        [
            next((r[key] for r in reversed(rows) if r.get(key) is not None), np.nan)
            for rows in rows_by_seed.values()
        ],
        dtype=float,
    )


def _last_list(rows_by_seed: dict, key: str) -> np.ndarray | None:
    """Each seed's last logged list value of `key`, [seeds, K]; None if no seed logs it."""
    last = [
        next((r[key] for r in reversed(rows) if r.get(key)), None) for rows in rows_by_seed.values()
    ]
    last = [v for v in last if v is not None]
    return np.asarray(last, dtype=float) if last else None


def _motion_cells(rows_by_seed: dict) -> list[str]:
    """Forward velocity per step and the fraction of the last 100 episodes that reached the
    time limit (mean ± σ over seeds, last rows); empty where not logged."""
    cells = []
    for key, fmt in (("rollout/forward_velocity", ".2f"), ("episode_time_limit", ".2f")):
        x = _last(rows_by_seed, key)
        cells.append(_mean_std(x, fmt) if np.isfinite(x).any() else "")
    return cells


def _behaviour_cells(rows_by_seed: dict) -> list[str]:
    """The motion cells (`_motion_cells`); AMF's smallest mixing weight (mean over seeds,
    the seeds with q one-hot to 1e-3 and, where K > 2, those with any weight below 1e-3); the
    mean over seeds of the ensemble term and the progress of the model whose r^j is the largest
    most often, and in brackets the range over seeds of the largest ensemble term of any model
    (a mean over seeds hides the one model of a seed that specialised, at hundreds to thousands
    of nats). Empty where not logged (the runs made before these metrics existed)."""
    cells = _motion_cells(rows_by_seed)
    q = _last_list(rows_by_seed, "amf/q")
    if q is not None and q.shape[1] > 1:
        q_min, zero = q.min(axis=1), (q < 1e-3).sum(axis=1)  # per seed
        n = len(q_min)
        counts = f"{int((zero == q.shape[1] - 1).sum())}/{n} one-hot"
        if q.shape[1] > 2:  # a weight at 0 may leave several models, not a one-hot q
            counts += f", {int((zero > 0).sum())}/{n} with a q < 1e-3"
        cells.append(f"{q_min.mean():.3f} ({counts})")
    else:
        cells.append("")
    ens = _last_list(rows_by_seed, "intrinsic/ensemble_term")
    prog = _last_list(rows_by_seed, "intrinsic/progress")
    top = _last_list(rows_by_seed, "intrinsic/largest_fraction")
    if ens is not None and prog is not None and top is not None and ens.shape[1] > 1:
        j = np.argmax(top, axis=1)  # per seed, the model that sets the bonus most often
        rows = np.arange(len(j))
        largest = ens.max(axis=1)  # per seed, over the models: the specialised one's term
        cells.append(
            f"{ens[rows, j].mean():.2f} / {prog[rows, j].mean():.2f}"
            f" ({largest.min():,.1f}–{largest.max():,.1f})"
        )
    else:
        cells.append("")
    return cells


def _segments(wall: dict) -> list[dict]:
    """The records of a wall.json's segments: a resumed run's `segments`, over both records
    of a run joined from seed halves; the record itself where it has none."""
    records = wall.get("halves") or [wall]
    return [seg for r in records for seg in (r.get("segments") or [r])]


def wall_devices(wall: dict) -> list[str]:
    """Every device a run's segments ran on, sorted, each once (`?` where none is named)."""
    devices = sorted({str(seg["device"]) for seg in _segments(wall) if seg.get("device")})
    return devices or [str(wall.get("device", "?"))]


def device_cell(wall: dict) -> str:
    """The `device (runs sharing it)` cell of a run's wall.json, over all its segments (a
    resumed run's `segments`; both records of a run joined from seed halves): each device
    once, and the number of runs that shared it, as a range where the segments differ
    (`NVIDIA H200 (2–8)`), not only the last segment's."""
    shares = sorted({seg["parallel"] for seg in _segments(wall) if seg.get("parallel")})
    devices = wall_devices(wall)
    shares = shares or [wall.get("parallel", 1)]
    share = str(shares[0]) if len(shares) == 1 else f"{shares[0]}–{shares[-1]}"
    return f"{' / '.join(devices)} ({share})"


def _wall(run_dir: Path) -> dict:
    """wall.json; without one (a command cut at its time limit), the devices of run_info.json."""
    path = run_dir / "wall.json"
    if path.exists():
        return json.loads(path.read_text())
    info = run_dir / "run_info.json"
    if info.exists():
        starts = json.loads(info.read_text()).get("starts", [])
        devices = {d for s in starts for d in s.get("devices", [])}
        return {"device": "/".join(sorted(devices)) + " (no wall.json)"} if devices else {}
    return {}


def welch(a: np.ndarray, b: np.ndarray) -> tuple[float, float, float, float]:
    """mean(a) − mean(b), its 95 % confidence interval (Welch–Satterthwaite) and Welch's
    two-sided p-value. NaNs are left out. -> (difference, low, high, p)."""
    a, b = a[np.isfinite(a)], b[np.isfinite(b)]
    va, vb = a.var(ddof=1) / a.size, b.var(ddof=1) / b.size
    diff = a.mean() - b.mean()
    df = (va + vb) ** 2 / (va**2 / (a.size - 1) + vb**2 / (b.size - 1))
    half = stats.t.ppf(0.975, df) * np.sqrt(va + vb)
    p = stats.ttest_ind(a, b, equal_var=False).pvalue
    return float(diff), float(diff - half), float(diff + half), float(p)


def _mean_std(x: np.ndarray, fmt: str = ".0f") -> str:
    return f"{np.nanmean(x):{fmt}} ± {np.nanstd(x):{fmt}}"


def section_table(names: list[str], reference: str | None, runs: Path) -> str:
    present = [runs / n for n in names if plot_lib.metrics_path(runs / n)]
    missing = [n for n in names if not plot_lib.metrics_path(runs / n)]
    loaded = {d.name: plot_lib.load_run(d) for d in present}
    # Runs stopped at a deadline reach fewer steps: the test compares all at the steps all reached.
    common = min((reached(rows) for _, rows in loaded.values()), default=0)
    # A section with no reference run (Fig. 3a's one run) has no p column.
    header = [
        "run",
        "method",
        "seeds",
        "env steps",
        "final return",
        f"return at {common:,} steps" if present else "return at the steps all reached",
        *([f"p vs `{reference}` there (Welch)"] if reference else []),
        "episode length",
        "extrinsic reward / step",
        "r_int (normalised)",
        "forward velocity",
        "time-limit episodes",
        "min q",
        ENSEMBLE_COLUMN,
        "α",
        "wall",
        "device (runs sharing it)",
    ]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    ref = None
    if reference in loaded:
        ref = returns_at(loaded[reference][1], common)
    for name, (config, rows_by_seed) in loaded.items():
        finals, at_common = returns_at(rows_by_seed), returns_at(rows_by_seed, common)
        p = ""
        if ref is not None and name != reference:
            p = f"{stats.ttest_ind(ref, at_common, equal_var=False, nan_policy='omit').pvalue:.2g}"
        alpha = _last(rows_by_seed, "amf/alpha")
        learns = config.get("method.name") == "amf" and config.get("method.fusion") == "alpha"
        wall = _wall(runs / name)
        when = f"{wall['wall_s']:.0f} s" if "wall_s" in wall else "?"
        if wall.get("wall_s_complete") is False:  # a segment's time is unknown: a lower bound
            when = "≥ " + when
        if wall and not wall.get("finished", True):
            when += " (stopped)"
        dev = device_cell(wall)
        cells = [
            f"`{name}`",
            _method(config),
            str(np.isfinite(finals).sum()),
            f"{reached(rows_by_seed):,}",
            _mean_std(finals),
            _mean_std(at_common),
            *([p] if reference else []),
            f"{np.nanmean(_last(rows_by_seed, 'episode_length')):.0f}",
            f"{np.nanmean(_last(rows_by_seed, 'rollout/extrinsic_mean')):.2f}",
            f"{np.nanmean(_last(rows_by_seed, 'intrinsic/reward_mean')):.3f}",
            *_behaviour_cells(rows_by_seed),
            _mean_std(alpha, ".1f") if learns else "",
            when,
            dev,
        ]
        lines.append("| " + " | ".join(cells) + " |")
    if missing:
        lines.append("")
        lines.append("Not run yet: " + ", ".join(f"`{n}`" for n in missing) + ".")
    return "\n".join(lines)


# The paper's claims and the runs that test them: (claim, [(platform, AMF run, others)]) for
# comparisons, or (claim, None, verdict, why) for what a comparison cannot decide.
_HOP = ("ppo", "surprise", "curiosity", "hashing", "disagreement")
_CPU = "cpu (AMF: the first version's defaults)"
_GPU = "H100 (AMF: the faithful defaults)"
CLAIMS = [
    (
        'Fig. 2, Hopper: AMF top-level, "the gain is significant"',
        [
            (_CPU, "hopper_amf_cpu", [f"hopper_{m}" for m in _HOP]),
            (_GPU, "hopper_amf_faithful_hold", ["hopper_surprise_faithful", "hopper_ppo_gpu"]),
        ],
    ),
    (
        'Fig. 2, Walker2d: AMF top-level, "the gain is significant"',
        [
            (_CPU, "walker2d_amf", [f"walker2d_{m}" for m in _HOP]),
            (
                _GPU,
                "walker2d_amf_faithful_hold",
                ["walker2d_surprise_faithful", "walker2d_ppo_gpu"],
            ),
        ],
    ),
    (
        "Fig. 3b, Walker2d: learned α beats the static fusions (min, mean, max)",
        [(_CPU, "walker2d_amf", [f"walker2d_amf_{f}" for f in ("min", "mean", "max")])],
    ),
    (
        "Fig. 3c, Walker2d: K = 2 beats K = 1 (surprise) and K = 0 (PPO)",
        [(_CPU, "walker2d_amf", ["walker2d_surprise", "walker2d_ppo"])],
    ),
    (
        "Fig. 3c, Walker2d: K = 3 does not improve on K = 2",
        [(_CPU, "walker2d_amf", ["walker2d_amf_k3"], "not_worse")],
    ),
    (
        "Fig. 3a, HalfCheetah: α rises to ≈ 5, holds to 0.4M steps, then falls monotonically "
        "to large negative values",
        None,
        "not supported",
        "`halfcheetah_amf` (cpu, 1M): the mean α over ten seeds peaks at ≈ 1.7, dips to −1.4 at "
        "328k, ends at 0.8 ± 4.2; the seeds go different ways (section 3)",
    ),
    *(
        (
            f'Fig. 2 at the paper\'s protocol, {label}: AMF top-level, "the gain is significant"',
            [
                (
                    None,
                    f"{env}_amf{suffix}",
                    [f"{env}_{m}{suffix}" for m in experiments.FIG2_METHODS[1:]],
                )
            ],
        )
        for env, suffix, label in PROTOCOL_ENVS
    ),
    (
        "§4.1: AMF's variance is much smaller than the intrinsic reward module's (Fig. 2, "
        '"in most cases")',
        "variance",
        [
            (label, f"{env}_amf{suffix}", f"{env}_module{suffix}")
            for env, suffix, label in PROTOCOL_ENVS
        ],
    ),
    # Fig. 3d at the paper's protocol: K = 0, 1, 2 are the Fig. 2 runs of PPO, Surprise, AMF.
    (
        "Fig. 3d, HalfCheetah: K = 2 beats K = 1 (surprise) and K = 0 (PPO)",
        [(None, "halfcheetah_amf_1m", ["halfcheetah_surprise_1m", "halfcheetah_ppo_1m"])],
    ),
    (
        "Fig. 3d, HalfCheetah: K = 3 does not improve on K = 2",
        [(None, "halfcheetah_amf_1m", ["halfcheetah_amf_k3_1m"], "not_worse")],
    ),
]


def _verdict(wins: int, total: int) -> str:
    return "supported" if wins == total else "partly" if wins else "not supported"


def _devices(runs: Path, names: list[str]) -> set[str]:
    """The platforms of runs: every device of each one's segments (a run resumed elsewhere
    counts both), without a note such as ` (no wall.json)`."""
    return {d.split(" (")[0] for n in names for d in wall_devices(_wall(runs / n))}


def claims_table(runs: Path) -> str:
    """One row per claim and platform: AMF's return and, against each other run, the
    difference of the means with its 95 % CI and Welch's p, all at the env steps every run of
    the row reached; the verdict: supported (AMF better than every other run at p < 0.05),
    partly (than some), not supported (than none), not run (runs missing; the comparisons
    with the runs made so far are still shown), mixed platforms (the runs' devices differ:
    no verdict; the runs still missing are counted). A row marked "not_worse" claims no
    difference: supported where the other run is not better at p < 0.05."""
    header = ["claim", "platform", "at env steps", "AMF", "AMF − other (95 % CI), p", "verdict"]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for claim, rows, *static in CLAIMS:
        if rows is None:
            lines.append(f"| {claim} | | | | {static[1]} | **{static[0]}** |")
            continue
        if rows == "variance":
            lines.append(_variance_row(claim, static[0], runs))
            continue
        for platform, amf, others, *kind in rows:
            names = [amf, *others]
            present = [n for n in names if plot_lib.metrics_path(runs / n)]
            if platform is None:  # the devices the runs ran on (the faithful defaults)
                platform = ", ".join(sorted(_devices(runs, present))) or "—"
            missing = f"runs missing ({len(present)} of {len(names)} made)"
            if len(_devices(runs, present)) > 1:
                still = missing if len(present) < len(names) else ""
                lines.append(f"| {claim} | {platform} | | | {still} | **mixed platforms** |")
                continue
            made = [n for n in others if n in present]
            if amf not in present or not made:
                lines.append(f"| {claim} | {platform} | | | {missing} | **not run** |")
                continue
            # With runs missing the row still shows the comparisons made so far (at the steps
            # those runs all reached), but no verdict: a missing run could change it.
            loaded = {n: plot_lib.load_run(runs / n)[1] for n in (amf, *made)}
            common = min(reached(r) for r in loaded.values())
            ref = returns_at(loaded[amf], common)
            cells, wins = [], 0
            for n in made:
                diff, low, high, p = welch(ref, returns_at(loaded[n], common))
                significant = p < 0.05
                if kind == ["not_worse"]:
                    wins += not (diff < 0 and significant)
                else:
                    wins += diff > 0 and significant
                cells.append(f"`{n}` {diff:+.0f} [{low:+.0f}, {high:+.0f}], p = {p:.2g}")
            if len(made) < len(others):
                cells.append(f"{missing}: so far, no verdict")
                verdict = "not run"
            else:
                verdict = _verdict(wins, len(others))
            lines.append(
                f"| {claim} | {platform} | {common:,} | `{amf}` {_mean_std(ref)} | "
                + "<br>".join(cells)
                + f" | **{verdict}** |"
            )
    return "\n".join(lines)


def brown_forsythe(a: np.ndarray, b: np.ndarray) -> float:
    """The p-value of the Brown–Forsythe test that a and b have the same variance (Levene's test
    on the absolute deviations from each group's median; robust to a few outlying seeds).
    NaNs are left out."""
    a, b = a[np.isfinite(a)], b[np.isfinite(b)]
    return float(stats.levene(a, b, center="median").pvalue)


def _variance_row(claim: str, pairs: list[tuple[str, str, str]], runs: Path) -> str:
    """The variance claim's row: for each env where both AMF's and the module's runs exist (on
    one platform), the σ over seeds of their final returns at the steps both reached, the ratio
    and the Brown–Forsythe p. Verdict over the envs compared: supported where AMF's σ is the
    smaller at p < 0.05 in more than half of them, partly in some, not supported in none; not
    run where no env has both runs."""
    cells, devices, wins, compared, missing = [], set(), 0, 0, []
    for label, amf, module in pairs:
        if not all(plot_lib.metrics_path(runs / n) for n in (amf, module)):
            missing.append(label)
            continue
        platform = _devices(runs, [amf, module])
        if len(platform) > 1:
            cells.append(f"{label}: mixed platforms, not compared")
            continue
        devices |= platform
        a, m = (plot_lib.load_run(runs / n)[1] for n in (amf, module))
        common = min(reached(a), reached(m))
        ra, rm = returns_at(a, common), returns_at(m, common)
        sa, sm = np.nanstd(ra), np.nanstd(rm)
        p = brown_forsythe(ra, rm)
        compared += 1
        wins += sa < sm and p < 0.05
        cells.append(
            f"{label} ({common:,} steps): σ `{amf}` {sa:.0f}, `{module}` {sm:.0f}, ratio "
            f"{sa / sm if sm else float('inf'):.2f}, p = {p:.2g}"
        )
    if not compared:
        why = "<br>".join(cells) or "`method=module` has no protocol run with its AMF run yet"
        return f"| {claim} | | | | {why} | **not run** |"
    majority = "supported" if 2 * wins > compared else "partly" if wins else "not supported"
    not_run = f" ({', '.join(missing)}: not run)" if missing else ""
    cells.append(f"{compared} of {len(pairs)} envs compared{not_run}")
    platform = ", ".join(sorted(devices))
    return f"| {claim} | {platform} | | | " + "<br>".join(cells) + f" | **{majority}** |"


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--results", default=str(RESULTS))
    args = parser.parse_args(argv)
    results = Path(args.results)
    runs = results / "runs"
    report = results / "REPORT.md"
    text = report.read_text()
    for section, (names, reference) in SECTIONS.items():
        present = [runs / n for n in names if plot_lib.metrics_path(runs / n)]
        if present:
            drawn = plot_lib.plot(present, results / "report" / section)
            for path in drawn:
                print(path.relative_to(results))
            # A plot that the runs no longer support (e.g. a K axis) must not stay behind.
            for stale in set((results / "report" / section).glob("*.png")) - set(drawn):
                stale.unlink()
        table = section_table(names, reference, runs)
        pattern = re.compile(rf"(<!-- table:{section} -->\n).*?(<!-- /table -->)", flags=re.DOTALL)
        if not pattern.search(text):
            print(f"report: REPORT.md has no marker for {section}", file=sys.stderr)
            continue
        text = pattern.sub(lambda m, t=table: m.group(1) + t + "\n" + m.group(2), text)
    text = _sweep_sections(text, runs)
    pattern = re.compile(r"(<!-- table:claims -->\n).*?(<!-- /table -->)", flags=re.DOTALL)
    if pattern.search(text):
        table = claims_table(runs)
        text = pattern.sub(lambda m: m.group(1) + table + "\n" + m.group(2), text)
    else:
        print("report: REPORT.md has no marker for claims", file=sys.stderr)
    report.write_text(text)
    summary = summary_figure(runs, results / "report" / "summary.png")
    if summary:
        print(summary.relative_to(results))
    return 0


def _sweep_sections(text: str, runs: Path) -> str:
    """REPORT.md with each `beta_<env>` table rewritten (the variants' rows), the chosen
    β's runs in `beta_<env>_chosen` (Welch's p against AMF's), the β sensitivity sweeps in
    `sens_<env>` and how many of their runs are in, `sens_progress`, and each platform check
    (`PLATFORM_CHECKS`, `platform_rows`), and the "Beyond the paper" tables
    (`report_beyond.tables`); a section without its markers is named on stderr."""
    import report_beyond  # here: it imports this module for the helpers it shares

    tables = {"sens_progress": sensitivity_progress(runs), **report_beyond.tables(runs)}
    tables.update({m: platform_rows(runs / a, runs / b) for m, (a, b) in PLATFORM_CHECKS.items()})
    for env in BETA_ENVS:
        sweeps = [n for n in experiments.SWEEPS if n.startswith(f"beta_{env}_")]
        chosen = [n for n in experiments.CHOSEN if n.startswith(f"{env}_")]
        tables.update(
            {
                f"beta_{env}": sweep_table(sweeps, runs),
                f"beta_{env}_chosen": section_table(chosen, f"{env}_amf_chosen_beta", runs),
                f"sens_{env}": sensitivity_table(env, runs),
            }
        )
    for section, table in tables.items():
        pattern = re.compile(rf"(<!-- table:{section} -->\n).*?(<!-- /table -->)", flags=re.DOTALL)
        if not pattern.search(text):
            print(f"report: REPORT.md has no marker for {section}", file=sys.stderr)
            continue
        text = pattern.sub(lambda m, t=table: m.group(1) + t + "\n" + m.group(2), text)
    return text


if __name__ == "__main__":
    sys.exit(main())
