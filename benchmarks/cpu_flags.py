"""Do amf_jax's default XLA:CPU flags (amf_jax.CPU_XLA_FLAGS) change results, and how fast are they?

    python benchmarks/cpu_flags.py --out benchmarks/results/cpu_flags.json
    python benchmarks/cpu_flags.py --without=--xla_cpu_experimental_ynn_fusion_type=-reduce \
        --out benchmarks/results/cpu_flags_ynn.json

Trains the same short run twice at once, in two processes, each pinned to its own core
(`taskset`, where there are two cores; otherwise one after the other): once with amf_jax's
defaults and once without them (`AMF_JAX_XLA_DEFAULTS=0`: XLA's own settings), or with
`--without FLAG` once without that one flag (the others set). Then every logged
value of every row is compared (all but the timings `sps` and `compile_s`), and the median env
steps/s (all seeds) of the rows after the first three (compile and warm-up left out) are
set side by side.
Default run: Hopper AMF at the paper's sizes (1.1M replay per seed), 2 seeds, 26 iterations.
"""

import argparse
import json
import math
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

TIMINGS = ("sps", "compile_s")


def _rows(run_dir: Path) -> list[dict]:
    return [json.loads(line) for line in (run_dir / "metrics.jsonl").read_text().splitlines()]


def _same(a, b) -> bool:
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b):
        return True
    return a == b


def differing(rows_a: list[dict], rows_b: list[dict]) -> list[str]:
    """'row i: key' for each logged value that differs (timings left out), and a length
    mismatch."""
    out = [f"rows: {len(rows_a)} != {len(rows_b)}"] if len(rows_a) != len(rows_b) else []
    for i, (a, b) in enumerate(zip(rows_a, rows_b, strict=False)):
        keys = (set(a) | set(b)) - set(TIMINGS)
        out += [f"row {i}: {k}" for k in sorted(keys) if not _same(a.get(k), b.get(k))]
    return out


def largest_relative_difference(row_a: dict, row_b: dict) -> float:
    """max |a - b| / max(|a|, |b|) over one row's float values (timings left out)."""
    pairs = [(row_a[k], row_b.get(k)) for k in set(row_a) - set(TIMINGS)]
    floats = [(a, b) for a, b in pairs if isinstance(a, float) and isinstance(b, float)]
    return max(
        (abs(a - b) / max(abs(a), abs(b)) for a, b in floats if not _same(a, b)), default=0.0
    )


def _sps(rows: list[dict], skip: int) -> float:
    first_seed = rows[0].get("seed", 0)
    sps = [r["sps"] for r in rows if r.get("sps") and r.get("seed", 0) == first_seed]
    return statistics.median(sps[skip:] or sps)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--override",
        nargs="*",
        default=[
            "preset=paper",
            "env=hopper",
            "method=amf",
            "num_seeds=2",
            "warmup_batches=2",
            "total_steps=53248",
        ],
    )
    parser.add_argument("--skip", type=int, default=3, help="rows left out of the sps median")
    parser.add_argument("--without", default="", help="one of amf_jax.CPU_XLA_FLAGS")
    parser.add_argument("--out", default="")
    args = parser.parse_args(argv)
    import amf_jax  # CPU_XLA_FLAGS; sets nothing for the children below

    if args.without and args.without not in amf_jax.CPU_XLA_FLAGS:
        parser.error(f"--without: one of {', '.join(amf_jax.CPU_XLA_FLAGS)}")
    others = " ".join(f for f in amf_jax.CPU_XLA_FLAGS if f != args.without)
    tmp = Path(tempfile.mkdtemp(prefix="cpu_flags_"))
    pin = shutil.which("taskset") and (os.cpu_count() or 1) >= 2
    without = {"AMF_JAX_XLA_DEFAULTS": "0", **({"XLA_FLAGS": others} if args.without else {})}
    other = "without_flag" if args.without else "xla_default"
    settings = {"amf_jax_default": {}, other: without}
    procs = {}
    for core, (name, extra) in enumerate(settings.items()):
        env = {**os.environ}
        env.pop("XLA_FLAGS", None)  # both start from no flags: the difference is amf_jax's
        env.update(extra)
        cmd = [sys.executable, "-m", "amf_jax.train", *args.override, "log_every=1"]
        cmd += ["checkpoint_every=100000", "progress=off", f"run_dir={tmp / name}"]
        cmd = ["taskset", "-c", str(core), *cmd] if pin else cmd
        procs[name] = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL)
        if not pin:
            procs[name].wait()
    if any(p.wait() for p in procs.values()):
        print({n: p.returncode for n, p in procs.items()}, file=sys.stderr)
        return 1
    rows = {name: _rows(tmp / name) for name in settings}
    diff = differing(rows["amf_jax_default"], rows[other])
    sps = {name: _sps(r, args.skip) for name, r in rows.items()}
    record = {
        "command": "python " + " ".join([sys.argv[0], *(argv or sys.argv[1:])]),
        "flags": list(amf_jax.CPU_XLA_FLAGS),
        "without": args.without or "all of them",
        "overrides": args.override,
        "pinned_one_core_each": bool(pin),
        "rows": len(rows["amf_jax_default"]),
        "differing_values": len(diff),
        "first_differences": diff[:10],
        "largest_relative_difference": {
            "first_row": largest_relative_difference(rows["amf_jax_default"][0], rows[other][0]),
            "last_row": largest_relative_difference(rows["amf_jax_default"][-1], rows[other][-1]),
        },
        "median_env_steps_per_s": sps,
        "speedup": sps["amf_jax_default"] / sps[other],
    }
    print(json.dumps(record, indent=1))
    if args.out:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(json.dumps(record, indent=1) + "\n")
    shutil.rmtree(tmp, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
