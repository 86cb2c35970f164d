"""REPORT.md's claims table: each of the paper's claims against the runs that test it, with
the difference of the mean final returns (95 % CI, Welch's p) and a verdict.

The rows are `CLAIMS`; `claims_table` states the verdict rules, `_variance_row` those of §4.1's
variance remark (the σ over seeds compared by the Brown–Forsythe test).
"""

from pathlib import Path

import experiments  # benchmarks/ is the script's directory
import report_data as data
import report_stats

from amf_jax import plot as plot_lib

# The paper's protocol: (env, experiment suffix, label) of the six Fig. 2 envs at their budgets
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
        "328k, ends at 0.8 ± 4.4; the seeds go different ways (section 3)",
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
                platform = ", ".join(sorted(data.devices(runs, present))) or "—"
            missing = f"runs missing ({len(present)} of {len(names)} made)"
            if len(data.devices(runs, present)) > 1:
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
            common, ref, cells, wins = compare(
                loaded, amf, made, lambda n: f"`{n}`", kind == ["not_worse"]
            )
            if len(made) < len(others):
                cells.append(f"{missing}: so far, no verdict")
                verdict = "not run"
            else:
                verdict = report_stats.verdict(wins, len(others))
            lines.append(
                f"| {claim} | {platform} | {common:,} | `{amf}` {report_stats.mean_std(ref)} | "
                + "<br>".join(cells)
                + f" | **{verdict}** |"
            )
    return "\n".join(lines)


def compare(rows: dict, first: str, others: list, label, not_worse: bool = False):
    """`first` against each of `others` (keys of `rows`, each a run's rows by seed) at the env
    steps all of them reached: Welch's difference of the final returns per other, as a cell
    `label(other) diff [low, high], p = ..`, and the wins (better at p < 0.05; with
    not_worse, not worse at p < 0.05). -> (env steps, first's returns, cells, wins)."""
    common = min(data.reached(r) for r in rows.values())
    ref = data.returns_at(rows[first], common)
    cells, wins = [], 0
    for k in others:
        diff, low, high, p = report_stats.welch(ref, data.returns_at(rows[k], common))
        significant = p < 0.05
        wins += not (diff < 0 and significant) if not_worse else diff > 0 and significant
        cells.append(f"{label(k)} {diff:+.0f} [{low:+.0f}, {high:+.0f}], p = {p:.2g}")
    return common, ref, cells, wins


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
        platform = data.devices(runs, [amf, module])
        if len(platform) > 1:
            cells.append(f"{label}: mixed platforms, not compared")
            continue
        devices |= platform
        a, m = (plot_lib.load_run(runs / n)[1] for n in (amf, module))
        common = min(data.reached(a), data.reached(m))
        ra, rm = data.returns_at(a, common), data.returns_at(m, common)
        sa, sm = report_stats.sample_std(ra), report_stats.sample_std(rm)
        p = report_stats.brown_forsythe(ra, rm)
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
