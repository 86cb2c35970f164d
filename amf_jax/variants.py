"""A sweep's variants on disk: their directory names, where they are, and the closing summary.

Variant i's directory is named by its overrides, `key=value` joined by `+` in the order of the
command line (`env.beta=0.02`, `method=amf+env.beta=0.02`), characters outside
`[A-Za-z0-9._-]` of a value replaced by `_`; a name that is not unique or longer than
`MAX_NAME` gets `_<i>` appended, and the one variant of a sweep without axes is `0`. The
names are kept in `sweep.json` (`"dir"`), which readers go by (older sweeps have `0/`, `1/`).
No JAX here: `amf_jax.plot` reads sweeps with it.
"""

import json
import math
import re
from pathlib import Path

SWEEP_FILE = "sweep.json"
JOIN = "+"
MAX_NAME = 120


def _part(key: str, value: str) -> str:
    key = re.sub(r"[^A-Za-z0-9._]+", "_", key.lstrip("+"))
    value = re.sub(r"[^A-Za-z0-9._-]+", "_", str(value)).strip("_") or "_"
    return f"{key}={value}"


def dir_names(overrides: list[dict]) -> list[str]:
    """The directory name of each variant from its overrides {key: value as given}."""
    names = [JOIN.join(_part(*kv) for kv in o.items()) or str(i) for i, o in enumerate(overrides)]
    clash = {n for n in names if names.count(n) > 1 or len(n) > MAX_NAME}
    names = [f"{n[:MAX_NAME]}_{i}" if n in clash else n for i, n in enumerate(names)]
    return [n if names.count(n) == 1 else str(i) for i, n in enumerate(names)]


def read(sweep_dir: Path) -> dict | None:
    """`sweep_dir/sweep.json` as a dict, or None when `sweep_dir` is not a sweep."""
    path = Path(sweep_dir) / SWEEP_FILE
    return json.loads(path.read_text()) if path.is_file() else None


def write(sweep_dir: Path, record: dict) -> None:
    """`sweep_dir/sweep.json` written whole, then renamed into place."""
    tmp = Path(sweep_dir) / (SWEEP_FILE + ".tmp")
    tmp.write_text(json.dumps(record, indent=1) + "\n")
    tmp.replace(Path(sweep_dir) / SWEEP_FILE)


def variant_dirs(sweep_dir: Path) -> list[Path]:
    """The variants' run directories of a sweep, in the order of its sweep.json."""
    record = read(sweep_dir) or {"variants": []}
    return [Path(sweep_dir) / v["dir"] for v in record["variants"]]


def final_returns(run_dir: Path) -> dict[int, float | None]:
    """{seed: the episode_return of its last row} of a run's metrics.jsonl (None: no episode
    ended, or no rows)."""
    path = Path(run_dir) / "metrics.jsonl"
    out: dict[int, float | None] = {}
    for line in path.read_text().splitlines() if path.is_file() else []:
        try:
            row = json.loads(line)
        except json.JSONDecodeError:  # a line cut short by a kill
            continue
        out[int(row.get("seed", 0))] = row.get("episode_return")
    return out


def _mean_sd(values: list[float]) -> str:
    if not values:
        return "-"
    mean = sum(values) / len(values)
    if len(values) == 1:
        return f"{mean:.1f}"
    sd = math.sqrt(sum((v - mean) ** 2 for v in values) / (len(values) - 1))
    return f"{mean:.1f} ± {sd:.1f}"


def summary(sweep_dir: Path, variants: list[dict], seeds: list[int]) -> list[str]:
    """The lines that end a sweep: where it is, then one per variant (sweep.json's records):
    its directory (its overrides), seeds, final return (the last row's episode_return of each
    seed, mean ± sample σ over seeds) and, unless finished, its status."""
    seeds_text = f"seed {seeds[0]}" if len(seeds) == 1 else f"seeds {seeds[0]}-{seeds[-1]}"
    width = max((len(v["dir"]) for v in variants), default=0)
    lines = [
        f"amf_jax.train: sweep {sweep_dir} ended, {len(variants)} variant(s); plot them with "
        f"`python -m amf_jax.plot {sweep_dir}`"
    ]
    for var in variants:
        got = final_returns(Path(sweep_dir) / var["dir"])
        values = [r for s, r in got.items() if s in seeds and r is not None]
        status = "" if var["status"] == "finished" else f"  ({var['status']})"
        lines.append(
            f"  {var['dir']:<{width}}  {seeds_text}  final return {_mean_sd(values)}{status}"
        )
    return lines
