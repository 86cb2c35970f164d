"""Checkpoints of the whole `TrainState` with orbax-checkpoint, and the NaN/Inf guard's state check.

A checkpoint is `RUN_DIR/checkpoints/<iteration>/` holding the whole state pytree (with a
leading seed axis when seeds are vmapped; docs/runs.md lists what it holds) and a small JSON
record (iteration, env steps, the number of metric rows written so far). orbax writes each
step into a temporary folder and renames it when complete, so a run killed while saving leaves
the previous checkpoint as the latest (the partial folder is deleted when the run is resumed);
the last `keep` are kept. Saving is synchronous: when `save` returns, the checkpoint is on disk.
While it saves, orbax's and tensorstore's output is held back and SIGINT/SIGTERM wait for the
end of the save (`faults.quiet`, `faults.hold_signals`): a save that fails raises its error and
nothing else reaches the terminal.

A checkpoint damaged afterwards (a truncated data file, an emptied `_METADATA`, a non-finite
leaf, which the NaN guard never saves) does not stop a resume: `restore_latest` moves it to
`RUN_DIR/damaged_checkpoints/<iteration>/` and falls back to the newest readable one; with
none readable it raises CheckpointError, one line naming each checkpoint and why.

Nothing here is traced: the host loop calls it between chunks.
"""

import shutil
from pathlib import Path
from typing import Any

import jax
import numpy as np
import orbax.checkpoint as ocp

from amf_jax import faults

CHECKPOINT_DIR = "checkpoints"
DAMAGED_DIR = "damaged_checkpoints"
TMP_MARK = ".orbax-checkpoint-tmp"  # in the name of a save still being written


class CheckpointError(RuntimeError):
    """No checkpoint of a run could be read."""


def manager(run_dir: str | Path, keep: int) -> ocp.CheckpointManager:
    """The run's checkpoint manager: steps are iteration counts, the last `keep` are kept.

    Opening it first deletes the temporary folders of saves that never completed: a run
    SIGKILLed while saving leaves `<step>.orbax-checkpoint-tmp[-<time>]`, as large as a
    checkpoint, which orbax neither lists nor counts against `keep`. (orbax's own
    `cleanup_tmp_directories` runs in a background thread that only a save waits for.)"""
    path = Path(run_dir).resolve() / CHECKPOINT_DIR
    for partial in path.glob(f"*{TMP_MARK}*"):
        if partial.is_dir():
            shutil.rmtree(partial)
    options = ocp.CheckpointManagerOptions(
        max_to_keep=keep, enable_async_checkpointing=False, create=True
    )
    return ocp.CheckpointManager(path, options=options)


def _flat(tree: Any) -> dict:
    """The non-empty leaves by flat index (orbax refuses zero-size arrays, which MJX has)."""
    leaves = jax.tree.leaves(tree)
    return {f"{i:04d}": x for i, x in enumerate(leaves) if np.prod(x.shape) > 0}


def save(mngr: ocp.CheckpointManager, step: int, state: Any, record: dict) -> None:
    """Write `state` (a pytree of arrays) and `record` (JSON) as checkpoint `step`; a
    signal arriving meanwhile acts when it is written (or has failed)."""
    with faults.hold_signals(), faults.quiet():
        mngr.save(
            step,
            args=ocp.args.Composite(
                state=ocp.args.StandardSave(_flat(state)), record=ocp.args.JsonSave(record)
            ),
            force=True,
        )
        mngr.wait_until_finished()


def latest_step(run_dir: str | Path) -> int | None:
    """The newest complete checkpoint of a run, or None if it has none."""
    path = Path(run_dir).resolve() / CHECKPOINT_DIR
    if not path.exists():
        return None
    with ocp.CheckpointManager(path) as mngr:
        return mngr.latest_step()


def restore(mngr: ocp.CheckpointManager, step: int, like: Any) -> tuple[Any, dict]:
    """Read checkpoint `step` into the structure, shapes and dtypes of `like` (e.g. a
    `jax.eval_shape` of the init); returns (state, record)."""
    leaves, treedef = jax.tree.flatten(like)
    abstract = {k: jax.ShapeDtypeStruct(x.shape, x.dtype) for k, x in _flat(like).items()}
    out = mngr.restore(
        step,
        args=ocp.args.Composite(
            state=ocp.args.StandardRestore(abstract), record=ocp.args.JsonRestore()
        ),
    )
    flat = out["state"]
    leaves = [flat.get(f"{i:04d}", np.zeros(x.shape, x.dtype)) for i, x in enumerate(leaves)]
    return jax.tree.unflatten(treedef, leaves), dict(out["record"])


def load(run_dir: str | Path, like: Any, step: int | None = None) -> tuple[Any, dict]:
    """Restore checkpoint `step` (default: the latest) of a run without keeping a manager."""
    path = Path(run_dir).resolve() / CHECKPOINT_DIR
    with ocp.CheckpointManager(path) as mngr:
        step = mngr.latest_step() if step is None else step
        if step is None:
            raise FileNotFoundError(f"no checkpoint in {path}")
        return restore(mngr, step, like)


def _reason(err: BaseException) -> str:
    first = str(err).strip().splitlines()[0] if str(err).strip() else ""
    return f"{type(err).__name__}: {first[:200]}" if first else type(err).__name__


def restore_latest(run_dir: str | Path, like: Any) -> tuple[Any, dict, int, list[tuple[int, str]]]:
    """Restore the newest readable checkpoint of a run.

    Returns (state, record, step, skipped): `skipped` lists (step, reason) of the newer
    checkpoints that could not be read, which are moved to `RUN_DIR/damaged_checkpoints/`
    (so that neither the next resume nor `keep_checkpoints` counts them). Raises
    CheckpointError when none can be read (nothing is moved then).
    """
    root = Path(run_dir).resolve()
    path = root / CHECKPOINT_DIR
    skipped, found = [], None
    with ocp.CheckpointManager(path) as mngr:
        for step in sorted(mngr.all_steps(), reverse=True):
            try:  # orbax and tensorstore raise many kinds of error for a damaged file
                with faults.quiet():  # and print tracebacks of their threads: the reason is kept
                    state, record = restore(mngr, step, like)
                if not {"iteration", "env_steps"} <= set(record):
                    raise ValueError(f"record without iteration and env_steps: {record}")
                bad = first_nonfinite(jax.device_get(state))
                if bad is not None:
                    raise ValueError(f"non-finite {bad}")
            except Exception as err:  # noqa: BLE001
                skipped.append((step, _reason(err)))
                continue
            found = (state, record, step)
            break
    if found is None:
        detail = "; ".join(f"{step}: {why}" for step, why in skipped) or "none found"
        raise CheckpointError(f"no readable checkpoint in {path} ({detail})")
    for step, _ in skipped:
        target = root / DAMAGED_DIR / str(step)
        shutil.rmtree(target, ignore_errors=True)
        target.parent.mkdir(exist_ok=True)
        shutil.move(str(path / str(step)), str(target))
    return (*found, skipped)


def first_nonfinite(tree: Any) -> str | None:
    """The path of the first floating leaf of `tree` holding a NaN or ±Inf, or None.

    `tree` is a host (NumPy) pytree; paths read like `policy.params.params.Dense_0.kernel`.
    """
    for path, leaf in jax.tree_util.tree_flatten_with_path(tree)[0]:
        arr = np.asarray(leaf)
        if np.issubdtype(arr.dtype, np.floating) and not np.all(np.isfinite(arr)):
            return _path_name(path)
    return None


def _path_name(path) -> str:
    parts = []
    for entry in path:
        for attr in ("name", "key", "idx"):
            if hasattr(entry, attr):
                parts.append(str(getattr(entry, attr)))
                break
    return ".".join(parts)
