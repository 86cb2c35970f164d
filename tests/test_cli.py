"""The command line's conventions and errors (issue 21, items 3, 4, 5, 8): `--help`,
`--cfg job`, unknown options, unusable run directories, resume overrides composed on the run's
own config, a damaged run config and out-of-memory: one line and exit 2, never a traceback.
No physics is compiled here: every error is found before the trainer is built.
"""

import os
import shutil
import subprocess
import sys

import jax
import pytest
import yaml

from amf_jax import compose, runner, train
from amf_jax import config as config_lib


def _main(capsys, *argv) -> tuple[int, str, str]:
    rc = train.main(list(argv))
    out, err = capsys.readouterr()
    return rc, out, err


def _one_line(err: str) -> str:
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert "Traceback" not in err
    return lines[0]


def test_files_not_marked_compile_bound_keep_the_users_compile_setting(user_compile_setting):
    # conftest.fast_compile is restored after each compile_bound file (this one is not).
    flag = jax.config.read("jax_disable_most_optimizations")
    assert (flag, os.environ.get("JAX_DISABLE_MOST_OPTIMIZATIONS")) == user_compile_setting


@pytest.mark.parametrize("flag", ["--help", "-h"])
def test_help_lists_every_group_choice_and_the_main_keys(capsys, flag):
    rc, out, err = _main(capsys, flag)
    assert rc == 0 and err == ""
    assert out.startswith("usage: python -m amf_jax.train ")
    for group in compose.GROUPS:
        for choice in compose.group_choices(group):
            assert choice in out, (group, choice)
    assert "(default hopper)" in out and "(default amf)" in out and "(default paper)" in out
    for key in train.HELP_KEYS:
        assert f"\n  {key}=" in out, key
    assert "checkpoint_minutes=5" in out and "--cfg job" in out
    assert max(len(line) for line in out.splitlines()) <= 80


def test_help_from_a_real_process_is_quiet_and_exits_0():
    proc = subprocess.run(
        [sys.executable, "-m", "amf_jax.train", "--help"], capture_output=True, text=True
    )
    assert proc.returncode == 0 and proc.stderr == ""
    # mujoco.mjx's "Failed to import warp" is silenced (amf_jax/envs.py).
    assert proc.stdout.startswith("usage: ") and "warp" not in proc.stdout


def test_cfg_job_prints_the_composed_config_with_the_overrides(capsys):
    rc, out, err = _main(capsys, "--cfg", "job", "env=ant", "ppo.clip=0.3", "seed=4")
    assert rc == 0 and err == ""
    printed = yaml.safe_load(out)
    want = config_lib.to_dict(train.load_config(["env=ant", "ppo.clip=0.3", "seed=4"]))
    assert printed == yaml.safe_load(yaml.safe_dump(want))
    assert printed["env"]["name"] == "ant" and printed["total_steps"] == 1_000_000
    assert printed["ppo"]["clip"] == 0.3 and printed["run_dir"] == "runs/ant_amf_s4"


@pytest.mark.parametrize(
    "argv, key, says",
    [
        (["--cfg", "hydra"], "--cfg", "only `--cfg job` is supported"),
        (["--cfg"], "--cfg", "needs a value"),
        (["--verbose"], "--verbose", "unknown option; allowed: --help, --cfg job"),
        (["--config-dir", "/nonexistent/cfg"], "config_dir", "/nonexistent/cfg has no config.yaml"),
    ],
)
def test_bad_options_are_one_line_exit_2(capsys, argv, key, says):
    rc, out, err = _main(capsys, *argv)
    assert rc == 2 and out == ""
    line = _one_line(err)
    assert line.startswith(f"amf_jax.train: bad config: {key}: ") and says in line


def test_a_copy_of_the_configs_with_edits_is_used_by_config_dir(tmp_path, capsys):
    copy = tmp_path / "cfg"
    shutil.copytree(compose.CONFIG_DIR, copy)
    (copy / "env" / "hopper.yaml").write_text(
        (copy / "env" / "hopper.yaml").read_text().replace("delay: 40", "delay: 7")
    )
    rc, out, _ = _main(capsys, "--config-dir", str(copy), "--cfg", "job")
    assert rc == 0 and yaml.safe_load(out)["env"]["delay"] == 7
    assert train.load_config([]).env.delay == 40


@pytest.mark.parametrize(
    "run_dir, says",
    [
        ("/proc/forbidden", "cannot use /proc/forbidden: No such file or directory"),
        ("/dev/null/x", "cannot use /dev/null/x: Not a directory"),
        ("FILE", "run_dir FILE is a file, not a directory"),
    ],
    ids=["proc", "dev-null", "file"],
)
def test_unusable_run_dir_is_one_line_exit_2(tmp_path, capsys, run_dir, says):
    a_file = tmp_path / "notes.txt"
    a_file.write_text("not a run")
    run_dir = run_dir.replace("FILE", str(a_file))
    says = says.replace("FILE", str(a_file))
    rc, _, err = _main(capsys, "preset=smoke", f"run_dir={run_dir}", "progress=off")
    assert rc == 2
    assert _one_line(err) == f"amf_jax.train: {says}"
    assert a_file.read_text() == "not a run"


def _saved_run(tmp_path, overrides) -> str:
    """A run directory holding only the config.yaml a run of `overrides` writes."""
    cfg = train.load_config(overrides)
    run = tmp_path / "run"
    run.mkdir()
    (run / "config.yaml").write_text(yaml.safe_dump(config_lib.to_dict(cfg), sort_keys=False))
    return str(run)


def _refusal(overrides) -> str:
    with pytest.raises(config_lib.ConfigError) as err:
        compose.check_resume(train.load_config(overrides))
    return str(err.value)


def test_resume_overrides_are_composed_on_the_runs_config_and_name_only_what_changed(tmp_path):
    run = _saved_run(tmp_path, ["env=ant", "method=ppo", "total_steps=4096", "seed=3"])
    message = _refusal([f"resume={run}", "ppo.clip=0.3"])
    assert message == (
        f"resume: {run} was trained with a different config: ppo.clip (run: 0.2, now: 0.3)"
    )
    # The run's own values and host-loop keys: no refusal, the run's config.
    cfg = compose.check_resume(
        train.load_config([f"resume={run}", "env=ant", "ppo.clip=0.2", "checkpoint_minutes=1"])
    )
    assert (cfg.env.name, cfg.method.name, cfg.total_steps, cfg.seed) == ("ant", "ppo", 4096, 3)
    assert cfg.checkpoint_minutes == 1.0 and cfg.run_dir == run
    # Another env: what that choice changes (its name, beta, budget ...), nothing else.
    message = _refusal([f"resume={run}", "env=hopper"])
    assert "env.name (run: ant, now: hopper)" in message
    assert "env.beta (run: " in message and "seed" not in message
    # total_steps is ${env.budget} in config.yaml: another env brings its budget.
    assert "total_steps (run: 4096, now: 3000000)" in message
    assert "method." not in message and "ppo." not in message


def test_resume_of_a_damaged_run_config_is_one_line_exit_2(tmp_path, capsys):
    run = tmp_path / "run"
    run.mkdir()
    (run / "config.yaml").write_text("seed: [unclosed\n")
    rc, _, err = _main(capsys, f"resume={run}")
    assert rc == 2
    line = _one_line(err)
    assert line.startswith(f"amf_jax.train: bad config: resume: cannot read {run}/config.yaml: ")
    (run / "config.yaml").write_text("just text\n")
    rc, _, err = _main(capsys, f"resume={run}")
    assert rc == 2 and "is not a run's config" in _one_line(err)


def _line_when_train_raises(monkeypatch, capsys, error: Exception) -> str:
    """The CLI's one stderr line (exit code 2 asserted) when training raises `error`."""

    def raising(cfg, verbose=True):
        raise error

    monkeypatch.setattr(train, "train", raising)
    rc, _, err = _main(capsys, "preset=smoke")
    assert rc == 2
    return _one_line(err)


OOM = RuntimeError(
    "RESOURCE_EXHAUSTED: Out of memory while trying to allocate 61203283968 bytes.\n"
    "BufferAssignment OOM Debugging.\n..."
)


def test_out_of_device_memory_is_one_line_with_the_fix(monkeypatch, capsys):
    monkeypatch.delenv("XLA_PYTHON_CLIENT_MEM_FRACTION", raising=False)
    monkeypatch.delenv("XLA_PYTHON_CLIENT_PREALLOCATE", raising=False)
    line = _line_when_train_raises(monkeypatch, capsys, OOM)
    assert line.startswith("amf_jax.train: out of device memory (RESOURCE_EXHAUSTED: Out of")
    assert (
        "XLA_PYTHON_CLIENT_MEM_FRACTION=0.4" in line
        and "XLA_PYTHON_CLIENT_PREALLOCATE=false" in line
    )


def test_out_of_device_memory_with_the_share_already_set_names_it_and_not_the_same_fix(
    monkeypatch, capsys
):
    # What a buffer-keeping Humanoid run hit with `experiments.py --parallel 8` on one H200
    # (its 20.7 GiB program against a share of 0.9 / 8 of the card).
    monkeypatch.setenv("XLA_PYTHON_CLIENT_MEM_FRACTION", "0.113")
    monkeypatch.delenv("XLA_PYTHON_CLIENT_PREALLOCATE", raising=False)
    line = _line_when_train_raises(monkeypatch, capsys, OOM)
    assert line.startswith("amf_jax.train: out of device memory (RESOURCE_EXHAUSTED: Out of")
    assert "already set (XLA_PYTHON_CLIENT_MEM_FRACTION=0.113)" in line
    assert "num_seeds" in line and "replay_capacity" in line and "=0.4" not in line
    monkeypatch.delenv("XLA_PYTHON_CLIENT_MEM_FRACTION")
    monkeypatch.setenv("XLA_PYTHON_CLIENT_PREALLOCATE", "false")
    line = _line_when_train_raises(monkeypatch, capsys, OOM)
    assert "already set (XLA_PYTHON_CLIENT_PREALLOCATE=false)" in line


def test_a_full_disk_while_checkpointing_is_not_called_out_of_device_memory(monkeypatch, capsys):
    # What orbax raised when /tmp filled up during a CPU run's checkpoint (a ValueError whose
    # text starts with RESOURCE_EXHAUSTED, as XLA's out-of-memory errors do).
    path = "/tmp/r/checkpoints/440.orbax-checkpoint-tmp/state.orbax-checkpoint-tmp/ocdbt.process_0/"

    full = ValueError(
        f'RESOURCE_EXHAUSTED: Error writing "0023/0.0" in OCDBT database at local file "{path}"'
        ': Failed writing: "d/92a5": Failed to write 73125888 bytes to file 44: No space left'
        " on device [os_error_code='28']"
    )
    line = _line_when_train_raises(monkeypatch, capsys, full)
    assert line.startswith(f"amf_jax.train: out of disk space writing {path}: free space there")
    assert "device memory" not in line and "resume=RUN_DIR" in line


def test_other_runtime_errors_are_not_hidden(monkeypatch):
    def broken(cfg, verbose=True):
        raise RuntimeError("something else")

    monkeypatch.setattr(train, "train", broken)
    with pytest.raises(RuntimeError, match="something else"):
        train.main(["preset=smoke"])


@pytest.mark.parametrize(
    "done, want",
    [(0, 5), (35, 5), (38, 2), (40, 5), (525, 4), (528, 1)],
)
def test_chunks_keep_log_every_and_stop_at_the_end_of_the_warm_up_and_the_run(done, want):
    # env=ant at the paper's sizes: 40 warm-up + 489 training iterations = 529, log_every=5.
    assert runner.chunk_size(done, 529, 40, 5) == want
    sizes, at = [], 0
    while at < 529:
        sizes.append(runner.chunk_size(at, 529, 40, 5))
        at += sizes[-1]
    assert sizes == [5] * 8 + [5] * 97 + [4]


@pytest.mark.parametrize(
    "every, minutes, chunks, seconds, due",
    [
        (1, 5.0, 1, 299.0, False),
        (1, 5.0, 1, 300.0, True),
        (1, 0.0, 1, 0.0, True),
        (10, 0.0, 9, 1e6, False),
        (10, 0.0, 10, 0.0, True),
        (10, 1.0, 10, 59.0, False),
    ],
)
def test_a_checkpoint_is_due_when_both_chunks_and_minutes_have_passed(
    every, minutes, chunks, seconds, due
):
    cfg = config_lib.TrainConfig(checkpoint_every=every, checkpoint_minutes=minutes)
    assert runner.checkpoint_due(cfg, chunks, seconds) is due


def test_negative_checkpoint_minutes_is_a_bad_config(capsys):
    rc, _, err = _main(capsys, "checkpoint_minutes=-1")
    assert rc == 2
    assert _one_line(err) == "amf_jax.train: bad config: checkpoint_minutes: must be >= 0, got -1.0"


def _a_run(tmp_path, iteration: int):
    """A run directory as a stopped run leaves it: config.yaml and rows up to `iteration`."""
    run = tmp_path / "run"
    run.mkdir()
    (run / "config.yaml").write_text("seed: 0\n")
    rows = "".join(f'{{"iteration": {i}, "seed": 0}}\n' for i in range(3, iteration + 1))
    (run / "metrics.jsonl").write_text(rows + '{"iteration": 9')  # a last line cut short
    return run


def test_a_fresh_run_into_a_run_refuses_naming_its_iteration_and_the_ways_on(tmp_path, capsys):
    run = _a_run(tmp_path, 7)
    before = {p.name: p.read_bytes() for p in run.iterdir()}
    rc, _, err = _main(capsys, "env=toy", "preset=smoke", f"run_dir={run}", "progress=off")
    assert rc == 2
    assert _one_line(err) == (
        f"amf_jax.train: bad config: run_dir: {run} holds a run at iteration 7: "
        f"resume={run} continues it, overwrite=true replaces it, or give another run_dir"
    )
    assert {p.name: p.read_bytes() for p in run.iterdir()} == before  # nothing touched


@pytest.mark.parametrize("where", ["sweep", "variant"])
def test_a_fresh_sweep_into_a_sweep_or_a_run_refuses(tmp_path, capsys, where):
    top = tmp_path / "sweep"
    top.mkdir()
    if where == "sweep":
        (top / "sweep.json").write_text('{"variants": [{"dir": "0"}, {"dir": "1"}]}')
        held, path = "a sweep of 2 variants", top
    else:  # a variant's directory that holds a run of its own
        path = _a_run(top, 5).rename(top / "env.beta=0.2")
        held = "a run at iteration 5"
    argv = ["-m", "env.beta=0.1,0.2", "env=toy", "preset=smoke", f"run_dir={top}"]
    rc, _, err = _main(capsys, *argv)
    assert rc == 2
    line = _one_line(err)
    assert line.startswith(f"amf_jax.train: bad config: run_dir: {path} holds {held}: "), line
    assert f"resume={path}" in line and "overwrite=true" in line


def test_a_directory_without_rows_or_checkpoints_holds_no_run(tmp_path):
    from amf_jax import rundir

    (tmp_path / "config.yaml").write_text("seed: 0\n")  # older starts stopped while compiling
    (tmp_path / "run_info.json").write_text("{}")
    assert rundir.holds(tmp_path) is None and rundir.holds(tmp_path / "absent") is None
    rundir.check_fresh(tmp_path, overwrite=False)
    run = _a_run(tmp_path, 4)
    assert rundir.holds(run) == "a run at iteration 4"
    rundir.check_fresh(run, overwrite=True)  # overwrite=true: no refusal


def test_a_run_directory_in_use_refuses_and_a_dead_owners_lock_is_taken_over(tmp_path, capsys):
    from amf_jax import rundir

    owner = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    try:
        (tmp_path / rundir.LOCK).write_text(f"{owner.pid}\n")
        rc, _, err = _main(capsys, "env=toy", "preset=smoke", f"run_dir={tmp_path}")
        assert rc == 2
        assert _one_line(err) == (
            f"amf_jax.train: bad config: run_dir: {tmp_path} is in use by process "
            f"{owner.pid} ({tmp_path / rundir.LOCK})"
        )
    finally:
        owner.kill()
        owner.wait()
    with rundir.lock(tmp_path):  # its owner is dead now: taken over
        assert (tmp_path / rundir.LOCK).read_text() == f"{os.getpid()}\n"
    assert not (tmp_path / rundir.LOCK).exists()


def test_a_bare_word_is_told_overrides_are_key_value(capsys):
    rc, _, err = _main(capsys, "foo", "preset=smoke")
    assert rc == 2
    assert _one_line(err) == (
        "amf_jax.train: bad config: foo: an override is key=value, e.g. env=ant or "
        "ppo.clip=0.3 (--help lists them)"
    )
