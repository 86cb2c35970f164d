"""What REPORT.md reads off a committed run: its rows (per seed, from `amf_jax.plot.load_run`)
and its wall.json (devices, segments, wall time).

A run's rows are `rows_by_seed`: seed -> the rows that seed logged, in order.
"""

import json
from pathlib import Path

import numpy as np


def returns_at(rows_by_seed: dict, steps: int | None = None) -> np.ndarray:
    """Each seed's last logged `episode_return` (the mean of its last 100 episodes) at or
    before `steps` env steps (None: its last row). -> [seeds]"""
    out = []
    for rows in rows_by_seed.values():
        logged = [
            r
            for r in rows
            if r.get("episode_return") is not None and (steps is None or r["env_steps"] <= steps)
        ]
        out.append(logged[-1]["episode_return"] if logged else np.nan)
    return np.asarray(out, dtype=float)


def reached(rows_by_seed: dict) -> int:
    """The env steps every seed of the run reached."""
    return int(min(rows[-1]["env_steps"] for rows in rows_by_seed.values()))


def last(rows_by_seed: dict, key: str) -> np.ndarray:
    """Each seed's last logged value of `key` (NaN where it has none). -> [seeds]"""
    return np.asarray(
        [
            next((r[key] for r in reversed(rows) if r.get(key) is not None), np.nan)
            for rows in rows_by_seed.values()
        ],
        dtype=float,
    )


def last_list(rows_by_seed: dict, key: str) -> np.ndarray | None:
    """Each seed's last logged list value of `key`, [seeds, K]; None if no seed logs it."""
    found = [
        next((r[key] for r in reversed(rows) if r.get(key)), None) for rows in rows_by_seed.values()
    ]
    found = [v for v in found if v is not None]
    return np.asarray(found, dtype=float) if found else None


def method_label(config: dict) -> str:
    """The method, with the fusion and K where an amf variant differs from fusion=alpha, K=2."""
    name = config.get("method.name", "?")
    if name != "amf":
        return name
    extra = [f"fusion={config['method.fusion']}"] if config["method.fusion"] != "alpha" else []
    extra += [f"K={config['method.num_models']}"] if config["method.num_models"] != 2 else []
    return f"amf ({', '.join(extra)})" if extra else "amf"


def read_wall(run_dir: Path) -> dict:
    """wall.json; without one (a command cut at its time limit), the devices of run_info.json."""
    path = run_dir / "wall.json"
    if path.exists():
        return json.loads(path.read_text())
    info = run_dir / "run_info.json"
    if info.exists():
        starts = json.loads(info.read_text()).get("starts", [])
        found = {d for s in starts for d in s.get("devices", [])}
        return {"device": "/".join(sorted(found)) + " (no wall.json)"} if found else {}
    return {}


def segments(wall: dict) -> list[dict]:
    """The records of a wall.json's segments: a resumed run's `segments`, over both records
    of a run joined from seed halves; the record itself where it has none."""
    records = wall.get("halves") or [wall]
    return [seg for r in records for seg in (r.get("segments") or [r])]


def wall_devices(wall: dict) -> list[str]:
    """Every device a run's segments ran on, sorted, each once (`?` where none is named)."""
    found = sorted({str(seg["device"]) for seg in segments(wall) if seg.get("device")})
    return found or [str(wall.get("device", "?"))]


def devices(runs: Path, names: list[str]) -> set[str]:
    """The platforms of runs: every device of each one's segments (a run resumed elsewhere
    counts both), without a note such as ` (no wall.json)`."""
    return {d.split(" (")[0] for n in names for d in wall_devices(read_wall(runs / n))}


def device_cell(wall: dict) -> str:
    """The `device (runs sharing it)` cell of a run's wall.json, over all its segments: each
    device once, and the number of runs that shared it, as a range where the segments differ
    (`NVIDIA H200 (2–8)`)."""
    shares = sorted({seg["parallel"] for seg in segments(wall) if seg.get("parallel")})
    shares = shares or [wall.get("parallel", 1)]
    share = str(shares[0]) if len(shares) == 1 else f"{shares[0]}–{shares[-1]}"
    return f"{' / '.join(wall_devices(wall))} ({share})"


def wall_cell(wall: dict) -> str:
    """The `wall` cell: the run's wall time, `≥` where a segment's time is unknown (a lower
    bound), `(stopped)` where it did not finish, `?` without a wall.json."""
    cell = f"{wall['wall_s']:.0f} s" if "wall_s" in wall else "?"
    if wall.get("wall_s_complete") is False:
        cell = "≥ " + cell
    if wall and not wall.get("finished", True):
        cell += " (stopped)"
    return cell
