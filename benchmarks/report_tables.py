"""The tables of REPORT.md's sections: one row per run (`section_table`), the behaviour cells
that tell standing from moving, and the row-by-row comparison of one program on two platforms
(`platform_rows`).
"""

from pathlib import Path

import numpy as np
import report_data as data
import report_stats
from scipy import stats

from amf_jax import plot as plot_lib

# The behaviour cells' last column (`behaviour_cells`), in every table that has them.
ENSEMBLE_COLUMN = "ensemble term / progress (largest, range over seeds)"
# Logged values that time the run rather than compute it.
TIMING_KEYS = ("sps", "compile_s", "wall_s")


def motion_cells(rows_by_seed: dict) -> list[str]:
    """Forward velocity per step and the fraction of the last 100 episodes that reached the
    time limit (mean ± σ over seeds, last rows); empty where not logged."""
    cells = []
    for key, fmt in (("rollout/forward_velocity", ".2f"), ("episode_time_limit", ".2f")):
        x = data.last(rows_by_seed, key)
        cells.append(report_stats.mean_std(x, fmt) if np.isfinite(x).any() else "")
    return cells


def _min_q_cell(rows_by_seed: dict) -> str:
    """AMF's smallest mixing weight (mean over seeds), the seeds with q one-hot to 1e-3 and,
    where K > 2, those with any weight below 1e-3."""
    q = data.last_list(rows_by_seed, "amf/q")
    if q is None or q.shape[1] < 2:
        return ""
    q_min, zero = q.min(axis=1), (q < 1e-3).sum(axis=1)  # per seed
    n = len(q_min)
    counts = f"{int((zero == q.shape[1] - 1).sum())}/{n} one-hot"
    if q.shape[1] > 2:  # a weight at 0 may leave several models, not a one-hot q
        counts += f", {int((zero > 0).sum())}/{n} with a q < 1e-3"
    return f"{q_min.mean():.3f} ({counts})"


def _ensemble_cell(rows_by_seed: dict) -> str:
    """The mean over seeds of the ensemble term and the progress of the model whose r^j is the
    largest most often, and in brackets the range over seeds of the largest ensemble term of any
    model (a mean over seeds hides the one model of a seed that specialised)."""
    ens = data.last_list(rows_by_seed, "intrinsic/ensemble_term")
    prog = data.last_list(rows_by_seed, "intrinsic/progress")
    top = data.last_list(rows_by_seed, "intrinsic/largest_fraction")
    if ens is None or prog is None or top is None or ens.shape[1] < 2:
        return ""
    j = np.argmax(top, axis=1)  # per seed, the model that sets the bonus most often
    rows = np.arange(len(j))
    largest = ens.max(axis=1)  # per seed, over the models: the specialised one's term
    return (
        f"{ens[rows, j].mean():.2f} / {prog[rows, j].mean():.2f}"
        f" ({largest.min():,.1f}–{largest.max():,.1f})"
    )


def behaviour_cells(rows_by_seed: dict) -> list[str]:
    """The motion cells, the min q cell and the ensemble-term cell; empty where not logged."""
    return [*motion_cells(rows_by_seed), _min_q_cell(rows_by_seed), _ensemble_cell(rows_by_seed)]


def section_table(names: list[str], reference: str | None, runs: Path) -> str:
    """One row per run of `names` present under `runs`: seeds, env steps reached, the final
    return and the return at the env steps every run reached (mean ± σ over seeds), Welch's p
    there against `reference` (no column where None), then the last rows' episode length,
    extrinsic reward per step, normalised bonus, behaviour cells and learned α, the wall time
    and the device; the runs not made yet are named under the table."""
    present = [runs / n for n in names if plot_lib.metrics_path(runs / n)]
    missing = [n for n in names if not plot_lib.metrics_path(runs / n)]
    loaded = {d.name: plot_lib.load_run(d) for d in present}
    # Runs stopped at a deadline reach fewer steps: the test compares all at the steps all reached.
    common = min((data.reached(rows) for _, rows in loaded.values()), default=0)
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
        ref = data.returns_at(loaded[reference][1], common)
    for name, (config, rows_by_seed) in loaded.items():
        finals, at_common = data.returns_at(rows_by_seed), data.returns_at(rows_by_seed, common)
        p = ""
        if ref is not None and name != reference:
            p = f"{stats.ttest_ind(ref, at_common, equal_var=False, nan_policy='omit').pvalue:.2g}"
        learns = config.get("method.name") == "amf" and config.get("method.fusion") == "alpha"
        alpha = data.last(rows_by_seed, "amf/alpha")
        wall = data.read_wall(runs / name)
        cells = [
            f"`{name}`",
            data.method_label(config),
            str(np.isfinite(finals).sum()),
            f"{data.reached(rows_by_seed):,}",
            report_stats.mean_std(finals),
            report_stats.mean_std(at_common),
            *([p] if reference else []),
            f"{np.nanmean(data.last(rows_by_seed, 'episode_length')):.0f}",
            f"{np.nanmean(data.last(rows_by_seed, 'rollout/extrinsic_mean')):.2f}",
            f"{np.nanmean(data.last(rows_by_seed, 'intrinsic/reward_mean')):.3f}",
            *behaviour_cells(rows_by_seed),
            report_stats.mean_std(alpha, ".1f") if learns else "",
            data.wall_cell(wall),
            data.device_cell(wall),
        ]
        lines.append("| " + " | ".join(cells) + " |")
    if missing:
        lines.append("")
        lines.append("Not run yet: " + ", ".join(f"`{n}`" for n in missing) + ".")
    return "\n".join(lines)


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
    end = common[-1][1]
    at_end = [
        (rows[a][k]["episode_return"], rows[b][k]["episode_return"]) for k in common if k[1] == end
    ]
    x, y = np.asarray(at_end, dtype=float).T
    rel = np.abs(x - y) / np.abs(y)
    return text + (
        f"; the first to differ is iteration {it} (seed {seed}: return {ra:.1f} against "
        f"{rb:.1f}). At iteration {end}, the last both logged, a seed's return differs by "
        f"{100 * np.median(rel):.1f} % in the median ({100 * rel.max():.1f} % at most) and the "
        f"{len(x)} seeds' returns are {report_stats.mean_std(x)} against "
        f"{report_stats.mean_std(y)} (Welch p = "
        f"{stats.ttest_ind(x, y, equal_var=False).pvalue:.2g})."
    )
