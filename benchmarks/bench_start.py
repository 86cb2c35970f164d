"""Cold and warm starts of the CLI: the same command, run again and again with one fresh cache
folder (`XDG_CACHE_HOME`, so the default caches of docs/runs.md are used), each line of its
output timestamped.

    python benchmarks/bench_start.py env=hopper method=amf preset=smoke --warm 3 \\
        --out benchmarks/results/start_cpu.json

The first start is cold. Each warm start comes in two kinds, alternating: with the kept
programs (amf_jax.programs), and with their folder emptied first, so that only JAX's
persistent cache is warm (the start then traces and lowers, as before the programs were kept).
Per start: seconds from the command to "compiling:", the "compiled in" it prints, to the first
training chunk's line, and to its exit.
"""

import argparse
import json
import os
import re
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def start(args: list[str], env: dict, run_dir: Path) -> dict:
    shutil.rmtree(run_dir, ignore_errors=True)
    cmd = [sys.executable, "-m", "amf_jax.train", *args, f"run_dir={run_dir}", "progress=lines"]
    t0 = time.perf_counter()
    pipe = dict(stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    proc = subprocess.Popen(cmd, env=env, **pipe)
    out = {}
    for line in proc.stdout:
        now = time.perf_counter() - t0
        if line.startswith("compiling:"):
            out["to_compiling_s"] = now
        elif match := re.match(r"compiled in ([\d.]+)s", line):
            out["compiled_in_s"] = float(match[1])
        elif line.startswith("it ") and "to_first_chunk_s" not in out:
            out["to_first_chunk_s"] = now
    if proc.wait() != 0:
        raise SystemExit(f"{' '.join(cmd)} failed with exit code {proc.returncode}")
    out["whole_s"] = time.perf_counter() - t0
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("overrides", nargs="*", help="the run's config overrides")
    parser.add_argument("--warm", type=int, default=3, help="warm starts of each kind")
    parser.add_argument("--out", help="JSON file")
    args = parser.parse_args()
    home = Path(tempfile.mkdtemp(prefix="bench_start_"))
    env = {k: v for k, v in os.environ.items() if k not in ("JAX_COMPILATION_CACHE_DIR",)}
    env.update(XDG_CACHE_HOME=str(home / "cache"), PYTHONUNBUFFERED="1")
    env.pop("AMF_JAX_COMPILATION_CACHE", None)
    kept = home / "cache" / "amf_jax" / "jax_cache" / "amf_jax_programs"
    starts = {"cold": [start(args.overrides, env, home / "run")], "kept": [], "jax_cache_only": []}
    print("cold", starts["cold"][0], flush=True)
    for _ in range(args.warm):
        for kind in ("jax_cache_only", "kept"):
            saved = home / "saved"
            if kind == "jax_cache_only":
                shutil.rmtree(saved, ignore_errors=True)
                shutil.copytree(kept, saved)
                shutil.rmtree(kept)
            starts[kind].append(start(args.overrides, env, home / "run"))
            if kind == "jax_cache_only":  # the entries back, as the first start wrote them
                shutil.rmtree(kept, ignore_errors=True)
                shutil.copytree(saved, kept)
            print(kind, starts[kind][-1], flush=True)
    median = {
        kind: {k: statistics.median(s[k] for s in runs) for k in runs[0]}
        for kind, runs in starts.items()
    }
    result = {"overrides": args.overrides, "starts": starts, "median": median}
    print(json.dumps(median, indent=1))
    if args.out:
        Path(args.out).write_text(json.dumps(result, indent=1) + "\n")
    shutil.rmtree(home, ignore_errors=True)


if __name__ == "__main__":
    main()
