"""A run directory's files outside the checkpoints: run_info.json, metrics.jsonl's truncation
on resume, what a directory holds (so a fresh start never replaces a run by accident) and the
lock that keeps a second process out of a directory in use. Files are replaced atomically
(`write_atomic`), so a full disk or a kill never leaves one half-written."""

import contextlib
import dataclasses
import datetime
import importlib.metadata
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import jax
import yaml

from amf_jax import checkpoint
from amf_jax import config as config_lib
from amf_jax import variants as variants_lib

LOCK = "lock.pid"  # the pid of the process using the run directory


def _git_commit() -> str | None:
    try:
        root = Path(__file__).resolve().parent.parent
        git = ["git", "-C", str(root)]
        head = subprocess.run(
            [*git, "rev-parse", "HEAD"], capture_output=True, text=True, timeout=10
        )
        dirty = subprocess.run(
            [*git, "status", "--porcelain", "--untracked-files=no"],
            capture_output=True,
            text=True,
            timeout=10,
        )
    except (OSError, subprocess.SubprocessError):
        return None
    if head.returncode:
        return None
    return head.stdout.strip() + ("-dirty" if dirty.stdout.strip() else "")


def _package_version() -> str:
    """The installed distribution's version, or the package's own when run from a source tree."""
    try:
        return importlib.metadata.version("amf_jax")
    except importlib.metadata.PackageNotFoundError:
        import amf_jax

        return amf_jax.__version__


def write_atomic(path: Path, text: str) -> None:
    """Replace `path` by `text` all at once: written to `path.tmp` and synced, then renamed
    over it (and the directory synced), so a fault or a kill meanwhile leaves the old file
    whole. An OSError names `path`; the partial `.tmp` is removed."""
    tmp = path.with_name(path.name + ".tmp")
    try:
        with open(tmp, "w", encoding="utf-8") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except OSError as err:
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise OSError(err.errno, err.strerror, str(path)) from err
    sync_dir(path.parent)


def sync_dir(path: Path) -> None:
    """fsync a directory, so the renames and new files in it survive a crash (where the file
    system allows opening a directory)."""
    with contextlib.suppress(OSError):
        fd = os.open(path, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


def write_run_info(run_dir: Path, resumed_at: int | None) -> None:
    """`run_info.json`: package version, git commit, devices; one entry per start of the run."""
    path = run_dir / "run_info.json"
    try:  # a damaged run_info.json (a kill while writing it) starts a new list
        info = json.loads(path.read_text()) if resumed_at is not None and path.exists() else {}
    except (json.JSONDecodeError, UnicodeDecodeError):
        info = {}
    info.setdefault("starts", []).append(
        {
            "time": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
            "resumed_at_iteration": resumed_at,
            "amf_jax": _package_version(),
            "git_commit": _git_commit(),
            "jax": jax.__version__,
            "devices": [str(d) for d in jax.devices()],
            "argv": sys.argv,
            "xla_flags": os.environ.get("XLA_FLAGS", ""),  # amf_jax.CPU_XLA_FLAGS among them
        }
    )
    write_atomic(path, json.dumps(info, indent=1) + "\n")


def write_config(cfg: config_lib.TrainConfig) -> None:
    """`run_dir/config.yaml`: the resolved config, without `resume` (what `resume=` reads)."""
    run_dir = Path(cfg.run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    fresh = config_lib.to_dict(dataclasses.replace(cfg, resume=""))
    write_atomic(run_dir / "config.yaml", yaml.safe_dump(fresh, sort_keys=False))


def start_fresh(cfg: config_lib.TrainConfig) -> None:
    """Empty `cfg.run_dir` of an earlier run (checkpoints, damaged ones, TensorBoard events,
    rows) and write its config.yaml."""
    run_dir = Path(cfg.run_dir)
    for name in (checkpoint.CHECKPOINT_DIR, checkpoint.DAMAGED_DIR, "tb"):
        shutil.rmtree(run_dir / name, ignore_errors=True)
    (run_dir / "metrics.jsonl").unlink(missing_ok=True)
    write_config(cfg)


def row_iteration(line: str) -> float:
    """A metrics.jsonl line's iteration; a line cut short by a kill counts as past the end."""
    try:
        return json.loads(line)["iteration"]
    except (json.JSONDecodeError, KeyError, TypeError):
        return float("inf")


def truncate_metrics(path: Path, iteration: int) -> int:
    """Keep the rows up to `iteration` (those the checkpoint saw); returns how many were kept."""
    if not path.exists():
        return 0
    kept = [line for line in path.read_text().splitlines() if row_iteration(line) <= iteration]
    write_atomic(path, "".join(line + "\n" for line in kept))
    return len(kept)


def holds(run_dir: Path) -> str | None:
    """What `run_dir` holds that a fresh start would replace ("a run at iteration 12", "a
    sweep of 4 variants"), or None: no directory, or one without rows or checkpoints (a start
    stopped while compiling leaves only config.yaml and run_info.json)."""
    if (run_dir / variants_lib.SWEEP_FILE).is_file():
        try:
            n = len(variants_lib.read(run_dir)["variants"])
        except (json.JSONDecodeError, KeyError, TypeError, UnicodeDecodeError):
            return "a sweep"
        return f"a sweep of {n} variants"
    metrics = run_dir / "metrics.jsonl"
    rows = metrics.read_text().splitlines() if metrics.is_file() else []
    done = [i for i in map(row_iteration, rows) if i != float("inf")]
    step = (
        checkpoint.latest_step(run_dir) if (run_dir / checkpoint.CHECKPOINT_DIR).is_dir() else None
    )
    if step is None and not done:
        return None
    return f"a run at iteration {max([*done, step or 0])}"


def check_fresh(run_dir: Path, overwrite: bool) -> None:
    """ConfigError naming what `run_dir` holds and the three ways on, unless it holds nothing
    or `overwrite` is set."""
    held = None if overwrite or not run_dir.is_dir() else holds(run_dir)
    if held:
        raise config_lib.ConfigError(
            "run_dir",
            f"{run_dir} holds {held}: resume={run_dir} continues it, overwrite=true replaces "
            "it, or give another run_dir",
        )


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # another user's process
        return True
    return True


@contextlib.contextmanager
def lock(run_dir: Path):
    """Holds `run_dir/lock.pid` (this process's pid) while inside; ConfigError if a live
    process holds it already. The lock of a process that died is taken over."""
    path = run_dir / LOCK
    while True:
        try:
            fd = os.open(path, os.O_CREAT | os.O_EXCL | os.O_WRONLY)
        except FileExistsError:
            try:
                owner = int(path.read_text().strip() or 0)
            except (OSError, ValueError):
                owner = 0
            if owner and owner != os.getpid() and _alive(owner):
                raise config_lib.ConfigError(
                    "run_dir", f"{run_dir} is in use by process {owner} ({path})"
                ) from None
            path.unlink(missing_ok=True)  # its owner died (or it is ours): take it over
            continue
        with os.fdopen(fd, "w") as f:
            f.write(f"{os.getpid()}\n")
        break
    try:
        yield
    finally:
        # A directory turned read-only keeps the lock, which the next start takes over: the
        # error that stopped the run is the one to tell.
        with contextlib.suppress(OSError):
            path.unlink(missing_ok=True)


def unstart(run_dir: Path, existed: bool, written=()) -> None:
    """Undo a start stopped while compiling: the files and folders it wrote (`written`), its
    lock, and `run_dir` itself if the start made it (kept if something else is in it)."""
    for path in written:
        if path.is_dir():
            shutil.rmtree(path, ignore_errors=True)
        else:
            path.unlink(missing_ok=True)
    (run_dir / LOCK).unlink(missing_ok=True)
    if not existed:
        with contextlib.suppress(OSError):
            run_dir.rmdir()
