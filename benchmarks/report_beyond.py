"""REPORT.md's section "Beyond the paper": the survival reward taken out of the bonus.

Eq. 16 divides the fused value f by max(|mean_D f|, 1); where |mean f| > 1 (AMF's ensemble term
keeps it there) the bonus has batch mean 1, β per step for staying alive. Two keys take that
out or isolate the fusion (`method.center` c: numerator f − c·mean f; `method.ensemble_weight`
w: r^j = w·[log q_j − log γ_j] + progress), and the runs of `experiments_table.CENTER` test them:
AMF as the 2 × 2 grid c ∈ {0, 1} × w ∈ {1, 0} in one program, Surprise at c ∈ {0, 1} in one
program, and PPO, all of one env on one platform.

For each env and budget (`BUDGETS`), `<!-- table:beyond_<env>_<budget> -->` gets one row per
arm (the runs' variants, read off each sweep's sweep.json by their c and w), with the final
return, the return at the env steps every arm reached, the behaviour columns (episode length,
forward velocity, the time-limit share), the bonus's batch mean (`intrinsic/reward_mean`, which
is exactly what c = 1 sets to 0), α's trajectory (`alpha_path`) and the device; then the claims
rows (`CLAIMS`, the verdict rules of report_claims.claims_table, plus: a run not finished gives no
verdict) and one sentence on whether the paper's claim holds once the survival reward is out.
A run stopped part-way (`<name>_part`, kept where the whole one is missing) is shown with the
steps it reached and decides nothing.
"""

import json
from pathlib import Path

import experiments  # benchmarks/ is the script's directory
import numpy as np
import report_beta
import report_claims
import report_data as data
import report_stats
import report_tables

from amf_jax import plot as plot_lib

# budget -> (label, the sweeps' prefix, the arms that are plain runs of the same platform: arm ->
# run, `{env}` filled in). The centred arms at their chosen β (`experiments_table.CENTER_BETA`'s
# grids select it) run at the 3M protocol only.
BUDGETS = {
    "3m": (
        "3M",
        "center",
        {
            "ppo": "{env}_ppo_3m_gpu",
            "amf_c1_chosen": "centred_{env}_amf_chosen_beta",
            "surprise_c1_chosen": "centred_{env}_surprise_chosen_beta",
        },
    ),
    "1m": ("1M", "center1m", {"ppo": "{env}_ppo_gpu"}),
}
ENVS = ("hopper", "walker2d")
# arm -> (label, method or None for PPO, the variant's swept values; {} for a plain run)
ARMS = {
    "amf_c0_w1": ("AMF, c = 0, w = 1 (the paper)", "amf", {"center": 0.0, "ensemble_weight": 1.0}),
    "amf_c0_w0": ("AMF, c = 0, w = 0", "amf", {"center": 0.0, "ensemble_weight": 0.0}),
    "amf_c1_w1": ("AMF, c = 1, w = 1 (centred)", "amf", {"center": 1.0, "ensemble_weight": 1.0}),
    "amf_c1_w0": ("AMF, c = 1, w = 0", "amf", {"center": 1.0, "ensemble_weight": 0.0}),
    "surprise_c0": ("Surprise, c = 0 (the paper)", "surprise", {"center": 0.0}),
    "surprise_c1": ("Surprise, c = 1 (centred)", "surprise", {"center": 1.0}),
    "ppo": ("PPO", None, {}),
    "amf_c1_chosen": ("AMF, c = 1, w = 1 (centred), chosen β", "amf", {}),
    "surprise_c1_chosen": ("Surprise, c = 1 (centred), chosen β", "surprise", {}),
}
# (claim, the arm in the role of "AMF", the others, and for the plain sentence on whether the
# paper's claim holds: (where, its "AMF", its others) or None): the verdicts of
# report_claims.claims_table.
CLAIMS = (
    (
        "centred AMF (c = 1, w = 1) top-level against centred Surprise, PPO and uncentred AMF",
        "amf_c1_w1",
        ("surprise_c1", "ppo", "amf_c0_w1"),
        ("", "centred AMF", "centred Surprise, PPO and uncentred AMF"),
    ),
    (
        "centred: w = 1 (eq. 15's ensemble term) beats w = 0 (progress alone)",
        "amf_c1_w1",
        ("amf_c1_w0",),
        None,
    ),
    (
        "uncentred: w = 1 (eq. 15's ensemble term) beats w = 0 (progress alone)",
        "amf_c0_w1",
        ("amf_c0_w0",),
        None,
    ),
    (
        "centred, each at its chosen β: AMF top-level against Surprise and PPO",
        "amf_c1_chosen",
        ("surprise_c1_chosen", "ppo"),
        (", each at its chosen β", "centred AMF", "centred Surprise and PPO"),
    ),
)
# Env steps at which α's trajectory is read (Fig. 3a: α rises to ≈ 5, holds to 0.4M steps,
# then falls monotonically to large negative values), those a run reached.
ALPHA_STEPS = (100_000, 400_000, 1_000_000, 2_000_000, 3_000_000)


class Arm:
    """One arm's run: `name` (`sweep/i` for a variant, as under runs/), its label (ARMS's, with
    the β of a chosen-β arm), its flat config and rows, its wall.json (a variant's is its
    sweep's), and whether it finished."""

    def __init__(self, runs: Path, key: str, name: str, finished: bool):
        self.name = name
        self.config, self.rows = plot_lib.load_run(runs / name)
        self.label = ARMS[key][0]
        if key.endswith("_chosen"):
            self.label += f" = {self.config.get('env.beta', float('nan')):g}"
        top = runs / name.split("/")[0]
        self.wall = data.read_wall(top) if "/" in name else data.read_wall(runs / name)
        self.finished = finished and bool(self.wall.get("finished", False))

    @property
    def devices(self) -> set[str]:
        return {d.split(" (")[0] for d in data.wall_devices(self.wall)}


def _variant(runs: Path, sweep: str, values: dict) -> tuple[str, bool] | None:
    """(`sweep/<dir>`, finished) of the variant of `sweep` with `values` (method.<key>: v), from
    its sweep.json; None where the sweep or that variant's metrics are not there."""
    path = runs / sweep / experiments.SWEEP_FILE
    if not path.exists():
        return None
    for var in json.loads(path.read_text())["variants"]:
        got = {k.removeprefix("method."): v for k, v in var["values"].items()}
        if all(got.get(k) == v for k, v in values.items()):
            name = f"{sweep}/{var['dir']}"
            if plot_lib.metrics_path(runs / name) is None:
                return None
            return name, var["status"] == "finished"
    return None


def budget_arms(budget: str) -> list[str]:
    """The arms of ARMS that `budget` has: the sweeps' variants and its plain runs."""
    plain = BUDGETS[budget][2]
    return [key for key, (_, _, values) in ARMS.items() if values or key in plain]


def budget_claims(budget: str) -> list[tuple]:
    """The claims of CLAIMS whose arms `budget` has."""
    has = set(budget_arms(budget))
    return [c for c in CLAIMS if {c[1], *c[2]} <= has]


def find_arms(runs: Path, env: str, budget: str) -> dict[str, Arm]:
    """The arms present for `env` at `budget`: each from its whole run, else from the run of
    the same name with `_part` (stopped part-way), else absent."""
    _, prefix, plain = BUDGETS[budget]
    found = {}
    for key in budget_arms(budget):
        _, method, values = ARMS[key]
        for suffix in ("", "_part"):
            if key in plain:
                name = plain[key].format(env=env) + suffix
                hit = (name, True) if plot_lib.metrics_path(runs / name) else None
            else:
                hit = _variant(runs, f"{prefix}_{env}_{method}{suffix}", values)
            if hit:
                found[key] = Arm(runs, key, *hit)
                break
    return found


def alpha_path(rows_by_seed: dict, steps=ALPHA_STEPS) -> str:
    """α over seeds (mean ± σ of each seed's last logged α at or before each of `steps` that
    every seed reached, and at the env steps every seed reached where that is past them), and
    the largest mean over seeds of the iterations all seeds logged, with its env steps. ""
    where α is not logged."""
    if not any(r.get("amf/alpha") is not None for rows in rows_by_seed.values() for r in rows):
        return ""
    reach = data.reached(rows_by_seed)
    points = [(s, f"{s / 1e6:g}M") for s in steps if s <= reach]
    if not points or points[-1][0] < reach:
        points.append((reach, f"{reach:,}"))
    cells = []
    for at, label in points:
        x = [
            next((r["amf/alpha"] for r in reversed(rows) if r["env_steps"] <= at), np.nan)
            for rows in rows_by_seed.values()
        ]
        cells.append(f"{label}: {report_stats.mean_std(np.asarray(x, float), '.1f')}")
    by_it: dict[int, list[float]] = {}
    steps_of: dict[int, int] = {}
    for rows in rows_by_seed.values():
        for r in rows:
            if r.get("amf/alpha") is not None:
                by_it.setdefault(r["iteration"], []).append(r["amf/alpha"])
                steps_of[r["iteration"]] = r["env_steps"]
    full = {it: np.mean(v) for it, v in by_it.items() if len(v) == len(rows_by_seed)}
    if full:
        top = max(full, key=full.get)
        cells.append(f"peak of the mean {full[top]:.1f} at {steps_of[top]:,}")
    return "; ".join(cells)


def _bonus_cell(rows_by_seed: dict) -> str:
    """The bonus's batch mean at each seed's last row: mean over seeds (range)."""
    x = data.last(rows_by_seed, "intrinsic/reward_mean")
    if not np.isfinite(x).any():
        return ""
    return f"{np.nanmean(x):+.2f} ({np.nanmin(x):+.2f} to {np.nanmax(x):+.2f})"


def arms_table(arms: dict[str, Arm]) -> tuple[str, int]:
    """One row per arm present; -> (the table, the env steps every arm reached)."""
    common = min((data.reached(a.rows) for a in arms.values()), default=0)
    header = [
        "arm",
        "run",
        "seeds",
        "env steps",
        "final return",
        f"return at {common:,} steps",
        "episode length",
        "forward velocity",
        "time-limit episodes",
        "r_int batch mean (range over seeds)",
        "α (mean ± σ over seeds)",
        "finished",
        "device (runs sharing it)",
    ]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for key, arm in arms.items():
        finals = data.returns_at(arm.rows)
        learns = arm.config.get("method.fusion") == "alpha" and ARMS[key][1] == "amf"
        cells = [
            arm.label,
            f"`{arm.name}`",
            str(int(np.isfinite(finals).sum())),
            f"{data.reached(arm.rows):,}",
            report_stats.mean_std(finals),
            report_stats.mean_std(data.returns_at(arm.rows, common)),
            f"{np.nanmean(data.last(arm.rows, 'episode_length')):.0f}",
            *report_tables.motion_cells(arm.rows),
            _bonus_cell(arm.rows) if ARMS[key][1] else "",
            alpha_path(arm.rows) if learns else "",
            "yes" if arm.finished else "no (stopped part-way)",
            data.device_cell(arm.wall),
        ]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines), common


def claim_rows(arms: dict[str, Arm], label: str, budget: str) -> list[tuple[str, str]]:
    """(table row, verdict) per claim of CLAIMS: report_claims.claims_table's columns and rules
    (supported: the first arm better than every other at p < 0.05; partly: than some; not
    supported: than none), at the env steps every arm of the row reached; not run where an arm
    is missing or not finished (the comparisons made so far still shown); mixed platforms where
    the arms' devices differ. Only the claims whose arms `budget` has."""
    out = []
    for claim, first, others, _ in budget_claims(budget):
        text = f"Beyond the paper, {label}: {claim}"
        names = [first, *others]
        present = [k for k in names if k in arms]
        devices = set().union(*(arms[k].devices for k in present)) if present else set()
        platform = ", ".join(sorted(devices)) or "—"
        missing = f"runs missing ({len(present)} of {len(names)} made)"
        if len(devices) > 1:
            out.append((f"| {text} | {platform} | | | | **mixed platforms** |", "mixed platforms"))
            continue
        made = [k for k in others if k in arms]
        if first not in arms or not made:
            out.append((f"| {text} | {platform} | | | {missing} | **not run** |", "not run"))
            continue
        rows = {k: arms[k].rows for k in (first, *made)}
        common, ref, cells, wins = report_claims.compare(rows, first, made, lambda k: arms[k].label)
        stopped = [k for k in (first, *made) if not arms[k].finished]
        if len(made) < len(others) or stopped:
            why = [missing] if len(made) < len(others) else []
            why += [f"{len(stopped)} stopped part-way"] if stopped else []
            cells.append(f"{', '.join(why)}: so far, no verdict")
            verdict = "not run"
        else:
            verdict = report_stats.verdict(wins, len(others))
        out.append(
            (
                f"| {text} | {platform} | {common:,} | "
                + f"{arms[first].label} {report_stats.mean_std(ref)} | "
                + "<br>".join(cells)
                + f" | **{verdict}** |",
                verdict,
            )
        )
    return out


def answer(verdict: str, first: str, others: str) -> str:
    """The plain answer to whether the paper's claim holds, from a claim's verdict: is `first`
    above each of `others`?"""
    if verdict == "supported":
        return f"yes: {first} is above {others} (p < 0.05)"
    if verdict == "partly":
        return f"partly: {first} is above some of {others}"
    if verdict == "not supported":
        return f"no: {first} is above none of {others}"
    return f"not decided ({verdict}: the runs that would decide it are not all whole)"


def section(runs: Path, env: str, budget: str) -> str:
    """The text between `<!-- table:beyond_<env>_<budget> -->` and `<!-- /table -->`."""
    label = f"{env.capitalize()} at {BUDGETS[budget][0]}"
    arms = find_arms(runs, env, budget)
    if not set(arms) - {"ppo"}:  # PPO's run may be there from an earlier section
        return f"{label}: not run."
    table, _ = arms_table(arms)
    rows = claim_rows(arms, label, budget)
    header = ["claim", "platform", "at env steps", "AMF", "AMF − other (95 % CI), p", "verdict"]
    claims = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    claims += [row for row, _ in rows]
    absent = [ARMS[k][0] for k in budget_arms(budget) if k not in arms]
    note = f"\n\nNot run: {'; '.join(absent)}." if absent else ""
    plain = []
    for (*_, asked), (_, verdict) in zip(budget_claims(budget), rows, strict=True):
        if asked:
            where, first, others = asked
            question = "Does taking the survival reward out make the paper's claim hold"
            plain.append(f"{question} ({label}{where})? {answer(verdict, first, others)}.")
    return table + note + "\n\n" + "\n".join(claims) + "\n\n" + "\n\n".join(plain)


def beta_section(runs: Path, env: str) -> str:
    """The text between `<!-- table:beyond_<env>_beta -->` and `<!-- /table -->`: the centred
    β grids (`cbeta_<env>_amf`, `cbeta_<env>_surprise`), the β each selects in bold."""
    sweeps = [f"cbeta_{env}_{method}" for method in ("amf", "surprise")]
    if not any((runs / sweep / experiments.SWEEP_FILE).exists() for sweep in sweeps):
        return f"{env.capitalize()}: the centred β grids have not run."
    return report_beta.sweep_table(sweeps, runs, where="in the 3M table above")


def tables(runs: Path) -> dict[str, str]:
    """marker -> text, for every env and budget, and every env's centred β grids."""
    out = {f"beyond_{env}_{b}": section(runs, env, b) for env in ENVS for b in BUDGETS}
    out.update({f"beyond_{env}_beta": beta_section(runs, env) for env in ENVS})
    return out
