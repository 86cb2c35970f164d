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
import report_claims
import report_data as data
import report_stats
import report_tables

from amf_jax import plot as plot_lib

# budget -> (label, the sweeps' prefix, the PPO run of the same platform: `{env}` filled in)
BUDGETS = {
    "3m": ("3M", "center", "{env}_ppo_3m_gpu"),
    "1m": ("1M", "center1m", "{env}_ppo_gpu"),
}
ENVS = ("hopper", "walker2d")
# arm -> (label, sweep suffix or None for PPO, the variant's swept values)
ARMS = {
    "amf_c0_w1": ("AMF, c = 0, w = 1 (the paper)", "amf", {"center": 0.0, "ensemble_weight": 1.0}),
    "amf_c0_w0": ("AMF, c = 0, w = 0", "amf", {"center": 0.0, "ensemble_weight": 0.0}),
    "amf_c1_w1": ("AMF, c = 1, w = 1 (centred)", "amf", {"center": 1.0, "ensemble_weight": 1.0}),
    "amf_c1_w0": ("AMF, c = 1, w = 0", "amf", {"center": 1.0, "ensemble_weight": 0.0}),
    "surprise_c0": ("Surprise, c = 0 (the paper)", "surprise", {"center": 0.0}),
    "surprise_c1": ("Surprise, c = 1 (centred)", "surprise", {"center": 1.0}),
    "ppo": ("PPO", None, {}),
}
# (claim, the arm in the role of "AMF", the others): the verdicts of report_claims.claims_table.
CLAIMS = (
    (
        "centred AMF (c = 1, w = 1) top-level against centred Surprise, PPO and uncentred AMF",
        "amf_c1_w1",
        ("surprise_c1", "ppo", "amf_c0_w1"),
    ),
    (
        "centred: w = 1 (eq. 15's ensemble term) beats w = 0 (progress alone)",
        "amf_c1_w1",
        ("amf_c1_w0",),
    ),  # fmt: skip
    (
        "uncentred: w = 1 (eq. 15's ensemble term) beats w = 0 (progress alone)",
        "amf_c0_w1",
        ("amf_c0_w0",),
    ),  # fmt: skip
)
# Env steps at which α's trajectory is read (Fig. 3a: α rises to ≈ 5, holds to 0.4M steps,
# then falls monotonically to large negative values), those a run reached.
ALPHA_STEPS = (100_000, 400_000, 1_000_000, 2_000_000, 3_000_000)


class Arm:
    """One arm's run: `name` (`sweep/i` for a variant, as under runs/), its flat config and
    rows, its wall.json (a variant's is its sweep's), and whether it finished."""

    def __init__(self, runs: Path, name: str, finished: bool):
        self.name = name
        self.config, self.rows = plot_lib.load_run(runs / name)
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


def find_arms(runs: Path, env: str, budget: str) -> dict[str, Arm]:
    """The arms present for `env` at `budget`: each from its whole run, else from the run of
    the same name with `_part` (stopped part-way), else absent."""
    _, prefix, ppo = BUDGETS[budget]
    found = {}
    for key, (_, method, values) in ARMS.items():
        for suffix in ("", "_part"):
            if method is None:
                name = ppo.format(env=env) + suffix
                hit = (name, True) if plot_lib.metrics_path(runs / name) else None
            else:
                hit = _variant(runs, f"{prefix}_{env}_{method}{suffix}", values)
            if hit:
                found[key] = Arm(runs, *hit)
                break
    return found


def alpha_path(rows_by_seed: dict, steps=ALPHA_STEPS) -> str:
    """α over seeds (mean ± σ of each seed's last logged α at or before each of `steps` that
    every seed reached), and the largest mean over seeds of the iterations all seeds logged,
    with its env steps. "" where α is not logged."""
    if not any(r.get("amf/alpha") is not None for rows in rows_by_seed.values() for r in rows):
        return ""
    reach = data.reached(rows_by_seed)
    cells = []
    for at in (s for s in steps if s <= reach):
        x = [
            next((r["amf/alpha"] for r in reversed(rows) if r["env_steps"] <= at), np.nan)
            for rows in rows_by_seed.values()
        ]
        cells.append(f"{at / 1e6:g}M: {report_stats.mean_std(np.asarray(x, float), '.1f')}")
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
            ARMS[key][0],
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


def claim_rows(arms: dict[str, Arm], label: str) -> list[tuple[str, str]]:
    """(table row, verdict) per claim: report_claims.claims_table's columns and rules
    (supported: the first arm better than every other at p < 0.05; partly: than some; not
    supported: than none), at the env steps every arm of the row reached; not run where an arm
    is missing or not finished (the comparisons made so far still shown); mixed platforms where
    the arms' devices differ."""
    out = []
    for claim, first, others in CLAIMS:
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
        common, ref, cells, wins = report_claims.compare(rows, first, made, lambda k: ARMS[k][0])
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
                + f"{ARMS[first][0]} {report_stats.mean_std(ref)} | "
                + "<br>".join(cells)
                + f" | **{verdict}** |",
                verdict,
            )
        )
    return out


def answer(verdict: str) -> str:
    """The plain sentence on the first claim's verdict (does the paper's claim hold?)."""
    if verdict == "supported":
        return "yes: centred AMF is above centred Surprise, PPO and uncentred AMF (p < 0.05)"
    if verdict == "partly":
        return "partly: centred AMF is above some of centred Surprise, PPO and uncentred AMF"
    if verdict == "not supported":
        return "no: centred AMF is above none of centred Surprise, PPO and uncentred AMF"
    return f"not decided ({verdict}: the runs that would decide it are not all whole)"


def section(runs: Path, env: str, budget: str) -> str:
    """The text between `<!-- table:beyond_<env>_<budget> -->` and `<!-- /table -->`."""
    label = f"{env.capitalize()} at {BUDGETS[budget][0]}"
    arms = find_arms(runs, env, budget)
    if not set(arms) - {"ppo"}:  # PPO's run may be there from an earlier section
        return f"{label}: not run."
    table, _ = arms_table(arms)
    rows = claim_rows(arms, label)
    header = ["claim", "platform", "at env steps", "AMF", "AMF − other (95 % CI), p", "verdict"]
    claims = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    claims += [row for row, _ in rows]
    absent = [ARMS[k][0] for k in ARMS if k not in arms]
    note = f"\n\nNot run: {', '.join(absent)}." if absent else ""
    plain = (
        f"Does taking the survival reward out make the paper's claim hold ({label})? "
        f"{answer(rows[0][1])}."
    )
    return table + note + "\n\n" + "\n".join(claims) + "\n\n" + plain


def tables(runs: Path) -> dict[str, str]:
    """marker -> text, for every env and budget."""
    return {f"beyond_{env}_{b}": section(runs, env, b) for env in ENVS for b in BUDGETS}
