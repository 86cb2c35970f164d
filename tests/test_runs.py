"""Runs that survive: real signals to real `python -m amf_jax.train` processes, resume, NaN guard.

All runs but the num_seeds test's share one smoke config on the toy env (one XLA compile, then
the persistent cache): 2 warm-up + 20 training iterations of 128 env steps, chunks of 2
iterations. The runs that get a signal are processes of their own (`_interrupt`); the others,
and every resume, call the CLI's `train.main` in this process (`_cli`), which is the command
but for the interpreter's start. They no longer run Hopper's physics, which tests/test_envs.py
(the env wrappers), tests/test_methods.py (each method family's iteration) and
tests/test_install.py (a CLI training run) cover.
"""

import contextlib
import io
import json
import shutil
import signal
import struct
import subprocess
import sys

import jax
import numpy as np
import pytest

from amf_jax import checkpoint, compose, runner
from amf_jax import logging as log_lib
from amf_jax import train as train_mod
from amf_jax import trainer as trainer_lib

pytestmark = pytest.mark.compile_bound  # conftest.fast_compile: XLA's optimisations off

# checkpoint_minutes=0: a checkpoint at every chunk boundary, not every 5 minutes.
STEPS = 20 * 128  # env steps of the 20 training iterations
ARGS = ["env=toy", "method=amf", "preset=smoke", f"total_steps={STEPS}", "checkpoint_minutes=0"]
COMPARED = 18  # test_num_seeds_trains_each_seed_as_its_own_run compares rows up to here
TOTAL = 22  # iterations, warm-up included
# (rtol, atol) of seed 0 of a num_seeds=2 run against the one-seed run (alpha crosses zero).
CLOSE = {
    "episode_return": (1e-3, 0),
    "amf/alpha": (0, 5e-4),
    "ppo/value_loss": (1e-2, 0),
    "model/nll": (1e-3, 0),
}
WALL_CLOCK = ("sps", "compile_s")  # differ between any two runs; every other field must not


def _cli(*args, after_chunk=None) -> subprocess.CompletedProcess:
    """`python -m amf_jax.train ARGS` run in this process (`train.main`): its exit code and
    what it printed. What needs a process of its own (signals) goes through `_interrupt`."""
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = train_mod.main(list(args), after_chunk=after_chunk)
    return subprocess.CompletedProcess(args, code, out.getvalue(), err.getvalue())


def _rows(run_dir) -> list[dict]:
    return [json.loads(line) for line in (run_dir / "metrics.jsonl").read_text().splitlines()]


def _without_wall_clock(rows: list[dict]) -> list[dict]:
    return [{k: v for k, v in r.items() if k not in WALL_CLOCK} for r in rows]


def _interrupt(run_dir, sig: int, after_iteration: int, *extra) -> tuple[int, str]:
    """Start a run, send `sig` once it printed the line of `after_iteration`; (rc, stderr)."""
    proc = subprocess.Popen(
        [sys.executable, "-m", "amf_jax.train", *ARGS, f"run_dir={run_dir}", *extra],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    for line in proc.stdout:
        if line.startswith(f"it {after_iteration}/"):
            proc.send_signal(sig)
            break
    _, err = proc.communicate(timeout=600)
    return proc.returncode, err


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """The uninterrupted run of the shared config (the only one that pays the compile)."""
    run_dir = tmp_path_factory.mktemp("reference")
    proc = _cli(*ARGS, f"run_dir={run_dir}")
    assert proc.returncode == 0, proc.stderr[-3000:]
    (run_dir.parent / "stdout.txt").write_text(proc.stdout)
    return run_dir


@pytest.fixture(scope="module")
def like():
    """The TrainState's structure, shapes and dtypes, for restoring checkpoints here."""
    cfg = train_mod.load_config(ARGS)
    return jax.eval_shape(trainer_lib.make_trainer(cfg).init, jax.random.PRNGKey(0))


@pytest.mark.slow
def test_reference_run_writes_rows_checkpoints_and_run_info(reference):
    rows = _rows(reference)
    assert [r["iteration"] for r in rows] == list(range(3, TOTAL + 1))
    assert rows[-1]["env_steps"] == STEPS
    # checkpoint_every=1, keep_checkpoints=3: the last three chunk boundaries.
    steps = sorted(int(p.name) for p in (reference / "checkpoints").iterdir())
    assert steps == [TOTAL - 4, TOTAL - 2, TOTAL]
    info = json.loads((reference / "run_info.json").read_text())["starts"]
    assert len(info) == 1 and info[0]["amf_jax"] and info[0]["resumed_at_iteration"] is None
    assert "xla_cpu_copy_insertion_use_region_analysis=true" in info[0]["xla_flags"]
    assert (reference / "tb" / "seed_0").is_dir()
    assert (reference / "config.yaml").exists()
    for key in ("episode_return", "amf/alpha", "amf/q", "model/kl", "sps", "ppo/value_loss"):
        assert key in rows[-1]
    assert rows[-1]["amf/alpha"] != 0.0
    stdout = (reference.parent / "stdout.txt").read_text()
    assert f"steps {STEPS}" in stdout
    # The last line says where the run is and what to do with it.
    assert stdout.strip().splitlines()[-1] == (
        f"amf_jax.train: finished {reference} (iteration {TOTAL}); plot it with "
        f"`python -m amf_jax.plot {reference}`, view it with `python -m amf_jax.render "
        f"{reference}`"
    )


@pytest.mark.slow
def test_num_seeds_trains_each_seed_as_its_own_run(reference, tmp_path):
    """Rows compared over the first 16 training iterations, not all 40: toy's model NLL
    crosses zero near iteration 27 and its value loss dips towards it, where CLOSE's relative
    tolerances would measure rounding grown over the run (Hopper's values never cross zero)."""
    run_dir = tmp_path / "seeds"
    proc = _cli(*ARGS, "num_seeds=2", f"run_dir={run_dir}")
    assert proc.returncode == 0, proc.stderr[-3000:]
    rows = _rows(run_dir)
    seed0, seed1 = ([r for r in rows if r["seed"] == s] for s in (0, 1))
    assert [r["iteration"] for r in seed0] == [r["iteration"] for r in seed1]
    assert [r["iteration"] for r in seed0] == list(range(3, TOTAL + 1))
    assert seed0[-1]["env_steps"] == seed1[-1]["env_steps"] == STEPS
    # Seed 0 of the pair is the one-seed run of seed 0 (the reference), up to the float
    # rounding of batched kernels; seed 1 is another run, the one-seed run of seed 1: seed i
    # of a run is cfg.seed + i, which experiments.SEED_HALVES relies on (five seeds from 5 are
    # seeds 5-9 of ten from 0).
    one = tmp_path / "seed1"
    proc = _cli(*ARGS, "seed=1", f"run_dir={one}")
    assert proc.returncode == 0, proc.stderr[-3000:]
    want, want1 = _rows(reference), _rows(one)
    assert {r["seed"] for r in want1} == {1}
    early = lambda rows: [r for r in rows if r["iteration"] <= COMPARED]  # noqa: E731
    seed0, seed1, want, want1 = map(early, (seed0, seed1, want, want1))
    assert len(want) == len(seed1) == COMPARED - 2
    for key in ("episode_return", "amf/alpha", "ppo/value_loss", "model/nll"):
        ref, ref1 = (np.array([r[key] for r in one_run], dtype=float) for one_run in (want, want1))
        rtol, atol = CLOSE[key]
        for lane, single in ((seed0, ref), (seed1, ref1)):
            got = np.array([r[key] for r in lane], dtype=float)
            np.testing.assert_allclose(got, single, rtol=rtol, atol=atol, err_msg=key)
        # equal_nan: rows before the first episode ends (None: NaN) are no difference.
        other = np.array([r[key] for r in seed1], dtype=float)
        assert not np.allclose(other, ref, rtol=rtol, atol=atol, equal_nan=True), key


@pytest.mark.slow
@pytest.mark.parametrize(
    "sig, extra, rc",
    [
        # checkpoint_every=7: the signal, not the schedule, writes the checkpoint it resumes from.
        (signal.SIGINT, ["checkpoint_every=7"], 130),
        (signal.SIGTERM, [], 143),
        # kill -9: no handler runs; the last chunk-boundary checkpoint is at most one chunk old.
        (signal.SIGKILL, [], -9),
    ],
    ids=["sigint", "sigterm", "sigkill"],
)
def test_interrupted_then_resumed_run_writes_the_uninterrupted_rows(
    reference, tmp_path, sig, extra, rc
):
    run_dir = tmp_path / "run"
    code, err = _interrupt(run_dir, sig, 8, *extra)
    assert code == rc, err[-3000:]
    stopped_at = checkpoint.latest_step(run_dir)
    assert 8 <= stopped_at < TOTAL, "the signal came too late to test a resume"
    if sig != signal.SIGKILL:
        assert f"checkpoint at iteration {stopped_at}" in err and "resume=" in err
    partial = _rows(run_dir)
    assert partial[-1]["iteration"] >= stopped_at
    proc = _cli(f"resume={run_dir}")
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert f"resumed at iteration {stopped_at}" in proc.stdout
    got, want = _rows(run_dir), _rows(reference)
    assert [r["iteration"] for r in got] == [r["iteration"] for r in want]
    # Bit for bit: JSON floats round-trip exactly, so == compares the float32 values.
    assert _without_wall_clock(got) == _without_wall_clock(want)
    starts = json.loads((run_dir / "run_info.json").read_text())["starts"]
    assert [s["resumed_at_iteration"] for s in starts] == [None, stopped_at]


@pytest.mark.slow
def test_keep_checkpoints_0_writes_the_same_rows_and_no_checkpoint(reference, tmp_path):
    # For a state too large to save (Humanoid's 10-seed replay is 20.7 GiB): not at the end,
    # not on a signal, which then stops the run with its rows and says nothing resumes it.
    run_dir = tmp_path / "run"
    proc = _cli(*ARGS, "keep_checkpoints=0", f"run_dir={run_dir}")
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert _without_wall_clock(_rows(run_dir)) == _without_wall_clock(_rows(reference))
    assert not (run_dir / "checkpoints").exists()
    stopped = tmp_path / "stopped"
    code, err = _interrupt(stopped, signal.SIGTERM, 8, "keep_checkpoints=0")
    assert code == 143, err[-3000:]
    assert "SIGTERM: no checkpoint (keep_checkpoints=0)" in err and "resume=" not in err
    assert not (stopped / "checkpoints").exists()
    rows = _rows(stopped)
    assert 8 <= rows[-1]["iteration"] < TOTAL
    assert _without_wall_clock(rows) == _without_wall_clock(_rows(reference))[: len(rows)]


@pytest.mark.slow
def test_chunks_of_another_length_write_the_same_rows(reference, tmp_path):
    # log_every=19: chunks of 2 (the warm-up), 19 and a last one of 1, against the
    # reference's 11 chunks of 2: the same rows, bit for bit. Both runs compile their chunk
    # program for runner.program_length(...) = 22 rows, so this run loads the reference's.
    run_dir = tmp_path / "run"
    proc = _cli(*ARGS, "log_every=19", "progress=lines", f"run_dir={run_dir}")
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "19 per chunk" in proc.stdout and "it 21/22" in proc.stdout and "it 22/22" in proc.stdout
    assert _without_wall_clock(_rows(run_dir)) == _without_wall_clock(_rows(reference))
    assert sorted(int(p.name) for p in (run_dir / "checkpoints").iterdir()) == [2, 21, 22]


@pytest.mark.slow
def test_damaged_latest_checkpoint_falls_back_to_the_previous_one(reference, tmp_path):
    run_dir = tmp_path / "run"
    shutil.copytree(reference, run_dir)
    for path in (run_dir / "checkpoints" / str(TOTAL) / "state").rglob("*"):
        if path.is_file() and path.parent.name == "d":  # truncate every data file
            path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])
    proc = _cli(f"resume={run_dir}")
    assert proc.returncode == 0, proc.stderr[-3000:]
    line = next(x for x in proc.stderr.splitlines() if "is damaged" in x)
    assert line.startswith(f"amf_jax.train: checkpoint {TOTAL} is damaged (")
    assert line.endswith(
        f"moved to {run_dir}/damaged_checkpoints/{TOTAL}, resuming from {TOTAL - 2}"
    )
    assert f"resumed at iteration {TOTAL - 2}" in proc.stdout
    # The two iterations after the fallback are recomputed: the rows equal the reference's.
    assert _without_wall_clock(_rows(run_dir)) == _without_wall_clock(_rows(reference))
    assert checkpoint.latest_step(run_dir) == TOTAL


@pytest.mark.slow
def test_resume_with_a_different_config_refuses_naming_the_keys(reference):
    proc = _cli(*ARGS, "ppo.clip=0.3", "seed=1", f"resume={reference}")
    assert proc.returncode == 2
    last = proc.stderr.strip().splitlines()[-1]
    assert last.startswith("amf_jax.train: bad config: resume: ")
    assert "ppo.clip (run: 0.2, now: 0.3)" in last and "seed (run: 0, now: 1)" in last
    assert "total_steps" not in last and "run_dir" not in last
    # Host-loop keys may change on resume; the run is finished, so nothing more is written.
    proc = _cli(*ARGS, "checkpoint_every=3", "progress=off", f"resume={reference}")
    assert proc.returncode == 0, proc.stderr[-3000:]
    # Said at once, before anything is compiled.
    assert proc.stdout.strip().splitlines() == [
        f"amf_jax.train: {reference} is complete (iteration {TOTAL}); nothing to run"
    ]
    assert [r["iteration"] for r in _rows(reference)] == list(range(3, TOTAL + 1))


@pytest.mark.slow
def test_nan_stops_the_run_naming_the_quantity_and_keeps_the_last_good_checkpoint(
    reference, tmp_path, like
):
    run_dir = tmp_path / "run"
    proc = _cli(*ARGS, f"run_dir={run_dir}", after_chunk=train_mod.poison_after(10))
    assert proc.returncode == 3, proc.stderr[-3000:]
    last = proc.stderr.strip().splitlines()[-1]
    # The policy is NaN from iteration 11 on: the rollout's rewards and the losses say so.
    assert last.startswith("amf_jax.train: stopped: non-finite ")
    # Named in phase order: the model phase (run first) is still finite, the rollout is not.
    assert last.startswith("amf_jax.train: stopped: non-finite rollout/extrinsic_mean, ")
    assert "at iteration 11 (seed 0)" in last and "model/" not in last
    assert f"last good checkpoint: iteration 10 in {run_dir}" in last
    assert checkpoint.latest_step(run_dir) == 10
    state, record = checkpoint.load(run_dir, like)
    assert record == {"iteration": 10, "env_steps": 8 * 128}
    assert checkpoint.first_nonfinite(jax.device_get(state)) is None
    assert int(state.iteration) == 10
    # The rows before the NaN equal the reference's.
    rows = _rows(run_dir)
    want = [r for r in _rows(reference) if r["iteration"] <= 10]
    assert _without_wall_clock(rows[: len(want)]) == _without_wall_clock(want)


def test_program_length_rounds_log_every_up_to_a_power_of_two_of_at_least_32_rows():
    want = {1: 32, 2: 32, 8: 32, 19: 32, 32: 32, 33: 64, 64: 64, 100: 128, 1000: 1024}
    assert {k: runner.program_length(k, 10**6) for k in want} == want
    assert runner.program_length(2, TOTAL) == runner.program_length(19, TOTAL) == TOTAL
    assert runner.program_length(100, 40) == 40


def test_first_nonfinite_names_the_leaf_path():
    tree = {"policy": {"w": np.ones(3), "b": np.array([0.0, np.inf])}, "n": np.arange(3)}
    assert checkpoint.first_nonfinite(tree) == "policy.b"
    assert checkpoint.first_nonfinite({"a": np.zeros(2)}) is None


def test_config_diff_lists_changed_leaves_but_not_host_keys():
    saved = {"seed": 0, "run_dir": "a", "resume": "", "ppo": {"clip": 0.2, "hidden": [64, 64]}}
    now = {"seed": 0, "run_dir": "b", "resume": "a", "ppo": {"clip": 0.2, "hidden": (64, 32)}}
    assert compose.config_diff(saved, now) == ["ppo.hidden (run: [64, 64], now: (64, 32))"]


def _events(folder) -> list:
    """Read a TensorBoard event file (TFRecord framing: u64 length, u32 crc, data, u32 crc)."""
    from tensorboardX.proto import event_pb2

    (path,) = folder.glob("events.out.tfevents.*")
    data, events, pos = path.read_bytes(), [], 0
    while pos < len(data):
        (n,) = struct.unpack("<Q", data[pos : pos + 8])
        event = event_pb2.Event()
        event.ParseFromString(data[pos + 12 : pos + 12 + n])
        events.append(event)
        pos += 12 + n + 4
    return events


def test_tensorboard_writes_every_scalar_per_seed(tmp_path):
    board = log_lib.TensorBoardWriter(str(tmp_path), [3, 4])
    for seed in (3, 4):
        board.write({"seed": seed, "env_steps": 128, "amf/q": [0.25, 0.75], "ppo/kl": 0.5 * seed})
        board.write({"seed": seed, "env_steps": 256, "amf/q": [0.5, 0.5], "ppo/kl": None})
    board.close()
    for seed in (3, 4):
        got = sorted(
            (e.step, v.tag, v.simple_value)
            for e in _events(tmp_path / f"seed_{seed}")
            for v in e.summary.value
        )
        assert got == [
            (128, "amf/q/0", 0.25),
            (128, "amf/q/1", 0.75),
            (128, "ppo/kl", 0.5 * seed),
            (256, "amf/q/0", 0.5),
            (256, "amf/q/1", 0.5),
        ]


def test_progress_line_shows_the_mean_over_seeds():
    rows = [
        {"seed": s, "iteration": it, "env_steps": 64 * it, "episode_return": ret, "amf/q": q}
        for it, s, ret, q in [
            (4, 0, 1.0, [1.0, 0.0]),
            (5, 0, 10.0, [1.0, 0.0]),
            (5, 1, 40.0, [0.5, 0.5]),
            (5, 2, None, [0.0, 1.0]),
        ]
    ]
    row = runner.seed_mean(rows)  # iteration 5; the last seed's None left out
    assert row["seeds"] == 3 and row["iteration"] == 5 and row["env_steps"] == 320
    assert row["episode_return"] == 25.0
    np.testing.assert_allclose(row["amf/q"], [0.5, 0.5])
    assert runner.seed_mean(rows[:2]) == rows[1]
    buf = io.StringIO()
    log_lib.headline(row, 10, buf)
    assert "return 25.0 (mean of 3 seeds)" in buf.getvalue()


@pytest.mark.slow
def test_a_repeated_command_refuses_and_overwrite_true_replaces_the_run(reference, tmp_path):
    run_dir = tmp_path / "run"
    shutil.copytree(reference, run_dir)
    proc = _cli(*ARGS, f"run_dir={run_dir}")
    assert proc.returncode == 2
    assert proc.stderr.strip().splitlines() == [
        f"amf_jax.train: bad config: run_dir: {run_dir} holds a run at iteration {TOTAL}: "
        f"resume={run_dir} continues it, overwrite=true replaces it, or give another run_dir"
    ]
    assert _rows(run_dir) == _rows(reference)  # untouched
    (run_dir / "metrics.jsonl").write_text('{"iteration": 3, "episode_return": -1.0}\n')
    proc = _cli(*ARGS, f"run_dir={run_dir}", "overwrite=true", "progress=off")
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert _without_wall_clock(_rows(run_dir)) == _without_wall_clock(_rows(reference))
    assert not (run_dir / "lock.pid").exists()  # released at the end
