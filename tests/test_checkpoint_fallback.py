"""A damaged checkpoint (issue 21, item 4): `checkpoint.restore_latest` falls back to the
newest readable one, moves the damaged ones aside and says which and why; with none readable
it raises CheckpointError. On a small pytree (orbax only, no physics)."""

import numpy as np
import pytest

from amf_jax import checkpoint


def _tree(step: int) -> dict:
    return {"w": np.full((64, 64), float(step), np.float32), "n": np.arange(3) + step}


def _run_with_checkpoints(tmp_path, steps=(2, 4, 6)):
    mngr = checkpoint.manager(tmp_path, keep=5)
    for step in steps:
        checkpoint.save(mngr, step, _tree(step), {"iteration": step, "env_steps": 128 * step})
    mngr.close()
    return tmp_path


def _truncate_data(step_dir):
    """Cut every data file of the state in half, as a disk full or a killed copy leaves them."""
    files = [p for p in (step_dir / "state").rglob("*") if p.is_file() and p.parent.name == "d"]
    assert files
    for path in files:
        data = path.read_bytes()
        path.write_bytes(data[: len(data) // 2])


def _empty_metadata(step_dir):
    (step_dir / "state" / "_METADATA").write_text("")


@pytest.mark.parametrize("damage", [_truncate_data, _empty_metadata], ids=["data", "metadata"])
def test_damaged_latest_falls_back_to_the_newest_readable_and_moves_it_aside(tmp_path, damage):
    run = _run_with_checkpoints(tmp_path)
    damage(run / checkpoint.CHECKPOINT_DIR / "6")
    state, record, step, skipped = checkpoint.restore_latest(run, _tree(0))
    assert step == 4 and record == {"iteration": 4, "env_steps": 512}
    np.testing.assert_array_equal(state["w"], _tree(4)["w"])
    np.testing.assert_array_equal(state["n"], [4, 5, 6])
    assert [s for s, _ in skipped] == [6] and skipped[0][1]  # a reason is given
    # The damaged one is out of the way of the next resume and of keep_checkpoints.
    assert checkpoint.latest_step(run) == 4
    assert (run / checkpoint.DAMAGED_DIR / "6" / "state").is_dir()


def test_non_finite_checkpoint_counts_as_damaged(tmp_path):
    mngr = checkpoint.manager(tmp_path, keep=5)
    checkpoint.save(mngr, 1, _tree(1), {"iteration": 1, "env_steps": 128})
    bad = _tree(2)
    bad["w"][3, 3] = np.nan
    checkpoint.save(mngr, 2, bad, {"iteration": 2, "env_steps": 256})
    mngr.close()
    _, _, step, skipped = checkpoint.restore_latest(tmp_path, _tree(0))
    assert step == 1 and skipped == [(2, "ValueError: non-finite w")]


def test_no_readable_checkpoint_raises_naming_each_and_moves_nothing(tmp_path):
    run = _run_with_checkpoints(tmp_path, steps=(2, 4))
    for step in (2, 4):
        _empty_metadata(run / checkpoint.CHECKPOINT_DIR / str(step))
    with pytest.raises(checkpoint.CheckpointError) as err:
        checkpoint.restore_latest(run, _tree(0))
    message = str(err.value)
    assert message.startswith(f"no readable checkpoint in {run / checkpoint.CHECKPOINT_DIR} (4: ")
    assert "; 2: " in message and "\n" not in message
    assert sorted(p.name for p in (run / checkpoint.CHECKPOINT_DIR).iterdir()) == ["2", "4"]


def test_a_save_killed_midway_is_cleaned_up_when_the_run_resumes(tmp_path):
    """A SIGKILL during a save leaves orbax's temporary folder (named as orbax names it, with
    the partial state and record inside); the next manager deletes it and keeps the rest."""
    _run_with_checkpoints(tmp_path, steps=(2, 4))
    partial = tmp_path / checkpoint.CHECKPOINT_DIR / "6.orbax-checkpoint-tmp"
    for part in ("state.orbax-checkpoint-tmp", "record.orbax-checkpoint-tmp"):
        (partial / part).mkdir(parents=True)
        (partial / part / "d").write_bytes(b"\0" * 4096)
    (partial / "_CHECKPOINT_METADATA").write_text("{}")
    mngr = checkpoint.manager(tmp_path, keep=5)
    assert mngr.all_steps() == [2, 4]
    mngr.close()
    assert not partial.exists()
    assert sorted(p.name for p in (tmp_path / checkpoint.CHECKPOINT_DIR).iterdir()) == ["2", "4"]
    state, record, step, skipped = checkpoint.restore_latest(tmp_path, _tree(0))
    assert step == 4 and record["iteration"] == 4 and skipped == []
    np.testing.assert_array_equal(state["w"], _tree(4)["w"])
