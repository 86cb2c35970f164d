"""Ctrl-C while the first program compiles (amf_jax/interrupt.py): one line, exit 130 at once,
and the run directory as it was before the start.

The subprocesses get a compile cache of their own (`tmp_path/"cache"`), so they really compile
when the signal comes. The resumed run is made here once (the toy env, PPO, 2 warm-up + 4
training iterations) and cut back to its checkpoint of iteration 4.
"""

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from amf_jax import checkpoint
from amf_jax import train as train_lib

pytestmark = [pytest.mark.compile_bound, pytest.mark.slow]  # whole trainers, unoptimised

SMALL = [
    "env=toy",
    "method=ppo",
    "preset=smoke",
    "total_steps=512",
    "env.episode_length=50",
    "checkpoint_minutes=0",
]


def _interrupt_while_compiling(cache: Path, *args, nth: int = 1) -> tuple[int, str, float]:
    """Start a run, SIGINT as soon as it says it is compiling (its `nth` program, in a
    sweep); (rc, stderr, seconds to exit)."""
    env = {**os.environ, "JAX_COMPILATION_CACHE_DIR": str(cache)}
    proc = subprocess.Popen(
        [sys.executable, "-m", "amf_jax.train", *SMALL, "progress=lines", *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
    )
    for line in proc.stdout:
        nth -= line.startswith("compiling: ")
        if nth == 0:
            proc.send_signal(signal.SIGINT)
            break
    t = time.monotonic()
    _, err = proc.communicate(timeout=300)
    return proc.returncode, err, time.monotonic() - t


def _tree(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in root.rglob("*") if p.is_file()}


def _one_line(err: str) -> str:
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in err, err
    return lines[0]


def test_ctrl_c_while_compiling_a_fresh_run_leaves_no_run_directory(tmp_path):
    run_dir = tmp_path / "runs" / "fresh"
    rc, err, seconds = _interrupt_while_compiling(tmp_path / "cache", f"run_dir={run_dir}")
    assert rc == 130
    assert _one_line(err) == (
        "amf_jax.train: SIGINT while compiling: stopped before the first iteration; "
        f"nothing written to {run_dir}"
    )
    assert seconds < 10, seconds  # not after the compile (tens of seconds cold)
    assert not run_dir.exists()
    # A directory that was there (empty) stays, empty.
    run_dir.mkdir()
    rc, err, _ = _interrupt_while_compiling(tmp_path / "cache", f"run_dir={run_dir}")
    assert rc == 130 and "nothing written" in _one_line(err)
    assert run_dir.is_dir() and not any(run_dir.iterdir())


def test_ctrl_c_while_compiling_a_resumed_run_leaves_it_untouched(tmp_path):
    run_dir = tmp_path / "stopped"
    cfg = train_lib.load_config([*SMALL, "progress=off", f"run_dir={run_dir}"])
    train_lib.train(cfg, verbose=False)
    # The run as a stop after iteration 4 leaves it: its newest checkpoint is that of 4.
    shutil.rmtree(run_dir / checkpoint.CHECKPOINT_DIR / "6")
    assert checkpoint.latest_step(run_dir) == 4
    before = _tree(run_dir)
    rc, err, _ = _interrupt_while_compiling(tmp_path / "cache", f"resume={run_dir}")
    assert rc == 130
    assert _one_line(err) == (
        f"amf_jax.train: SIGINT while compiling: stopped; {run_dir} is as it was "
        f"(iteration 4): resume={run_dir} continues it"
    )
    assert _tree(run_dir) == before  # rows past 4 kept, no new run_info start, no lock


def test_ctrl_c_while_a_fresh_sweep_compiles_leaves_no_sweep_folder(tmp_path):
    top = tmp_path / "sweep"
    sweep = ["-m", "ppo.policy_lr=0.001,0.002", f"run_dir={top}"]
    rc, err, seconds = _interrupt_while_compiling(tmp_path / "cache", *sweep)
    assert rc == 130
    assert _one_line(err) == (
        "amf_jax.train: SIGINT while compiling: stopped before the first iteration; "
        f"nothing written to {top}"
    )
    assert seconds < 10, seconds
    assert not top.exists()  # neither sweep.json nor the variants' config.yaml


def test_ctrl_c_while_a_later_program_of_a_sweep_compiles_leaves_it_to_resume(tmp_path):
    top = tmp_path / "sweep"
    sweep = ["-m", "ppo.epochs=1,2", f"run_dir={top}"]  # an int: two programs
    rc, err, _ = _interrupt_while_compiling(tmp_path / "cache", *sweep, nth=2)
    assert rc == 130
    assert _one_line(err) == (
        "amf_jax.train: SIGINT while compiling program 2/2 ppo.epochs=2: stopped; "
        f"resume={top} continues the sweep"
    )
    record = json.loads((top / "sweep.json").read_text())
    assert [v["status"] for v in record["variants"]] == ["finished", "pending"]
    assert not (top / "lock.pid").exists()
