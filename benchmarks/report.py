"""Regenerate the plots and tables of benchmarks/results/REPORT.md from the committed runs.

    python benchmarks/report.py            # plots under benchmarks/results/report/, tables in place

The runs are `benchmarks/results/runs/<experiment>/` (config.yaml, metrics.jsonl.gz, wall.json),
brought back from the device by `benchmarks/experiments.py`. Each table of REPORT.md lies between
`<!-- table:MARKER -->` and `<!-- /table -->` and is rewritten; the text outside the markers is
left alone. Where each table comes from:

- `SECTIONS`: a section's runs, drawn by `amf_jax.plot` under `results/report/<section>/`, and
  their table (`report_tables.section_table`: final return as mean ± sample σ over seeds, the
  return at the steps all reached with Welch's p against the section's reference run, the
  behaviour columns, wall time and device).
- `claims`: the claims table (`report_claims`).
- `beta_<env>`, `beta_<env>_chosen`, `sens_<env>`, `sens_progress`: the β grids and the β
  sensitivity (`report_beta`).
- `platform_<name>`: one program and seeds on two platforms, row by row (`PLATFORM_CHECKS`,
  `report_tables.platform_rows`).
- `beyond_<env>_<budget>`: the survival reward taken out of the bonus (`report_beyond`).

The numbers come from `report_data` (a run's rows and wall.json) and `report_stats` (mean ± σ,
Welch, Brown–Forsythe, the verdict rule).
"""

import argparse
import re
import shutil
import sys
import tempfile
from pathlib import Path

import experiments  # benchmarks/ is the script's directory
import report_beta
import report_beyond
import report_claims
import report_tables

from amf_jax import plot as plot_lib

RESULTS = Path(__file__).resolve().parent / "results"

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
    # What drives AMF's bonus: the faithful defaults, eq. 16 held inside J, the first
    # version's defaults, surprise and PPO, all on one GPU.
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
    # The paper's protocol with the faithful defaults: every PROTOCOL_ENVS env at its budget,
    # all eight Fig. 2 methods (whichever have been run).
    **{
        f"protocol_{env}": (
            [f"{env}_{m}{suffix}" for m in experiments.FIG2_METHODS],
            f"{env}_amf{suffix}",
        )
        for env, suffix, _ in report_claims.PROTOCOL_ENVS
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

# The README's figure: the paper's protocol, every Fig. 2 method made so far, one panel per env,
# each from one platform.
SUMMARY = [
    f"{env}_{m}{suffix}"
    for env, suffix, _ in report_claims.PROTOCOL_ENVS
    for m in experiments.FIG2_METHODS
]


def summary_figure(runs: Path, path: Path) -> Path | None:
    """The learning curves of the SUMMARY runs present, one panel per env, as `path`."""
    present = [runs / n for n in SUMMARY if plot_lib.metrics_path(runs / n)]
    if not present:
        return None
    with tempfile.TemporaryDirectory() as tmp:
        drawn = {p.name: p for p in plot_lib.plot(present, tmp)}
        path.parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(drawn["learning_curves.png"], path)
    return path


def draw_section(section: str, names: list[str], results: Path) -> list[Path]:
    """The plots of a section's runs present, under `results/report/<section>/`; a plot that the
    runs no longer make (e.g. a K axis) is removed."""
    runs = results / "runs"
    present = [runs / n for n in names if plot_lib.metrics_path(runs / n)]
    if not present:
        return []
    out = results / "report" / section
    drawn = plot_lib.plot(present, out)
    for stale in set(out.glob("*.png")) - set(drawn):
        stale.unlink()
    return drawn


def tables(runs: Path) -> dict[str, str]:
    """marker -> the text between `<!-- table:marker -->` and `<!-- /table -->`, for every table
    of REPORT.md."""
    out = {s: report_tables.section_table(n, ref, runs) for s, (n, ref) in SECTIONS.items()}
    out.update(report_beta.tables(runs))
    out.update(report_beyond.tables(runs))
    out.update(
        {
            m: report_tables.platform_rows(runs / a, runs / b)
            for m, (a, b) in PLATFORM_CHECKS.items()
        }
    )
    out["claims"] = report_claims.claims_table(runs)
    return out


def rewrite(text: str, tables: dict[str, str]) -> str:
    """`text` with each marker's table replaced; a marker missing from `text` is named on
    stderr."""
    for marker, table in tables.items():
        pattern = re.compile(rf"(<!-- table:{marker} -->\n).*?(<!-- /table -->)", flags=re.DOTALL)
        if not pattern.search(text):
            print(f"report: REPORT.md has no marker for {marker}", file=sys.stderr)
            continue
        text = pattern.sub(lambda m, t=table: m.group(1) + t + "\n" + m.group(2), text)
    return text


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--results", default=str(RESULTS))
    args = parser.parse_args(argv)
    results = Path(args.results)
    for section, (names, _) in SECTIONS.items():
        for path in draw_section(section, names, results):
            print(path.relative_to(results))
    report = results / "REPORT.md"
    report.write_text(rewrite(report.read_text(), tables(results / "runs")))
    summary = summary_figure(results / "runs", results / "report" / "summary.png")
    if summary:
        print(summary.relative_to(results))
    return 0


if __name__ == "__main__":
    sys.exit(main())
