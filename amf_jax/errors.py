"""The wording of the command line's one-line errors: out of device memory, a full disk and
file errors, each with what to do about it, and where the details went (`with_log`)."""

import errno
import os
import re
from pathlib import Path

from amf_jax import faults

OOM_FIX = (
    "JAX preallocates 75% of a GPU per process, so a second run on the same GPU runs out: "
    "start each run with XLA_PYTHON_CLIENT_MEM_FRACTION=0.4 "
    "(or XLA_PYTHON_CLIENT_PREALLOCATE=false)"
)


def oom_fix(environ=os.environ) -> str:
    """The advice for an out-of-device-memory error. With JAX's default preallocation it is
    `OOM_FIX`. Where this process's share of the GPU is already set (`experiments.py
    --parallel N` sets 0.9 / N), the program itself is larger than that share, and the same
    advice would only repeat what was done."""
    fraction = environ.get("XLA_PYTHON_CLIENT_MEM_FRACTION")
    no_prealloc = environ.get("XLA_PYTHON_CLIENT_PREALLOCATE", "").lower() == "false"
    if fraction is None and not no_prealloc:
        return OOM_FIX
    share = (
        "XLA_PYTHON_CLIENT_PREALLOCATE=false"
        if no_prealloc
        else f"XLA_PYTHON_CLIENT_MEM_FRACTION={fraction}"
    )
    return (
        f"this process's share of the GPU is already set ({share}) and the run needs more: "
        "give it a larger share (fewer runs on the GPU), or fewer seeds (num_seeds) or a "
        "smaller replay_capacity (each seed's replay buffer is on the GPU)"
    )


def is_oom(err: BaseException) -> bool:
    text = str(err)
    return "RESOURCE_EXHAUSTED" in text or "out of memory" in text.lower()


DISK_FULL_FIX = (
    "free space there; resume=RUN_DIR continues from the last complete checkpoint (the partial "
    "one is deleted), and keep_checkpoints=1 keeps fewer"
)


def resource_line(err: BaseException, advice: str) -> str:
    """One line for a RESOURCE_EXHAUSTED error: a full disk (orbax's checkpoint writer reports
    ENOSPC as RESOURCE_EXHAUSTED too) or out of device memory."""
    text = str(err)
    if "No space left on device" in text or "os_error_code='28'" in text:
        where = re.search(r'local file "([^"]+)"', text)
        path = f" writing {where.group(1)}" if where else ""
        return f"amf_jax.train: out of disk space{path}: {DISK_FULL_FIX}"
    first = text.strip().splitlines()[0][:160]
    return f"amf_jax.train: out of device memory ({first}). {advice}"


def os_error(err: OSError) -> str:
    """One line for a file error: what failed and on which path; a full disk and a read-only
    file system with what to do about them."""
    if err.errno == errno.ENOSPC:
        return f"out of disk space writing {err.filename or 'the run directory'}: {DISK_FULL_FIX}"
    if err.filename is not None:
        line = f"cannot use {err.filename}: {err.strerror or type(err).__name__}"
        if err.errno == errno.EROFS:
            line += f"; {READ_ONLY_FIX}"
        return line
    return str(err).splitlines()[0] if str(err) else type(err).__name__


READ_ONLY_FIX = "make it writable again; resume=RUN_DIR continues from the last complete checkpoint"


def with_log(line: str, err: BaseException, run_dir: str | Path | None) -> str:
    """`line` naming the log file that `faults.write_log` wrote `err`'s details to (in
    `run_dir`, or the temporary directory where that cannot be written); `line` itself when
    no run has started in `run_dir` (no config.yaml) or no file could be written."""
    if run_dir is None or not (Path(run_dir) / "config.yaml").is_file():
        return line
    path = faults.write_log(run_dir, err)
    return f"{line} (details: {path})" if path else line
