"""Host-side metric sinks: JSONL rows, TensorBoard events and one stdout line per chunk.

The files are written in the calling thread and synced at each `flush`, so a write error is
raised where the host loop can tell it in one line. Nothing here is traced."""

import json
import math
import os
import socket
import struct
import sys
import time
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


def _append(path: str, data: bytes) -> None:
    """Append `data` to `path` and fsync it; the file is open only meanwhile, so between
    chunks the run holds no file open for writing. An OSError names `path`."""
    try:
        with open(path, "ab") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
    except OSError as err:
        raise OSError(err.errno, err.strerror, path) from err


class JsonlWriter:
    """One JSON object per line; `flush` appends the rows written since and syncs them to disk
    (the host loop does so before each checkpoint, which counts them)."""

    def __init__(self, path: str):
        self._path = path
        self._pending: list[str] = []
        _append(path, b"")  # created (or found unwritable) at the start

    def write(self, row: dict) -> None:
        self._pending.append(json.dumps(row) + "\n")

    def flush(self) -> None:
        if self._pending:
            data, self._pending = "".join(self._pending).encode("utf-8"), []
            _append(self._path, data)

    def close(self) -> None:
        self.flush()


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


def _record(data: bytes) -> bytes:
    """One TFRecord: u64 length, its masked CRC-32C, the data, the data's masked CRC-32C."""
    from tensorboardX.record_writer import masked_crc32c

    length = struct.pack("<Q", len(data))
    crcs = struct.pack("<I", masked_crc32c(length)), struct.pack("<I", masked_crc32c(data))
    return length + crcs[0] + data + crcs[1]


class TensorBoardWriter:
    """Every metric of `metrics.jsonl` as a TensorBoard scalar, x axis = training env steps.

    One event file per seed and start, `RUN_DIR/tb/seed_<n>/events.out.tfevents.<time>.<host>`,
    so vmapped seeds show as separate runs; a row is one event of all its scalars. `purge_step`
    (on resume: the checkpoint's env steps + 1) makes TensorBoard drop the events an
    interrupted run wrote past its checkpoint. Events are written in the calling thread when
    `flush` is called, so an error (a full disk) is raised there, naming the file.
    """

    def __init__(self, log_dir: str, seeds, purge_step: int | None = None):
        from tensorboardX.proto import event_pb2

        self._event = event_pb2.Event
        stamp = f"{int(time.time())}.{socket.gethostname()}"
        self._paths, self._pending = {}, {}
        for s in seeds:
            folder = f"{log_dir}/seed_{int(s)}"
            os.makedirs(folder, exist_ok=True)
            self._paths[int(s)] = f"{folder}/events.out.tfevents.{stamp}"
            first = [self._event(wall_time=time.time(), file_version="brain.Event:2")]
            if purge_step is not None:
                start = event_pb2.SessionLog(status=event_pb2.SessionLog.START)
                first.append(self._event(wall_time=time.time(), step=purge_step, session_log=start))
            self._pending[int(s)] = [_record(e.SerializeToString()) for e in first]
        self.flush()

    def write(self, row: dict) -> None:
        from tensorboardX.proto import summary_pb2

        values = [
            summary_pb2.Summary.Value(tag=key, simple_value=value)
            for key, value in scalars(row).items()
            if key not in ("seed", "env_steps")
        ]
        event = self._event(
            wall_time=time.time(), step=row["env_steps"], summary=summary_pb2.Summary(value=values)
        )
        self._pending[row["seed"]].append(_record(event.SerializeToString()))

    def flush(self) -> None:
        for seed, records in self._pending.items():
            if records:
                self._pending[seed] = []
                _append(self._paths[seed], b"".join(records))

    def close(self) -> None:
        self.flush()
