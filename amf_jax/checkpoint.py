"""Checkpoints of the whole `TrainState` with orbax-checkpoint, and the NaN/Inf guard's state check.

A checkpoint is `RUN_DIR/checkpoints/<iteration>/` holding the state pytree (networks,
optimiser states, the ensemble and its 1-step snapshot, q, α and its optimiser, the replay
buffer, running statistics, environment states, the PRNG key, counters; with a leading seed
axis when seeds are vmapped) and a small JSON record (iteration, env steps, the number of
metric rows written so far). orbax writes each step into a temporary folder and renames it when
complete, so a run killed while saving leaves the previous checkpoint as the latest; the last
`keep` are kept. Saving is synchronous: when `save` returns, the checkpoint is on disk.

Nothing here is traced; the host loop in `train.py` calls it between chunks.
"""

from pathlib import Path
from typing import Any

import jax
import numpy as np
import orbax.checkpoint as ocp

CHECKPOINT_DIR = "checkpoints"


def manager(run_dir: str | Path, keep: int) -> ocp.CheckpointManager:
    """The run's checkpoint manager: steps are iteration counts, the last `keep` are kept."""
    options = ocp.CheckpointManagerOptions(
        max_to_keep=keep, enable_async_checkpointing=False, create=True
    )
    return ocp.CheckpointManager(Path(run_dir).resolve() / CHECKPOINT_DIR, options=options)


def _flat(tree: Any) -> dict:
    """The non-empty leaves by flat index (orbax refuses zero-size arrays, which MJX has)."""
    leaves = jax.tree.leaves(tree)
    return {f"{i:04d}": x for i, x in enumerate(leaves) if np.prod(x.shape) > 0}


def save(mngr: ocp.CheckpointManager, step: int, state: Any, record: dict) -> None:
    """Write `state` (a pytree of arrays) and `record` (JSON) as checkpoint `step`."""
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
