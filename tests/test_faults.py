"""Faults end in one line and lose nothing (issue 53): a full disk at each write point, a run
directory turned read-only, a row cut short, two Ctrl-Cs. Each case asserts the exit code, one
line on stderr, that what was written before the fault is whole (the rows up to the newest
checkpoint equal the reference's, the checkpoint reads back), and that `resume=` then writes
the rows of an uninterrupted run.

The runs are in-process `train.main` calls (capfd sees both Python's and native stderr) of the
config of tests/test_runs.py's ARGS, so the compile comes from the persistent cache; the real
full disk runs in a subprocess on a small tmpfs, where the machine lets us mount one.
"""

import errno
import json
import logging
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
import types

import jax
import orbax.checkpoint as ocp
import pytest

from amf_jax import checkpoint, faults, rundir
from amf_jax import logging as log_lib
from amf_jax import train as train_mod
from amf_jax import trainer as trainer_lib

pytestmark = [pytest.mark.slow, pytest.mark.compile_bound]  # every case runs whole trainers

# tests/test_runs.py's config: 2 warm-up + 20 training iterations, chunks of 2, a checkpoint at
# every chunk boundary (2, 4, ..., 22), the last 3 kept.
ARGS = ["env=toy", "method=amf", "preset=smoke", f"total_steps={20 * 128}", "checkpoint_minutes=0"]
TOTAL = 22
WALL_CLOCK = ("sps", "compile_s")
FALLBACK_LOG = os.path.join(tempfile.gettempdir(), f"amf_jax-{os.getpid()}-{faults.LOG}")


def _main(capfd, *argv, after_chunk=None) -> tuple[int, list[str]]:
    """(exit code, stderr lines) of the CLI run in this process."""
    capfd.readouterr()
    rc = train_mod.main(list(argv), after_chunk=after_chunk)
    return rc, capfd.readouterr().err.splitlines()


def _lines(run_dir) -> list[str]:
    return (run_dir / "metrics.jsonl").read_text().splitlines()


def _rows(run_dir) -> list[dict]:
    return [
        {k: v for k, v in json.loads(line).items() if k not in WALL_CLOCK}
        for line in _lines(run_dir)
    ]


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """The uninterrupted run of the config."""
    run_dir = tmp_path_factory.mktemp("faults") / "reference"
    assert train_mod.main([*ARGS, f"run_dir={run_dir}"]) == 0
    return run_dir


@pytest.fixture(scope="module")
def like():
    cfg = train_mod.load_config(ARGS)
    return jax.eval_shape(trainer_lib.make_trainer(cfg).init, jax.random.PRNGKey(0))


def _whole_before_the_fault(run_dir, reference, like) -> int:
    """The newest checkpoint reads back, no partial save is listed, and every row up to it is
    whole and the reference's; returns its iteration."""
    _, record, step, skipped = checkpoint.restore_latest(run_dir, like)
    assert skipped == [] and record["iteration"] == step
    lines = _lines(run_dir)
    kept = [line for line in lines if rundir.row_iteration(line) <= step]
    want = [r for r in _rows(reference) if r["iteration"] <= step]
    got = [{k: v for k, v in json.loads(x).items() if k not in WALL_CLOCK} for x in kept]
    assert got == want
    json.loads((run_dir / "run_info.json").read_text())  # whole
    return step


def _resumes_to_the_reference(capfd, run_dir, reference) -> None:
    rc, err = _main(capfd, f"resume={run_dir}")
    assert (rc, err) == (0, [])
    assert _rows(run_dir) == _rows(reference)
    assert not list((run_dir / checkpoint.CHECKPOINT_DIR).glob(f"*{checkpoint.TMP_MARK}*"))
    assert not list(run_dir.glob("*.tmp"))


class _FullFile:
    """A file whose `write` puts down half the data and raises ENOSPC, as a full disk does."""

    def __init__(self, f):
        self._f = f

    def write(self, data):
        self._f.write(data[: len(data) // 2])
        self._f.flush()
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    def __getattr__(self, name):
        return getattr(self._f, name)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self._f.close()


def _disk_full_at(monkeypatch, module, name: str, n: int) -> None:
    """The n-th non-empty write to a file named `name*` by `module` finds the disk full."""
    real, count = open, [0]

    class Counting:
        def __init__(self, f):
            self._f = f

        def write(self, data):
            if data:
                count[0] += 1
                if count[0] == n:
                    return _FullFile(self._f).write(data)
            return self._f.write(data)

        def __getattr__(self, attr):
            return getattr(self._f, attr)

        def __enter__(self):
            return self

        def __exit__(self, *exc):
            self._f.close()

    def fake_open(path, *args, **kwargs):
        f = real(path, *args, **kwargs)
        return Counting(f) if os.path.basename(path).startswith(name) else f

    monkeypatch.setattr(module, "open", fake_open, raising=False)


@pytest.mark.parametrize(
    "module, name, n, at",
    [
        # Writes 1, 2, 3: the rows of the chunks ending at 4, 6, 8.
        (log_lib, "metrics.jsonl", 3, 8),
        # Write 1 is the event file's header, 2, 3, 4 the rows of the chunks ending at 4, 6, 8.
        (log_lib, "events.out.tfevents", 4, 8),
    ],
    ids=["metrics", "tensorboard"],
)
def test_no_space_for_the_rows_is_one_line_and_resume_writes_them(
    reference, like, tmp_path, capfd, monkeypatch, module, name, n, at
):
    run_dir = tmp_path / "run"
    _disk_full_at(monkeypatch, module, name, n)
    rc, err = _main(capfd, *ARGS, f"run_dir={run_dir}")
    monkeypatch.undo()
    assert rc == 2 and len(err) == 1, err
    assert err[0].startswith(f"amf_jax.train: out of disk space writing {run_dir}/")
    assert name in err[0] and f"(details: {run_dir / faults.LOG})" in err[0]
    assert "OSError: [Errno 28]" in (run_dir / faults.LOG).read_text()
    # The chunk ending at `at` was not checkpointed: its rows were not all on disk.
    assert _whole_before_the_fault(run_dir, reference, like) == at - 2
    _resumes_to_the_reference(capfd, run_dir, reference)


def _stopped_at_18(reference, tmp_path):
    """The reference as a run stopped after its checkpoint at 18 (the later ones removed),
    with the rows of 19 and 20 written meanwhile."""
    run_dir = tmp_path / "run"
    shutil.copytree(reference, run_dir)
    for step in (20, 22):
        shutil.rmtree(run_dir / checkpoint.CHECKPOINT_DIR / str(step))
    lines = [x for x in _lines(reference) if json.loads(x)["iteration"] <= 20]
    (run_dir / "metrics.jsonl").write_text("".join(x + "\n" for x in lines))
    return run_dir


def test_no_space_for_run_info_keeps_it_whole_and_resume_goes_on(
    reference, like, tmp_path, capfd, monkeypatch
):
    run_dir = _stopped_at_18(reference, tmp_path)
    before = (run_dir / "run_info.json").read_text()
    _disk_full_at(monkeypatch, rundir, "run_info.json", 1)
    rc, err = _main(capfd, f"resume={run_dir}")
    monkeypatch.undo()
    assert rc == 2 and len(err) == 1, err
    assert err[0].startswith(f"amf_jax.train: out of disk space writing {run_dir}/run_info.json:")
    # Replaced atomically: the old file is whole, the half-written temporary one is gone.
    assert (run_dir / "run_info.json").read_text() == before
    assert not (run_dir / "run_info.json.tmp").exists()
    assert _whole_before_the_fault(run_dir, reference, like) == 18
    _resumes_to_the_reference(capfd, run_dir, reference)
    starts = json.loads((run_dir / "run_info.json").read_text())["starts"]
    assert [s["resumed_at_iteration"] for s in starts] == [None, 18]


def test_a_row_cut_short_by_a_kill_is_dropped_on_resume(reference, tmp_path, capfd):
    run_dir = _stopped_at_18(reference, tmp_path)
    lines = [x for x in _lines(reference) if json.loads(x)["iteration"] <= 20]
    cut = "".join(x + "\n" for x in lines[:-1]) + lines[-1][: len(lines[-1]) // 2]
    (run_dir / "metrics.jsonl").write_text(cut)
    _resumes_to_the_reference(capfd, run_dir, reference)


def _orbax_noise():
    """What orbax's writer threads print when a save fails: absl errors, a thread's traceback,
    an unraisable exception (tensorstore's callback on a closed event loop)."""
    logging.getLogger("absl").error("RESOURCE_EXHAUSTED: _SignalingThread.run() raised")

    def fail():
        raise RuntimeError("Event loop is closed")

    thread = threading.Thread(target=fail)
    thread.start()
    thread.join()
    closed = RuntimeError("Event loop is closed")
    sys.unraisablehook(
        types.SimpleNamespace(
            exc_type=RuntimeError, exc_value=closed, exc_traceback=None, err_msg=None, object=None
        )
    )


def test_no_space_for_a_checkpoint_is_one_line_and_resume_goes_on(
    reference, like, tmp_path, capfd, monkeypatch
):
    # Orbax's own error on a full disk (tests/test_cli.py has its text), with its noise.
    run_dir, real, count = tmp_path / "run", ocp.CheckpointManager.save, [0]

    def save(self, step, *args, **kwargs):
        count[0] += 1
        if count[0] < 4:  # the checkpoints at 2, 4, 6
            return real(self, step, *args, **kwargs)
        partial = f"{run_dir}/checkpoints/{step}{checkpoint.TMP_MARK}/state{checkpoint.TMP_MARK}"
        os.makedirs(partial)
        _orbax_noise()
        raise ValueError(
            f'RESOURCE_EXHAUSTED: Error writing "0013/0.0" in OCDBT database at local file '
            f'"{partial}/ocdbt.process_0/": Failed to write 122867 bytes to file 18: No space '
            "left on device [os_error_code='28']"
        )

    monkeypatch.setattr(ocp.CheckpointManager, "save", save)
    rc, err = _main(capfd, *ARGS, f"run_dir={run_dir}")
    monkeypatch.undo()
    assert rc == 2 and len(err) == 1, err
    assert err[0].startswith(f"amf_jax.train: out of disk space writing {run_dir}/checkpoints/8.")
    log = (run_dir / faults.LOG).read_text()
    assert "_SignalingThread" in log and "Exception in thread" in log
    assert "Exception ignored in" in log  # each of the three held back, none on stderr
    # The rows of the chunk ending at 8 were written before its save failed; a resume drops them.
    assert _whole_before_the_fault(run_dir, reference, like) == 6
    assert max(rundir.row_iteration(x) for x in _lines(run_dir)) == 8
    _resumes_to_the_reference(capfd, run_dir, reference)


@pytest.mark.skipif(
    "PYTEST_XDIST_WORKER" in os.environ,
    reason="signal handling in-process needs the main thread of a plain pytest (`-n 0`); under "
    "xdist the real-process case below covers two Ctrl-Cs",
)
def test_sigint_twice_during_a_save_lets_the_save_finish(
    reference, like, tmp_path, capfd, monkeypatch
):
    run_dir, real = tmp_path / "run", ocp.CheckpointManager.save

    def save(self, step, *args, **kwargs):
        if step == 8:  # two Ctrl-Cs in quick succession, as the save begins
            # Python's handler called as the interpreter calls it on each delivery: real
            # signals sent back to back may reach it as one, and late where the tests do not
            # run on the main thread (xdist); the real process's case is the next test.
            for _ in range(2):
                signal.getsignal(signal.SIGINT)(signal.SIGINT, None)
        return real(self, step, *args, **kwargs)

    monkeypatch.setattr(ocp.CheckpointManager, "save", save)
    handler = signal.getsignal(signal.SIGINT)
    rc, err = _main(capfd, *ARGS, f"run_dir={run_dir}")
    monkeypatch.undo()
    assert signal.getsignal(signal.SIGINT) is handler
    assert rc == 130 and len(err) == 1, err
    assert err[0] == (
        f"amf_jax.train: SIGINT twice: stopped at once; resume={run_dir} continues from the "
        "last complete checkpoint"
    )
    # The second signal waited for the save it arrived in: checkpoint 8 is complete.
    assert _whole_before_the_fault(run_dir, reference, like) == 8
    _resumes_to_the_reference(capfd, run_dir, reference)


def test_sigint_twice_from_outside_is_one_line_and_resume_goes_on(reference, like, tmp_path):
    # Real Ctrl-C Ctrl-C, 50 ms apart, to a real process: the second acts at once, wherever
    # the run is then (a chunk's compute, most likely, or its save, which it waits for).
    run_dir = tmp_path / "run"
    proc = subprocess.Popen(
        [sys.executable, "-m", "amf_jax.train", *ARGS, f"run_dir={run_dir}"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    for line in proc.stdout:
        if line.startswith("it 8/"):
            proc.send_signal(signal.SIGINT)
            time.sleep(0.05)
            proc.send_signal(signal.SIGINT)
            break
    _, err = proc.communicate(timeout=300)
    assert proc.returncode == 130 and len(err.splitlines()) == 1, err[-3000:]
    assert err.startswith("amf_jax.train: SIGINT") and f"resume={run_dir}" in err
    assert 8 <= _whole_before_the_fault(run_dir, reference, like) < TOTAL
    proc = _cli(f"resume={run_dir}")
    assert (proc.returncode, proc.stderr) == (0, ""), proc.stderr[-3000:]
    assert _rows(run_dir) == _rows(reference)


def _cli(*args, timeout=300) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "amf_jax.train", *args],
        capture_output=True,
        text=True,
        timeout=timeout,
    )


def _mount(*args) -> str | None:
    """Run `mount ARGS`; None when it worked, else why not."""
    try:
        proc = subprocess.run(["mount", *args], capture_output=True, text=True, timeout=30)
    except (OSError, subprocess.SubprocessError) as err:
        return str(err)
    return None if proc.returncode == 0 else (proc.stderr.strip() or f"exit {proc.returncode}")


def test_a_run_directory_turned_read_only_is_one_line_and_resume_goes_on(
    reference, like, tmp_path, capfd
):
    # Root ignores permission bits, so the directory becomes a read-only bind mount of itself
    # once the chunk ending at 8 is checkpointed (no file is open for writing between chunks).
    run_dir, why = tmp_path / "run", []

    def read_only(state, done):
        if done == 8:
            why.append(_mount("--bind", str(run_dir), str(run_dir)))
            if why[-1] is None:
                why.append(_mount("-o", "remount,bind,ro", str(run_dir)))
        return state

    try:
        rc, err = _main(capfd, *ARGS, f"run_dir={run_dir}", after_chunk=read_only)
    finally:
        if why and why[0] is None:
            subprocess.run(["umount", str(run_dir)], check=True)
    if any(w is not None for w in why):
        pytest.skip(f"cannot make a read-only bind mount here: {[w for w in why if w]}")
    assert rc == 2 and len(err) == 1, err
    assert err[0].startswith(
        f"amf_jax.train: cannot use {run_dir}/metrics.jsonl: Read-only file system; make it "
        "writable again; resume=RUN_DIR continues"
    )
    # The run directory could not take the details; the temporary directory did.
    assert err[0].endswith(f"(details: {FALLBACK_LOG})") and not (run_dir / faults.LOG).exists()
    os.unlink(FALLBACK_LOG)
    assert _whole_before_the_fault(run_dir, reference, like) == 8
    _resumes_to_the_reference(capfd, run_dir, reference)


def test_a_real_full_disk_through_orbax_is_one_line_and_resume_goes_on(reference, like, tmp_path):
    # 1200 KiB: the config, the rows and the first few checkpoints fit, a later one does not.
    mnt = tmp_path / "small"
    mnt.mkdir()
    why = _mount("-t", "tmpfs", "-o", "size=1200k", "tmpfs", str(mnt))
    if why is not None:
        pytest.skip(f"cannot mount a small tmpfs here: {why}")
    try:
        run_dir = mnt / "run"
        proc = _cli(*ARGS, f"run_dir={run_dir}")
        err = proc.stderr.splitlines()
        assert proc.returncode == 2 and len(err) == 1, proc.stderr[-3000:]
        assert err[0].startswith(f"amf_jax.train: out of disk space writing {run_dir}/checkpoints/")
        log = err[0].rsplit("(details: ", 1)[1].rstrip(")")  # the run's, or a temporary one
        assert "RESOURCE_EXHAUSTED" in open(log).read()
        if not log.startswith(str(run_dir)):
            os.unlink(log)
        step = _whole_before_the_fault(run_dir, reference, like)
        assert 2 <= step < TOTAL
        assert _mount("-o", "remount,size=8m", str(mnt)) is None  # space freed
        proc = _cli(f"resume={run_dir}")
        assert (proc.returncode, proc.stderr) == (0, ""), proc.stderr[-3000:]
        assert f"resumed at iteration {step}" in proc.stdout
        assert _rows(run_dir) == _rows(reference)
        assert not list((run_dir / checkpoint.CHECKPOINT_DIR).glob(f"*{checkpoint.TMP_MARK}*"))
    finally:
        subprocess.run(["umount", str(mnt)], check=False)
