"""Data-parallel scaling: the same run on 1, 2, 4, ... devices of one host (issue 7).

    python benchmarks/multigpu.py                           # on a machine with several GPUs
    python benchmarks/multigpu.py --envs hopper --devices 1 2 --force-host-devices 2 \\
        --override preset=smoke total_steps=2560             # a try on a CPU

For each env and each device count D, one `python -m amf_jax.train` process trains
`method=amf`, `preset=fast` (unless overridden) with `num_devices=D`: the same global batch
(num_envs is split over the D devices), the same seeds and the same number of env steps. From
its `metrics.jsonl` it takes the steady-state rate (median of the chunks' env steps/s, all
seeds counted; compile apart), the compile time, and each seed's final return.
Written to `benchmarks/results/multigpu.json` (rewritten after each run, so a run cut short
keeps what it measured): per env and D the rate, the scaling efficiency rate_D / (D · rate_1)
and Welch's t-test of the final returns against D = 1 (the algorithm is the same, so they must
agree up to float rounding of the partitioned program).
"""

import argparse
import json
import os
import platform
import subprocess
import sys
import time
from pathlib import Path

import experiments
import numpy as np
import report
import report_data
from scipy import stats

from amf_jax import plot as plot_lib

DEFAULT = ("preset=fast", "method=amf", "num_seeds=4", "total_steps=2000000", "progress=off")


def _devices(force: int) -> tuple[str, int]:
    """The accelerator's name and how many devices a subprocess will see."""
    code = "import jax; d = jax.devices(); print(len(d)); print(d[0].device_kind)"
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, env=_env(force), check=True
    ).stdout.split("\n")
    return out[1].strip(), int(out[0])


def _env(force: int) -> dict:
    env = dict(os.environ)
    if force:
        flag = f"--xla_force_host_platform_device_count={force}"
        env["XLA_FLAGS"] = f"{env.get('XLA_FLAGS', '')} {flag}".strip()
    return env


def measure(run_dir: Path) -> dict:
    """Rate, compile time and final returns of one finished run directory."""
    _, by_seed = plot_lib.load_run(run_dir)
    seed0 = next(iter(by_seed.values()))
    rates = [r["sps"] for r in seed0]  # each chunk's rate, on each of its rows
    final = report_data.returns_at(by_seed)
    return {
        "sps": float(np.median(rates)),
        "compile_s": float(seed0[0]["compile_s"]),
        "env_steps": report_data.reached(by_seed),
        "final_return": [float(x) for x in final],
        "final_return_mean": float(np.nanmean(final)),
        "final_return_std": float(plot_lib.sample_std(final)),
    }


def compare(one: dict, many: dict, devices: int) -> dict:
    """Scaling efficiency and Welch's t-test of `many` (on `devices`) against `one`."""
    p = stats.ttest_ind(one["final_return"], many["final_return"], equal_var=False).pvalue
    return {
        "efficiency": many["sps"] / (devices * one["sps"]),
        "speedup": many["sps"] / one["sps"],
        "p_vs_one_device": None if np.isnan(p) else float(p),
    }


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--envs", nargs="*", default=["ant", "humanoid"])
    parser.add_argument("--devices", nargs="*", type=int, default=[1, 2, 4, 8])
    parser.add_argument("--override", nargs="*", default=[], help="train overrides for every run")
    parser.add_argument(
        "--force-host-devices", type=int, default=0, help="CPU only: fake N host devices"
    )
    parser.add_argument("--runs", default="runs/multigpu", help="parent of the run directories")
    parser.add_argument("--out", default=str(report.RESULTS / "multigpu.json"))
    args = parser.parse_args(argv)

    kind, available = _devices(args.force_host_devices)
    counts = [d for d in args.devices if d <= available]
    if 1 not in counts:
        print("multigpu.py: --devices must include 1 (the baseline)", file=sys.stderr)
        return 2
    skipped = sorted(set(args.devices) - set(counts))
    if skipped:
        print(f"multigpu.py: {available} device(s) here; skipping D = {skipped}", file=sys.stderr)
    overrides = experiments.merge_overrides(DEFAULT, args.override)
    record = {
        "device": kind,
        "devices_available": available,
        "forced_host_devices": args.force_host_devices or None,
        "machine": platform.node(),
        "git_commit": os.environ.get("AMF_GIT_COMMIT"),
        "overrides": overrides,
        "results": {},
    }
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    for env in args.envs:
        per_env = record["results"].setdefault(env, {})
        for d in counts:
            run_dir = Path(args.runs) / f"{env}_d{d}"
            cmd = [
                sys.executable,
                "-m",
                "amf_jax.train",
                *overrides,
                f"env={env}",
                f"num_devices={d}",
                f"run_dir={run_dir}",
            ]
            t0 = time.perf_counter()
            proc = subprocess.run(cmd, env=_env(args.force_host_devices))
            wall = time.perf_counter() - t0
            entry = {"command": " ".join(cmd[1:]), "returncode": proc.returncode, "wall_s": wall}
            if proc.returncode == 0:
                entry.update(measure(run_dir))
                if d != 1 and per_env.get("1", {}).get("returncode") == 0:
                    entry.update(compare(per_env["1"], entry, d))
            per_env[str(d)] = entry
            out.write_text(json.dumps(record, indent=2) + "\n")
            nan = float("nan")
            eff = entry.get("efficiency", 1.0 if d == 1 else nan)
            print(
                f"{env} D={d}: rc {proc.returncode}, {entry.get('sps', nan):,.0f} env steps/s, "
                f"efficiency {eff:.2f}, final {entry.get('final_return_mean', nan):.0f}",
                flush=True,
            )
    return 0


if __name__ == "__main__":
    sys.exit(main())
