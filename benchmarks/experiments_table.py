"""The named runs of benchmarks/experiments.py: experiments, β sweeps and the CHOSEN reruns.

`EXPERIMENTS` and `SWEEPS` map each name to the overrides of its `python -m amf_jax.train`
process (a sweep's begin with "-m"); `CHOSEN` names the reruns on seeds 0-9 that take their β
from a finished sweep (`select_variant`); `overrides_of` gives any name's overrides.
"""

import json
from pathlib import Path

from amf_jax.variants import SWEEP_FILE


def merge_overrides(overrides, extra) -> list[str]:
    """`overrides` with each key that `extra` names replaced by extra's value."""
    merged = {o.split("=", 1)[0]: o for o in overrides}
    merged.update({o.split("=", 1)[0]: o for o in extra})
    return list(merged.values())


SEEDS = "num_seeds=10"
# 488 iterations of 2048 steps (1M env steps to 0.06 %); with the 40 warm-up batches that is
# 528 = 66 chunks of 8 (kept so the committed runs stay comparable; the CLI now also chunks
# budgets that log_every does not divide).
PAPER = ("preset=paper", SEEDS, "total_steps=999424", "log_every=8", "checkpoint_every=1000")

# name -> overrides. Budget: 1M env steps for every method (issue 6 allows 1M where 3M does not
# fit the device time); one checkpoint at the end only.
EXPERIMENTS: dict[str, tuple[str, ...]] = {
    # 1. The PPO core on undelayed Hopper.
    "hopper_nodelay_ppo": (*PAPER, "env=hopper", "env.delay=0", "method=ppo"),
    # 2. Fig. 2: delayed Hopper and Walker2d.
    **{
        f"{env}_{method}": (*PAPER, f"env={env}", f"method={method}")
        for env in ("hopper", "walker2d")
        for method in ("ppo", "surprise", "amf", "curiosity", "hashing", "disagreement")
    },
    # 3. Fig. 3a: alpha on delayed HalfCheetah.
    "halfcheetah_amf": (*PAPER, "env=halfcheetah", "method=amf"),
    # 4. Fig. 3b-d on delayed Walker2d: static fusions (K = 2) and K = 3 (K = 1 is `surprise`).
    **{
        f"walker2d_amf_{fusion}": (*PAPER, "env=walker2d", "method=amf", f"method.fusion={fusion}")
        for fusion in ("min", "mean", "max")
    },
    "walker2d_amf_k3": (*PAPER, "env=walker2d", "method=amf", "method.num_models=3"),
    # Diagnostics: does Table 1's beta make the intrinsic reward too large against the scaled
    # delayed reward? The same AMF run with beta / 10.
    "hopper_amf_beta0.002": (*PAPER, "env=hopper", "method=amf", "env.beta=0.002"),
}
# Issue 18, "What drives AMF's bonus": the faithful defaults (model schedule "phase",
# orthogonal init with output scale 0.01, alpha's Adam eps 1e-5 and clip 0.5) against
# surprise and PPO, all on one GPU; eq. 16's denominator held or differentiated inside J; and
# the first version's defaults on the same platform, for the side-by-side.
FIRST_VERSION = (
    "method.model.schedule=step",
    "method.model.init=glorot",
    "method.meta_eps=1e-8",
    "method.meta_clip=0",
    "method.meta_normalizer=differentiate",
)
for _env in ("hopper", "walker2d"):
    EXPERIMENTS.update(
        {
            f"{_env}_amf_faithful": (
                *PAPER,
                f"env={_env}",
                "method=amf",
                "method.meta_normalizer=differentiate",
            ),
            f"{_env}_amf_faithful_hold": (
                *PAPER,
                f"env={_env}",
                "method=amf",
                "method.meta_normalizer=hold",
            ),
            f"{_env}_amf_first_version": (*PAPER, f"env={_env}", "method=amf", *FIRST_VERSION),
            f"{_env}_surprise_faithful": (*PAPER, f"env={_env}", "method=surprise"),
            f"{_env}_ppo_gpu": (*PAPER, f"env={_env}", "method=ppo"),
        }
    )
# Issue 22, the paper's protocol with the faithful defaults: Hopper and Walker2d at their 3M
# budget (schedules over 3M), and Ant at 1M with all eight Fig. 2 methods (the module's YAML
# picks "Module 0.01" for Ant).
FIG2_METHODS = (
    "amf",
    "surprise",
    "curiosity",
    "hashing",
    "infogain",
    "module",
    "disagreement",
    "ppo",
)
# 1464 iterations of 2048 steps (3M to 0.06 %): with the warm-up, 188 chunks of 8.
PROTOCOL = merge_overrides(PAPER, ("total_steps=2998272",))
for _env in ("hopper", "walker2d"):
    EXPERIMENTS.update(
        {f"{_env}_{m}_3m": (*PROTOCOL, f"env={_env}", f"method={m}") for m in FIG2_METHODS}
    )
EXPERIMENTS.update({f"ant_{m}": (*PAPER, "env=ant", f"method={m}") for m in FIG2_METHODS})
# Point 4, the other three Fig. 2 envs at their budgets: HalfCheetah and Humanoid 1M (PAPER's
# schedules), InvertedPendulum 3M. Named by budget: `halfcheetah_amf` is an earlier 1M run made
# before the faithful defaults, kept as a diagnostic.
for _env in ("halfcheetah", "humanoid"):
    EXPERIMENTS.update(
        {f"{_env}_{m}_1m": (*PAPER, f"env={_env}", f"method={m}") for m in FIG2_METHODS}
    )
EXPERIMENTS.update(
    {
        f"inverted_pendulum_{m}_3m": (*PROTOCOL, "env=inverted_pendulum", f"method={m}")
        for m in FIG2_METHODS
    }
)
# Fig. 3d at the paper's protocol: K = 3 on HalfCheetah (K = 0, 1, 2 are `halfcheetah_ppo_1m`,
# `halfcheetah_surprise_1m` and `halfcheetah_amf_1m`).
EXPERIMENTS["halfcheetah_amf_k3_1m"] = (
    *PAPER,
    "env=halfcheetah",
    "method=amf",
    "method.num_models=3",
)
# Point 4 on the 2-core CPU: one process of ten seeds keeps about one core busy, and 1M steps of
# HalfCheetah take it 2-3 h, more than a session, while a checkpoint that holds the 1.1M replay
# (≈ 1 GB) cannot travel in git. So each of these runs also comes as two halves of five seeds,
# `NAME_seeds0-4` and `NAME_seeds5-9`, to run side by side (`--parallel 2`). Seed i of a run is
# `cfg.seed + i`, so the halves train NAME's ten seeds, and `--import` joins them into NAME
# (`experiments_import.import_runs`).
HALF = 5
_HALVED = [
    f"{env}_{m}_{budget}"
    for env, budget in (("halfcheetah", "1m"), ("humanoid", "1m"), ("inverted_pendulum", "3m"))
    for m in FIG2_METHODS
] + ["halfcheetah_amf_k3_1m"]
SEED_HALVES = {
    f"{name}_seeds{lo}-{lo + HALF - 1}": (name, lo) for name in _HALVED for lo in (0, HALF)
}
EXPERIMENTS.update(
    {
        part: tuple(merge_overrides(EXPERIMENTS[name], (f"seed={lo}", f"num_seeds={HALF}")))
        for part, (name, lo) in SEED_HALVES.items()
    }
)
# `hopper_amf` itself, run on the other platform: CPU and GPU round floats differently, so the
# seeds' trajectories part; how far apart do ten seeds land?
EXPERIMENTS["hopper_amf_cpu"] = EXPERIMENTS["hopper_amf"]

# β grids (issue 19), one sweep per method and env: every β of BETA_GRID as a variant beside the
# seeds in one program (`python -m amf_jax.train -m env.beta=...`), each variant its own run
# directory `OUT/<sweep>/<variant>/` (named in its sweep.json). Selection protocol (App. D
# tuned β per method and env): the grid runs on seeds 100-104 only; the β with the highest
# mean over those seeds of the final return (each seed's last mean of 100 episodes) is chosen
# (`select_variant`), and the chosen β alone is then run and reported on seeds 0-9 (the CHOSEN
# experiments), so no reported seed took part in the choice.
BETA_GRID = (0.2, 0.1, 0.05, 0.02, 0.01, 0.005, 0.002, 0.001)
SELECTION_SEEDS = ("seed=100", "num_seeds=5")


def _beta_sweeps(prefix: str, seeds, betas, methods, extra=()) -> dict[str, tuple[str, ...]]:
    """One sweep `<prefix>_<env>_<method>` per env (Hopper, Walker2d) and method: every β of
    `betas` a variant beside the seeds (`seeds`: the seed and num_seeds overrides), with the
    method's keys `extra` (overrides after `method=`)."""
    return {
        f"{prefix}_{env}_{method}": (
            "-m",
            *merge_overrides(PAPER, seeds),
            f"env={env}",
            f"method={method}",
            *extra,
            "env.beta=" + ",".join(str(b) for b in betas),
        )
        for env in ("hopper", "walker2d")
        for method in methods
    }


SWEEPS = _beta_sweeps(
    "beta", SELECTION_SEEDS, BETA_GRID, ("surprise", "amf", "curiosity", "hashing", "disagreement")
)
# name -> (the β sweep it takes its β from, the experiment it reruns with that β on seeds 0-9)
CHOSEN = {f"{name[5:]}_chosen_beta": (name, name[5:]) for name in SWEEPS}

# Issue 22 point 5, β sensitivity at Table 1's β x {10, 1, 0.1} (0.2, 0.02, 0.002 for Hopper
# and Walker2d, AMF and Surprise alike), as ONE program per method and env: the three β on
# seeds 0-14 (45 lanes). The choice is made on seeds 10-14 only (`select_variant(...,
# SENSITIVITY_SELECT)`) and seeds 0-9 of every β are reported, so no reported seed took part in
# the choice, as with the grids above; selection and report ride in one compiled program
# instead of two (on a GPU the lanes cost little beside the MJX step's latency).
SENSITIVITY_BETAS = (0.2, 0.02, 0.002)
SENSITIVITY_SELECT = tuple(range(10, 15))
SENSITIVITY_REPORT = tuple(range(10))
SENSITIVITY = _beta_sweeps(
    "sens", ("seed=0", "num_seeds=15"), SENSITIVITY_BETAS, ("amf", "surprise")
)
SWEEPS.update(SENSITIVITY)
# The same sweeps one β at a time (15 lanes each), for a machine that cannot run a sweep's 45
# lanes in one sitting: on the 2-core CPU a Walker2d sweep takes ≈ 2.5 h and AMF's more, and a
# session's fresh machine has lost the checkpoints of the one before. Part `<sweep>_b<β>` is
# the sweep with `env.beta=<β>` alone (`OUT/<sweep>_b<β>/0/`); `--import` puts it into
# `<sweep>/<i>/` (i: the β's place in SENSITIVITY_BETAS, the whole sweep's variant index) and
# keeps `<sweep>/sweep.json` listing all three β, those not imported yet as "not run", so that
# `select_variant` chooses only once every β is there. A part's lanes are the whole sweep's up
# to float rounding (the same seeds, β and program, batched with fewer lanes: amf_jax/sweep.py).
SENSITIVITY_PARTS = {
    f"{name}_b{beta:g}": (name, i)
    for name in SENSITIVITY
    for i, beta in enumerate(SENSITIVITY_BETAS)
}
SWEEPS.update(
    {
        part: tuple(merge_overrides(SENSITIVITY[name], (f"env.beta={SENSITIVITY_BETAS[i]:g}",)))
        for part, (name, i) in SENSITIVITY_PARTS.items()
    }
)

# Issue 52, beyond the paper: take the survival reward out of the bonus. Eq. 16's bonus has
# batch mean 1 whenever |mean f| > 1 (AMF's ensemble term keeps it there), β per step for
# staying alive; `method.center=1` subtracts the batch mean (r_int = (f − mean f) / max(|mean
# f|, 1)), `method.ensemble_weight=0` fuses the models' learning progress alone. At the 3M
# protocol on seeds 0-9 with Table 1's β, all of one env on one platform: AMF as one program
# of the 2 × 2 grid c ∈ {0, 1} × w ∈ {1, 0} (40 lanes; variants 0-3 are (c, w) = (0, 1),
# (0, 0), (1, 1), (1, 0)), Surprise as one program of c ∈ {0, 1} (20 lanes), and PPO (the
# CPU's `<env>_ppo_3m` again, on the platform of the other two: `<env>_ppo_3m_gpu`).
CENTER = {}
for _env in ("hopper", "walker2d"):
    CENTER[f"center_{_env}_amf"] = (
        "-m",
        *PROTOCOL,
        f"env={_env}",
        "method=amf",
        "method.center=0,1",
        "method.ensemble_weight=1,0",
    )
    CENTER[f"center_{_env}_surprise"] = (
        "-m",
        *PROTOCOL,
        f"env={_env}",
        "method=surprise",
        "method.center=0,1",
    )
    EXPERIMENTS[f"{_env}_ppo_3m_gpu"] = EXPERIMENTS[f"{_env}_ppo_3m"]
# The same two programs at 1M (PAPER's schedules), beside `<env>_ppo_gpu` (the 1M PPO of one
# H100): what fits where the device time does not hold the 3M programs.
CENTER.update(
    {
        name.replace("center_", "center1m_"): ("-m", *PAPER, *args[1 + len(PROTOCOL) :])
        for name, args in CENTER.items()
    }
)
SWEEPS.update(CENTER)
# c = 1 changes the behaviour (Hopper at 3M: no episode reaches the time limit), so the issue's
# second step: section 6's β grid for centred AMF (c = 1, w = 1) and centred Surprise (seeds
# 100-104, 1M, BETA_GRID; `cbeta_<env>_<method>`), and the chosen β rerun on seeds 0-9 at the 3M
# protocol (`centred_<env>_<method>_chosen_beta`), beside `center_<env>_*` and
# `<env>_ppo_3m_gpu` on their platform.
CENTER_BETA = _beta_sweeps(
    "cbeta", SELECTION_SEEDS, BETA_GRID, ("amf", "surprise"), extra=("method.center=1",)
)
SWEEPS.update(CENTER_BETA)
for _sweep in CENTER_BETA:
    _, _env, _method = _sweep.split("_")
    EXPERIMENTS[f"centred_{_env}_{_method}_3m"] = (
        *PROTOCOL,
        f"env={_env}",
        f"method={_method}",
        "method.center=1",
    )
    CHOSEN[f"centred_{_env}_{_method}_chosen_beta"] = (_sweep, f"centred_{_env}_{_method}_3m")


def select_variant(sweep_dir: Path, seeds=None) -> dict:
    """The variant of a finished β sweep with the highest mean final return over its seeds
    (only those in `seeds`, when given; ties: the first); its sweep.json record with
    `final_return` added. ValueError if a variant is not finished."""
    from amf_jax.plot import read_metrics  # here only: jax takes seconds to import

    record = json.loads((sweep_dir / SWEEP_FILE).read_text())
    best = None
    for var in record["variants"]:
        if var["status"] != "finished":
            raise ValueError(f"{sweep_dir}: variant {var['index']} is {var['status']}")
        last: dict[int, float] = {}
        for line in read_metrics(sweep_dir / var["dir"]).splitlines():
            row = json.loads(line)
            if row.get("episode_return") is not None and (seeds is None or row["seed"] in seeds):
                last[row["seed"]] = row["episode_return"]
        score = sum(last.values()) / len(last) if last else float("-inf")
        if best is None or score > best["final_return"]:
            best = {**var, "final_return": score}
    return best


def overrides_of(name: str, out: Path) -> list[str]:
    """The overrides of an experiment, a sweep, or a CHOSEN run (its β from its sweep in out)."""
    if name in CHOSEN:
        sweep, base = CHOSEN[name]
        beta = select_variant(out / sweep)["values"]["env.beta"]
        return merge_overrides(EXPERIMENTS[base], [f"env.beta={beta}"])
    return list({**EXPERIMENTS, **SWEEPS}[name])
