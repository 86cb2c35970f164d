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

The runs are named in experiments_table.py, run by experiments_run.py and brought into the
repository by experiments_import.py; the names other scripts and the tests use are reachable
here as `experiments.NAME`.
"""

import argparse
import sys
import time
from pathlib import Path

from experiments_import import import_runs, pack
from experiments_run import SEGMENT_MARK, run
from experiments_table import (
    BETA_GRID,
    CHOSEN,
    EXPERIMENTS,
    FIG2_METHODS,
    SEED_HALVES,
    SENSITIVITY,
    SENSITIVITY_BETAS,
    SENSITIVITY_PARTS,
    SENSITIVITY_REPORT,
    SENSITIVITY_SELECT,
    SWEEPS,
    merge_overrides,
    select_variant,
)

from amf_jax.variants import SWEEP_FILE

__all__ = [
    "BETA_GRID",
    "CHOSEN",
    "EXPERIMENTS",
    "FIG2_METHODS",
    "SEED_HALVES",
    "SEGMENT_MARK",
    "SENSITIVITY",
    "SENSITIVITY_BETAS",
    "SENSITIVITY_PARTS",
    "SENSITIVITY_REPORT",
    "SENSITIVITY_SELECT",
    "SWEEPS",
    "SWEEP_FILE",
    "import_runs",
    "main",
    "merge_overrides",
    "pack",
    "run",
    "select_variant",
]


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
