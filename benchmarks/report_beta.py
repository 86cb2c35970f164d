"""REPORT.md's β sections: the β grids (`sweep_table`: one row per variant of a sweep, the
variant chosen on the selection seeds in bold) and the β sensitivity (`sensitivity_table`: Table
1's β × {10, 1, 0.1}, chosen on seeds 10–14 and reported on seeds 0–9, with Welch's tests), and
how many of the sensitivity runs have finished (`sensitivity_progress`).
"""

import json
from pathlib import Path

import experiments  # benchmarks/ is the script's directory
import numpy as np
import report_data as data
import report_stats
import report_tables

from amf_jax import plot as plot_lib

BETA_ENVS = ("hopper", "walker2d")
TABLE1_BETA = 0.02  # configs/env/{hopper,walker2d}.yaml: Table 1, the middle SENSITIVITY_BETAS
SELECTION_PROTOCOL = (
    "Selection protocol: each β of the grid ({grid}) ran on seeds 100–104 as one sweep per "
    "method (`python -m amf_jax.train -m env.beta=...`, every β a variant beside the seeds in "
    "one program); the β with the highest mean over those seeds of the final return (each "
    "seed's last mean of 100 episodes) is chosen (bold), and only the chosen β is run and "
    "reported on seeds 0–9 (the `*_chosen_beta` runs {where}), so no reported seed took part in "
    "the choice."
)


def sweep_table(sweeps: list[str], runs: Path, where: str = "below") -> str:
    """One row per variant of each β sweep present under `runs`, the selected one in bold, with
    its forward velocity and time-limit fraction (a return of standing still told apart from
    one of hopping). `where`: where the report shows the chosen β's runs."""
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
                f"{data.reached(rows_by_seed):,}",
                mark(report_stats.mean_std(data.returns_at(rows_by_seed))),
                *report_tables.motion_cells(rows_by_seed),
                var["status"],
            ]
            lines.append("| " + " | ".join(cells) + " |")
    grid = ", ".join(f"{b:g}" for b in experiments.BETA_GRID)
    return SELECTION_PROTOCOL.format(grid=grid, where=where) + "\n\n" + "\n".join(lines)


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
    """One row per variant of each `sens_<env>_<method>` sweep present under `runs`, scored on
    the selection seeds and reported on the others (`experiments.SENSITIVITY_SELECT`,
    `SENSITIVITY_REPORT`), the chosen β in bold; then Welch comparisons on the reported seeds,
    AMF − Surprise at Table 1's β and at each one's chosen β. A sweep not finished (or made of
    parts, not all of them in) has no chosen β."""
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
        report_tables.ENSEMBLE_COLUMN,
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
            score = data.returns_at(_of_seeds(rows_by_seed, select))
            cells = [
                data.method_label(config),
                mark(f"{beta:g}" + (" (Table 1)" if beta == TABLE1_BETA else "")),
                mark(f"{np.nanmean(score):.0f}") if np.isfinite(score).any() else "",
                report_stats.mean_std(data.returns_at(rows)) if rows else "",
                f"{data.reached(rows):,}" if rows else "",
                *(report_tables.behaviour_cells(rows) if rows else [""] * 4),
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
        common = min(data.reached(a), data.reached(b))
        diff, low, high, p = report_stats.welch(
            data.returns_at(a, common), data.returns_at(b, common)
        )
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


def tables(runs: Path) -> dict[str, str]:
    """marker -> text: for each env of BETA_ENVS its β grids (`beta_<env>`), the chosen β's runs
    on seeds 0–9 with Welch's p against AMF's (`beta_<env>_chosen`) and its β sensitivity
    (`sens_<env>`); and `sens_progress`."""
    out = {"sens_progress": sensitivity_progress(runs)}
    for env in BETA_ENVS:
        sweeps = [n for n in experiments.SWEEPS if n.startswith(f"beta_{env}_")]
        chosen = [n for n in experiments.CHOSEN if n.startswith(f"{env}_")]
        out[f"beta_{env}"] = sweep_table(sweeps, runs)
        out[f"beta_{env}_chosen"] = report_tables.section_table(
            chosen, f"{env}_amf_chosen_beta", runs
        )
        out[f"sens_{env}"] = sensitivity_table(env, runs)
    return out
