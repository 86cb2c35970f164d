"""The reproduction runs of benchmarks/results/REPORT.md, by name, so each one is re-runnable.

    python benchmarks/experiments.py --list
    python benchmarks/experiments.py hopper_amf hopper_ppo --parallel 2 --out runs/report
    python benchmarks/experiments.py hopper_amf --override preset=smoke num_seeds=2  # a try

Each experiment is one `python -m amf_jax.train` process (10 seeds vmapped, `preset=paper`
unless it says otherwise). `--parallel N` runs N of them at once on the one device, each with
a 1/N share of the device memory (their small kernels leave a GPU mostly idle; their wall
times then count that sharing, and `wall.json` records it). `--deadline S` stops every run
still going S seconds after the start (SIGTERM, so it checkpoints its last chunk, then SIGKILL
after `--grace` seconds) and keeps what it logged; SIGINT or SIGTERM to this process does the
same at once and starts no further runs; `--tar FILE` packs the run directories without their
checkpoints into one file, and `--import TAR_OR_DIR --out benchmarks/results/runs` brings runs
into the repository (thinned; a part of a β-sensitivity sweep, `SENSITIVITY_PARTS`, into its
whole sweep; the two halves of five seeds of a run, `SEED_HALVES`, e.g.
`halfcheetah_surprise_1m_seeds0-4` and `_seeds5-9` run with `--parallel 2`, into that run).
`--resume` continues each named run that was stopped with a checkpoint in `--out`
(`python -m amf_jax.train resume=RUN_DIR`, its log appended to), starts those with none
afresh, and skips those that finished.
Each run directory gets `wall.json`: the exact command, device, start and end times, wall
seconds, whether it finished, and how many runs shared the device; a resumed run's lists each
of its segments, and its `wall_s` is their sum.
"""

import argparse
import gzip
import json
import os
import shlex
import signal
import subprocess
import sys
import tarfile
import time
from pathlib import Path

from amf_jax.config import HOST_KEYS  # config and variants import without JAX
from amf_jax.variants import SWEEP_FILE


def _merge(overrides, extra) -> list[str]:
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
PROTOCOL = _merge(PAPER, ("total_steps=2998272",))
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
# (`_join_halves`).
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
        part: tuple(_merge(EXPERIMENTS[name], (f"seed={lo}", f"num_seeds={HALF}")))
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


def _beta_sweeps(prefix: str, seeds, betas, methods) -> dict[str, tuple[str, ...]]:
    """One sweep `<prefix>_<env>_<method>` per env (Hopper, Walker2d) and method: every β of
    `betas` a variant beside the seeds (`seeds`: the seed and num_seeds overrides)."""
    return {
        f"{prefix}_{env}_{method}": (
            "-m",
            *_merge(PAPER, seeds),
            f"env={env}",
            f"method={method}",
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
        part: tuple(_merge(SENSITIVITY[name], (f"env.beta={SENSITIVITY_BETAS[i]:g}",)))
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
        return _merge(EXPERIMENTS[base], [f"env.beta={beta}"])
    return list({**EXPERIMENTS, **SWEEPS}[name])


def _device() -> str:
    try:
        out = subprocess.run(
            ["nvidia-smi", "--query-gpu=name", "--format=csv,noheader"],
            capture_output=True,
            text=True,
            check=True,
        )
        return out.stdout.strip().splitlines()[0]
    except (OSError, subprocess.CalledProcessError, IndexError):
        return "cpu"


def _stop(proc: subprocess.Popen, grace: float) -> None:
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(timeout=grace)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


_STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)


def run(
    names,
    out: Path,
    parallel: int,
    deadline: float,
    extra: list[str],
    grace: float,
    program: tuple[str, ...] = ("-m", "amf_jax.train"),
    resume: bool = False,
):
    """Run the named experiments, `parallel` at a time, until done, the deadline, or SIGINT/
    SIGTERM to this process: those stop the runs as the deadline does (each checkpoints, gets
    its wall.json) and start no more. With `resume`, a run stopped with a checkpoint continues
    from it and a finished one is skipped (`_resumable`)."""
    received: list[int] = []
    handlers = {s: signal.signal(s, lambda n, _: received.append(n)) for s in _STOP_SIGNALS}
    try:
        _run(names, out, parallel, deadline, extra, grace, program, received, resume)
    finally:
        for sig, handler in handlers.items():
            signal.signal(sig, handler)


def _resumable(run_dir: Path) -> tuple[str, dict]:
    """("finished" | "resume" | "fresh", the run's wall.json or {}): a run resumes when it
    has a complete checkpoint, the one `amf_jax.train resume=` would restore (a sweep: when
    one of its variants' directories has one), and its wall.json, if any (a killed
    orchestrator leaves none), does not say it finished. Without a checkpoint it starts
    afresh, as `resume=` would, and its wall.json then lists no segment of the lost start."""
    from amf_jax import checkpoint  # only with --resume: jax and orbax take seconds to import

    wall = run_dir / "wall.json"
    record = json.loads(wall.read_text()) if wall.exists() else {}
    if record.get("finished"):
        return "finished", record
    dirs = [run_dir]
    sweep = run_dir / SWEEP_FILE
    if sweep.exists():  # a sweep: `resume=` continues its programs from their variants' dirs
        dirs = [run_dir / var["dir"] for var in json.loads(sweep.read_text())["variants"]]
    has = any(checkpoint.latest_step(d) is not None for d in dirs)
    return ("resume" if has else "fresh"), record


def _run(names, out, parallel, deadline, extra, grace, program, received, resume=False):
    start = time.time()
    device = _device()
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    if parallel > 1:
        env["XLA_PYTHON_CLIENT_MEM_FRACTION"] = f"{0.9 / parallel:.3f}"
    queue = list(names)
    running: dict[str, tuple[subprocess.Popen, float, dict, object]] = {}
    # name -> (wall.json of the segments before this one, the SEGMENT_MARK a killed
    # orchestrator left or None)
    earlier: dict[str, tuple[dict, dict | None]] = {}
    while queue or running:
        while queue and len(running) < parallel:
            name = queue.pop(0)
            run_dir = out / name
            state, previous = _resumable(run_dir) if resume else ("fresh", {})
            if state == "finished":
                print(f"[{time.time() - start:6.0f} s] skip  {name}: finished", flush=True)
                continue
            # --resume restarts a run without a checkpoint afresh: what it wrote is replaced.
            restart = ["overwrite=true"] if resume and run_dir.exists() else []
            run_dir.mkdir(parents=True, exist_ok=True)
            if state == "resume":
                mark = run_dir / SEGMENT_MARK  # left by a segment killed before wall.json
                earlier[name] = (previous, json.loads(mark.read_text()) if mark.exists() else None)
                overrides = [f"resume={run_dir}", "progress=lines", *extra]
            else:
                overrides = _merge(
                    overrides_of(name, out),
                    [f"run_dir={run_dir}", "progress=lines", *restart, *extra],
                )
            cmd = [sys.executable, *program, *overrides]
            log = open(run_dir / "log.txt", "a" if state == "resume" else "w")
            print(f"[{time.time() - start:6.0f} s] start {name}: {shlex.join(cmd)}", flush=True)
            proc = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, env=env)
            t0 = time.time()
            head = {  # this segment's fields known at its start (wall.json's and the mark's)
                "command": "python " + shlex.join(cmd[1:]),
                "device": device,
                "started": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime(t0)),
                "parallel": parallel,
            }
            running[name] = (proc, t0, head, log)
            mark = {**head, "returncode": None, "wall_s": None}
            (run_dir / SEGMENT_MARK).write_text(json.dumps(mark, indent=2))
        time.sleep(1.0)
        over = bool(received) or bool(deadline and time.time() - start > deadline)
        for name, (proc, t0, head, log) in list(running.items()):
            if over:
                _stop(proc, grace)
            if proc.poll() is None:
                continue
            t1 = time.time()
            log.close()
            record = {
                "name": name,
                "command": head["command"],
                "device": head["device"],
                "returncode": proc.returncode,
                "finished": proc.returncode == 0,
                "wall_s": round(t1 - t0, 1),
                "started": head["started"],
                "parallel": head["parallel"],
                "stopped_at_deadline": over and not received,
                "stopped_by_signal": signal.Signals(received[0]).name if received else None,
            }
            if name in earlier:
                previous, lost = earlier.pop(name)
                record = _with_segments(previous, record, lost)
            (out / name / "wall.json").write_text(json.dumps(record, indent=2))
            (out / name / SEGMENT_MARK).unlink(missing_ok=True)
            print(
                f"[{t1 - start:6.0f} s] done  {name}: rc {proc.returncode}, {t1 - t0:.0f} s",
                flush=True,
            )
            del running[name]
        if over:
            queue.clear()


_SEGMENT = ("command", "device", "returncode", "wall_s", "started", "parallel")
# Written into a run's directory when a segment starts and removed once its wall.json is
# written: one left behind is a segment whose orchestrator was killed (SIGKILL, the machine
# taken back), so a resumed run still lists it, with unknown wall time.
SEGMENT_MARK = "segment.json"


def _with_segments(previous: dict, record: dict, lost: dict | None = None) -> dict:
    """The wall.json of a resumed run: this segment's record, with `segments` listing every
    segment (the earlier ones first; one that left no wall.json, its orchestrator killed,
    is listed with unknown wall time: from its SEGMENT_MARK `lost` when there is one, else
    as a segment of which nothing is known), `wall_s` the sum of the known ones and `started`
    the first one's start."""
    if previous.get("segments"):
        segments = previous["segments"]
    elif previous or lost is None:
        segments = [{k: previous.get(k) for k in _SEGMENT}]
    else:
        segments = []
    if lost is not None:
        segments = [*segments, {k: lost.get(k) for k in _SEGMENT}]
    segments = [*segments, {k: record[k] for k in _SEGMENT}]
    known = [s["wall_s"] for s in segments if s["wall_s"] is not None]
    return {
        **record,
        "command": segments[0]["command"] or record["command"],
        "started": segments[0]["started"] or record["started"],
        "wall_s": round(sum(known), 1),
        "wall_s_complete": len(known) == len(segments),
        "segments": segments,
    }


def pack(out: Path, tar_path: Path) -> None:
    """The run directories under `out`, checkpoints left out, in one tar.gz."""

    def keep(info: tarfile.TarInfo):
        return None if "/checkpoints" in info.name or info.name.endswith("checkpoints") else info

    with tarfile.open(tar_path, "w:gz") as tar:
        tar.add(out, arcname=out.name, filter=keep)


IMPORTED = ("config.yaml", "wall.json", "run_info.json", "metrics.jsonl")
METRICS_GZ = "metrics.jsonl.gz"  # amf_jax.plot.METRICS_GZ (not imported: jax takes seconds)


def _thin(text: str, every: int) -> str:
    """metrics.jsonl with each seed's rows thinned to every `every`-th iteration, its first and
    last rows always kept."""
    rows = [json.loads(line) for line in text.splitlines() if line.strip()]
    first, last = {}, {}
    for i, row in enumerate(rows):
        first.setdefault(row.get("seed", 0), i)
        last[row.get("seed", 0)] = i
    ends = {*first.values(), *last.values()}
    rows = [r for i, r in enumerate(rows) if i in ends or r["iteration"] % every == 0]
    return "".join(json.dumps(r) + "\n" for r in rows)


def _dir_files(run_dir: Path):
    """(file name, text) of the files to import from one run directory: those of IMPORTED,
    and an imported run's `metrics.jsonl.gz` as its metrics.jsonl where there is no plain one
    (`_thin` keeps every row it kept before, so importing an imported run changes nothing)."""
    for name in IMPORTED:
        path = run_dir / name
        if path.is_file():
            yield name, path.read_text()
        elif name == "metrics.jsonl" and (run_dir / METRICS_GZ).is_file():
            yield name, gzip.decompress((run_dir / METRICS_GZ).read_bytes()).decode()


def _sweep_ended(sweep_dir: Path) -> bool:
    """Whether a sweep's directory is one to import: it has ended (its wall.json, written when
    its program stops), or it was imported before (a sweep.json and gzipped variant metrics;
    one imported from its parts has no wall.json of its own, only its variants do)."""
    if (sweep_dir / "wall.json").exists():
        return True
    return (sweep_dir / SWEEP_FILE).exists() and any(sweep_dir.glob(f"*/{METRICS_GZ}"))


def _run_files(source: Path):
    """(run name, file name, text) of the files to import: from a tar made by `pack`
    (`parent/run/file`), or from a directory of run directories (`source/run/file`), there
    only runs that have ended (with a `wall.json`), not those still going, and the sweeps
    `_sweep_ended` lets through; a run directory itself (one that holds a `wall.json` and a
    `metrics.jsonl` or, imported before, a `metrics.jsonl.gz`) is imported as that run."""
    has_metrics = any((source / name).exists() for name in ("metrics.jsonl", METRICS_GZ))
    if source.is_dir() and (source / "wall.json").exists() and has_metrics:
        for name, text in _dir_files(source):
            yield source.name, name, text
        return
    if source.is_dir():
        for run_dir in sorted(p.parent for p in source.glob("*/wall.json")):
            for name, text in _dir_files(run_dir):
                yield run_dir.name, name, text
        # A sweep's variants, `source/sweep/<i>/file`, once the sweep has ended.
        for variant in sorted(p for p in source.glob("*/*") if p.is_dir()):
            if _sweep_ended(variant.parent):
                for name, text in _dir_files(variant):
                    yield f"{variant.parent.name}/{variant.name}", name, text
        for path in sorted(source.glob(f"*/{SWEEP_FILE}")):
            if _sweep_ended(path.parent):
                yield path.parent.name, path.name, path.read_text()
        return
    with tarfile.open(source) as tar:
        for member in tar.getmembers():
            parts = Path(member.name).parts
            name = parts[-1] if member.isfile() else ""
            if len(parts) == 3 and (name in IMPORTED or name == SWEEP_FILE):
                yield parts[1], name, tar.extractfile(member).read().decode()
            elif len(parts) == 4 and name in IMPORTED:  # a sweep's variant
                yield f"{parts[1]}/{parts[2]}", name, tar.extractfile(member).read().decode()


def _part_sweep_record(name: str) -> dict:
    """The sweep.json of SENSITIVITY sweep `name` before any of its parts is imported: its
    three β as variants 0-2 of one program, each "not run"."""
    return {
        "argv": [o for o in SENSITIVITY[name] if o != "-m"],
        "swept": ["env.beta"],
        "programs": [{"keys": {}, "variants": list(range(len(SENSITIVITY_BETAS)))}],
        "variants": [
            {
                "index": i,
                "dir": str(i),
                "program": 0,
                "overrides": {"env.beta": f"{beta:g}"},
                "values": {"env.beta": beta},
                "status": "not run",
            }
            for i, beta in enumerate(SENSITIVITY_BETAS)
        ],
        "parts": {},
    }


_VARIANT_KEYS = ("index", "dir", "program", "overrides", "values")  # a variant's place and β


def _merge_part(record: dict, part: str, text: str) -> None:
    """Put part `part`'s one variant into `record` (the whole sweep's sweep.json, in place) at
    its β's place (its status and the other keys a run writes; the place and β from the whole
    sweep's template: a one-β program has no swept axis, so its own record names no β).
    ValueError for a part that is not the one-β program its name says, or a `record` of a whole
    sweep."""
    sweep, i = SENSITIVITY_PARTS[part]
    got = json.loads(text)
    betas = [a.partition("=")[2] for a in got.get("argv", []) if a.startswith("env.beta=")]
    if len(got.get("variants", [])) != 1 or betas[-1:] != [f"{SENSITIVITY_BETAS[i]:g}"]:
        raise ValueError(f"{part}: not the one-β sweep env.beta={SENSITIVITY_BETAS[i]:g}")
    if "parts" not in record:
        raise ValueError(f"{sweep} was imported as one whole sweep; import its parts elsewhere")
    template = _part_sweep_record(sweep)["variants"][i]
    record["variants"][i] = {**got["variants"][0], **{k: template[k] for k in _VARIANT_KEYS}}
    parts = {**record["parts"], str(i): {"name": part, "argv": got["argv"]}}
    record["parts"] = dict(sorted(parts.items(), key=lambda item: int(item[0])))


def _route_parts(files: list, dest: Path) -> list:
    """The files to import with those of SENSITIVITY_PARTS runs moved into their whole sweep:
    a part's variant files into `<sweep>/<i>/`, its wall.json beside them, its sweep.json
    merged into `<sweep>/sweep.json` (the one in `dest`, else a fresh `_part_sweep_record`).
    Every check comes first (ValueError: a malformed part, parts and a whole sweep of one
    name), so nothing is written for a bad import."""
    records: dict[str, dict] = {}

    def record(sweep: str) -> dict:
        if sweep not in records:
            path = dest / sweep / SWEEP_FILE
            records[sweep] = (
                json.loads(path.read_text()) if path.exists() else _part_sweep_record(sweep)
            )
        return records[sweep]

    whole = {run: text for run, name, text in files if name == SWEEP_FILE and run in SENSITIVITY}
    for run, name, text in files:
        if name == SWEEP_FILE and run in SENSITIVITY_PARTS:
            sweep = SENSITIVITY_PARTS[run][0]
            if sweep in whole:
                raise ValueError(f"{sweep} and its part {run} in one import; import one of them")
            _merge_part(record(sweep), run, text)
    parted = {run.partition("/")[0] for run, _, _ in files} & set(SENSITIVITY_PARTS)
    if missing := sorted(parted - {run for run, name, _ in files if name == SWEEP_FILE}):
        raise ValueError(f"{missing[0]}: a part without its {SWEEP_FILE}")
    for sweep, text in whole.items():  # a whole sweep over one made of parts (not itself)
        path = dest / sweep / SWEEP_FILE
        if path.exists() and "parts" in json.loads(path.read_text()) and path.read_text() != text:
            raise ValueError(f"{sweep} in {dest} was made of parts; import the whole one elsewhere")
    routed = []
    for run, name, text in files:
        top = run.partition("/")[0]
        if top not in SENSITIVITY_PARTS:
            routed.append((run, name, text))
        elif name != SWEEP_FILE:  # `part/0/file`, or the part's own wall.json
            sweep, i = SENSITIVITY_PARTS[top]
            routed.append((f"{sweep}/{i}", name, text))
    routed += [
        (sweep, SWEEP_FILE, json.dumps(rec, indent=1) + "\n") for sweep, rec in records.items()
    ]
    return routed


def _join_halves(files: list) -> list:
    """The files to import with each pair of SEED_HALVES runs joined into their whole run:
    both halves' metrics rows (each row names its seed), the config of ten seeds from the
    first seed on, run_info's starts of both, and a wall.json of the two halves side by side
    (wall time the longer one's, `halves` both records). ValueError where a half comes without
    its other half or the two differ in more than their seeds and host-loop keys (`HOST_KEYS`:
    checkpoint_every and the like; the first half's are kept)."""
    import yaml  # here only: a dependency of the trainer's config, not of this script

    by_whole: dict[str, dict[int, dict[str, str]]] = {}
    kept = []
    for run, name, text in files:
        if run in SEED_HALVES:
            whole, lo = SEED_HALVES[run]
            by_whole.setdefault(whole, {}).setdefault(lo, {})[name] = text
        else:
            kept.append((run, name, text))
    for whole, halves in sorted(by_whole.items()):
        parts = [p for p, (w, _) in SEED_HALVES.items() if w == whole]
        if len(halves) != len(parts):
            raise ValueError(f"{whole}: both halves ({', '.join(parts)}) go in one import")
        (lo, a), (_, b) = sorted(halves.items())
        for need in ("config.yaml", "wall.json", "metrics.jsonl"):
            if need not in a or need not in b:
                raise ValueError(f"{whole}: a half without its {need}")

        ca, cb = yaml.safe_load(a["config.yaml"]), yaml.safe_load(b["config.yaml"])
        differ = sorted(
            k for k in {*ca, *cb} - {"seed", "num_seeds", *HOST_KEYS} if ca.get(k) != cb.get(k)
        )
        if differ or cb["seed"] != ca["seed"] + ca["num_seeds"]:
            raise ValueError(f"{whole}: the halves differ in {differ or ['seed']}")
        config = {**ca, "num_seeds": ca["num_seeds"] + cb["num_seeds"]}
        config["run_dir"] = str(Path(str(ca.get("run_dir", whole))).parent / whole)
        wa, wb = json.loads(a["wall.json"]), json.loads(b["wall.json"])
        devices = sorted({str(w.get("device", "?")) for w in (wa, wb)})
        wall = {
            "name": whole,
            "device": " / ".join(devices),
            "finished": bool(wa.get("finished")) and bool(wb.get("finished")),
            "parallel": max(wa.get("parallel", 1), wb.get("parallel", 1)),
            "halves": [wa, wb],
        }
        if "wall_s" in wa and "wall_s" in wb:
            wall["wall_s"] = max(wa["wall_s"], wb["wall_s"])
        if wa.get("wall_s_complete") is False or wb.get("wall_s_complete") is False:
            wall["wall_s_complete"] = False
        joined = {
            "config.yaml": yaml.safe_dump(config, sort_keys=False),
            "wall.json": json.dumps(wall, indent=2) + "\n",
            "metrics.jsonl": a["metrics.jsonl"].rstrip("\n") + "\n" + b["metrics.jsonl"],
        }
        if "run_info.json" in a and "run_info.json" in b:
            starts = [json.loads(h["run_info.json"]).get("starts", []) for h in (a, b)]
            joined["run_info.json"] = json.dumps({"starts": starts[0] + starts[1]}, indent=1) + "\n"
        kept += [(whole, name, text) for name, text in joined.items()]
    return kept


def import_runs(source: Path, dest: Path, every: int) -> list[Path]:
    """Copy runs into `dest` from a tar of `pack` or a directory of run directories (a run
    made on this machine): config.yaml, wall.json, run_info.json, and metrics.jsonl thinned
    by `_thin` and stored gzipped as metrics.jsonl.gz (no timestamp in the header, so the same
    rows give the same bytes); checkpoints, TensorBoard events and logs stay out of the
    repository. A part of a β-sensitivity sweep (SENSITIVITY_PARTS) goes into its whole sweep
    (`_route_parts`; ValueError, nothing written, for a bad one), the two SEED_HALVES of a run
    into that run (`_join_halves`, likewise)."""
    done = []
    for run, name, text in _route_parts(_join_halves(list(_run_files(source))), dest):
        run_dir = dest / run
        run_dir.mkdir(parents=True, exist_ok=True)
        if name == "metrics.jsonl":
            data = _thin(text, every).encode()
            (run_dir / METRICS_GZ).write_bytes(gzip.compress(data, compresslevel=9, mtime=0))
            (run_dir / name).unlink(missing_ok=True)  # an earlier, uncompressed import
            done.append(run_dir)
            continue
        (run_dir / name).write_text(text)
    return done


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("names", nargs="*", help="experiments to run (see --list)")
    parser.add_argument("--list", action="store_true", help="print each experiment's overrides")
    parser.add_argument("--out", default="runs/report", help="parent of the run directories")
    parser.add_argument("--parallel", type=int, default=1, help="runs at once on the device")
    parser.add_argument("--deadline", type=float, default=0, help="seconds; 0: none")
    parser.add_argument(
        "--deadline-at",
        type=float,
        default=0,
        help="unix time; stop runs then (with --deadline: the earlier)",
    )
    parser.add_argument("--grace", type=float, default=20, help="seconds after SIGTERM")
    parser.add_argument(
        "--override", nargs="*", default=[], help="overrides for every run (replace the same keys)"
    )
    parser.add_argument("--tar", default="", help="pack the run directories into this file")
    parser.add_argument(
        "--import",
        dest="source",
        default="",
        help="copy runs, thinned, into --out from a --tar file, a run directory or a directory "
        "of run directories",
    )
    parser.add_argument("--thin", type=int, default=8, help="--import: keep every N-th row")
    parser.add_argument(
        "--resume",
        action="store_true",
        help="continue runs in --out stopped with a checkpoint; skip finished ones",
    )
    args = parser.parse_args(argv)
    if args.source:
        source = Path(args.source)
        if not source.exists():
            print(f"experiments: --import {source}: no such path", file=sys.stderr)
            return 2
        try:
            imported = import_runs(source, Path(args.out), args.thin)
        except ValueError as err:
            print(f"experiments: --import {source}: {err}", file=sys.stderr)
            return 2
        for run_dir in imported:
            print(run_dir)
        if not imported:
            print(
                f"experiments: --import {source}: no finished run found (a run directory "
                "with metrics.jsonl and wall.json, a directory of them, or a --tar file)",
                file=sys.stderr,
            )
            return 2
        return 0
    if args.list:
        for name, overrides in {**EXPERIMENTS, **SWEEPS}.items():
            print(f"{name:30s} {' '.join(overrides)}")
        for name, (sweep, base) in CHOSEN.items():
            print(f"{name:30s} {base}'s overrides with the env.beta that {sweep} selects")
        return 0
    known = {**EXPERIMENTS, **SWEEPS, **CHOSEN}
    unknown = [n for n in args.names if n not in known]
    if unknown:
        print(f"experiments: unknown {unknown}; choose from {list(known)}", file=sys.stderr)
        return 2
    out = Path(args.out)
    deadline = args.deadline
    if args.deadline_at:
        left = max(1.0, args.deadline_at - time.time())
        deadline = min(deadline, left) if deadline else left
    run(
        args.names,
        out,
        max(1, args.parallel),
        deadline,
        args.override,
        args.grace,
        resume=args.resume,
    )
    if args.tar:
        pack(out, Path(args.tar))
    return 0


if __name__ == "__main__":
    sys.exit(main())
