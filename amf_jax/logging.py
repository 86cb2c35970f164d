"""Host-side metric sinks: JSONL rows and one stdout line per chunk. Nothing here is traced."""

import json
import math
import sys
from typing import IO, Any

import numpy as np


def to_python(value: Any) -> Any:
    """A metric value as JSON: scalars as float/int, arrays as lists, non-finite as None."""
    arr = np.asarray(value)
    if arr.ndim:
        return [to_python(v) for v in arr]
    item = arr.item()
    if isinstance(item, float) and not math.isfinite(item):
        return None
    return item


def rows(metrics: dict, length: int) -> list[dict]:
    """Split a dict of stacked metrics ([length, ...] each) into `length` flat JSON rows."""
    host = {k: np.asarray(v) for k, v in metrics.items()}
    return [{k: to_python(v[i]) for k, v in host.items()} for i in range(length)]


class JsonlWriter:
    """Appends one JSON object per line and flushes, so a killed run keeps what it logged."""

    def __init__(self, path: str):
        self._file: IO[str] = open(path, "a", encoding="utf-8")

    def write(self, row: dict) -> None:
        self._file.write(json.dumps(row) + "\n")
        self._file.flush()

    def close(self) -> None:
        self._file.close()


def fmt_value(value: Any, spec: str) -> str:
    """A metric value for a line of text: `format(value, spec)`, a list as `[a,b]` item by item,
    None (non-finite or missing) as `-`."""
    if value is None:
        return "-"
    if isinstance(value, list):
        return "[" + ",".join(fmt_value(v, spec) for v in value) + "]"
    return format(value, spec)


def headline(row: dict, total_iterations: int, stream: IO[str] = sys.stdout) -> None:
    """One line with the headline numbers of the last row of a chunk (with `seeds`, a row of
    means over that many seeds)."""
    parts = [
        f"it {row['iteration']}/{total_iterations}",
        f"steps {row['env_steps']}",
        f"return {fmt_value(row.get('episode_return'), '.1f')}"
        + (f" (mean of {row['seeds']} seeds)" if row.get("seeds", 1) > 1 else ""),
        f"alpha {fmt_value(row.get('amf/alpha'), '.4f')}",
    ]
    if "amf/q" in row:
        parts.append(f"q {fmt_value(row['amf/q'], '.3f')}")
    if "model/kl" in row:
        parts.append(f"model_kl {fmt_value(row['model/kl'], '.2e')}")
    parts.append(f"sps {fmt_value(row.get('sps'), '.0f')}")
    print("  ".join(parts), file=stream, flush=True)


def scalars(row: dict) -> dict[str, float]:
    """A metric row as TensorBoard scalars: list values become `key/0`, `key/1`, ...; None
    (a non-finite or missing value) and non-numeric fields are left out."""
    out = {}
    for key, value in row.items():
        if isinstance(value, list):
            out.update(scalars({f"{key}/{i}": v for i, v in enumerate(value)}))
        elif isinstance(value, int | float) and not isinstance(value, bool):
            out[key] = float(value)
    return out


class TensorBoardWriter:
    """Every metric of `metrics.jsonl` as a TensorBoard scalar, x axis = training env steps.

    One event folder per seed, `RUN_DIR/tb/seed_<n>`, so vmapped seeds show as separate runs.
    `purge_step` (on resume: the checkpoint's env steps + 1) makes TensorBoard drop the
    events an interrupted run wrote past its checkpoint.
    """

    def __init__(self, log_dir: str, seeds, purge_step: int | None = None):
        from tensorboardX import SummaryWriter

        self._writers = {
            int(s): SummaryWriter(f"{log_dir}/seed_{int(s)}", purge_step=purge_step, flush_secs=30)
            for s in seeds
        }

    def write(self, row: dict) -> None:
        writer = self._writers[row["seed"]]
        for key, value in scalars(row).items():
            if key not in ("seed", "env_steps"):
                writer.add_scalar(key, value, global_step=row["env_steps"])

    def flush(self) -> None:
        for writer in self._writers.values():
            writer.flush()

    def close(self) -> None:
        for writer in self._writers.values():
            writer.close()
