"""benchmarks/report*.py and benchmarks/experiments*.py: the report's numbers and the run import."""

import ast
import gzip
import io
import json
import signal
import statistics
import subprocess
import sys
import tarfile
import time
from pathlib import Path

import numpy as np
import pytest
import yaml
from scipy import stats

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
import experiments  # noqa: E402
import report  # noqa: E402
import report_beta  # noqa: E402
import report_claims  # noqa: E402
import report_data  # noqa: E402
import report_stats  # noqa: E402
import report_tables  # noqa: E402

from amf_jax import plot as plot_lib  # noqa: E402


def _run(path: Path, method: str, finals: list[float], steps: int, fusion="alpha"):
    """A run dir whose seed i logs returns 0, ..., and ends at finals[i] after `steps`."""
    path.mkdir(parents=True)
    config = {"env": {"name": "hopper"}, "method": {"name": method, "fusion": fusion}}
    config["method"]["num_models"] = 2
    (path / "config.yaml").write_text(yaml.safe_dump(config))
    rows = []
    for seed, final in enumerate(finals):
        for it, env_steps in enumerate(range(1000, steps + 1, 1000), start=1):
            ret = final if env_steps == steps else float(env_steps) / 1000 + seed
            rows.append({"seed": seed, "iteration": it, "env_steps": env_steps})
            rows[-1].update({"episode_return": ret, "episode_length": 10.0 * (seed + 1)})
    (path / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    return path


def test_returns_at_takes_each_seeds_last_row_at_or_before_the_steps(tmp_path):
    _, rows = plot_lib.load_run(_run(tmp_path / "a", "amf", [50.0, 70.0], 4000))
    np.testing.assert_array_equal(report_data.returns_at(rows), [50.0, 70.0])
    np.testing.assert_array_equal(report_data.returns_at(rows, 2500), [2.0, 3.0])  # 2000 steps
    assert report_data.reached(rows) == 4000


def test_table_compares_at_common_steps_with_welchs_test(tmp_path):
    runs = tmp_path / "runs"
    _run(runs / "h_amf", "amf", [10.0, 12.0, 15.0], 3000)
    _run(runs / "h_ppo", "ppo", [1.0, 2.0, 9.0, 4.0], 5000)  # ran further: compared at 3000
    table = report_tables.section_table(["h_amf", "h_ppo", "h_none"], "h_amf", runs)
    lines = table.splitlines()
    assert "return at 3,000 steps" in lines[0]
    ppo = lines[3].split(" | ")
    finals = [1.0, 2.0, 9.0, 4.0]  # mean ± sample σ: 4 ± 3.37
    assert ppo[3] == "5,000" and ppo[4] == f"{np.mean(finals):.0f} ± {statistics.stdev(finals):.0f}"
    # At 3000 steps ppo's seeds log 3 + seed; Welch's t-test by hand against amf's finals.
    a, b = np.array([10.0, 12.0, 15.0]), 3.0 + np.arange(4)
    va, vb = a.var(ddof=1) / a.size, b.var(ddof=1) / b.size
    t = (a.mean() - b.mean()) / np.sqrt(va + vb)
    df = (va + vb) ** 2 / (va**2 / (a.size - 1) + vb**2 / (b.size - 1))
    assert ppo[6] == f"{2 * stats.t.sf(abs(t), df):.2g}"
    assert ppo[7] == "25"  # episode length: mean over seeds of 10 (seed + 1)
    assert "Not run yet: `h_none`." in table
    # A section none of whose runs exist yet names no step count in its header.
    empty = report_tables.section_table(["h_none"], "h_none", runs).splitlines()[0]
    assert "return at the steps all reached" in empty and "0 steps" not in empty


def test_table_without_a_reference_run_has_no_p_column(tmp_path):
    runs = tmp_path / "runs"
    _run(runs / "h_amf", "amf", [10.0, 12.0, 15.0], 3000)
    header, rule, row = report_tables.section_table(["h_amf"], None, runs).splitlines()
    assert "p vs" not in header and "None" not in header
    cells = row.strip("| ").split(" | ")
    assert len(cells) == header.count("|") - 1 == rule.count("|") - 1
    assert cells[6] == "20"  # episode length (mean of 10, 20, 30) follows the returns


def test_report_redraws_a_sections_plots_and_removes_those_its_runs_no_longer_make(tmp_path):
    _run(tmp_path / "runs" / "hopper_nodelay_ppo", "ppo", [4.0, 8.0], 3000)
    section = tmp_path / "report" / "ppo_core"
    section.mkdir(parents=True)
    (section / "return_vs_k.png").write_bytes(b"from an older set of runs")
    (tmp_path / "REPORT.md").write_text("<!-- table:ppo_core -->\nold\n<!-- /table -->\n")
    assert report.main(["--results", str(tmp_path)]) == 0
    assert sorted(p.name for p in section.iterdir()) == ["learning_curves.png"]
    table = (tmp_path / "REPORT.md").read_text()
    assert "old" not in table and "| `hopper_nodelay_ppo` | ppo | 2 | 3,000 | 6 ± " in table


def test_import_of_a_run_directory_itself_and_of_nothing(tmp_path, capsys):
    run = tmp_path / "src" / "h_amf_3m"
    run.mkdir(parents=True)
    rows = [{"seed": 0, "iteration": it, "env_steps": it} for it in range(1, 20)]
    (run / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    (run / "wall.json").write_text("{}")
    (run / "config.yaml").write_text("seed: 0\n")
    (run / "log.txt").write_text("not imported\n")
    assert experiments.main(["--import", str(run), "--out", str(tmp_path / "out")]) == 0
    got = tmp_path / "out" / "h_amf_3m"
    assert sorted(p.name for p in got.iterdir()) == ["config.yaml", "metrics.jsonl.gz", "wall.json"]
    lines = gzip.decompress((got / "metrics.jsonl.gz").read_bytes()).decode().splitlines()
    kept = [json.loads(line)["iteration"] for line in lines]
    assert kept == [1, 8, 16, 19]
    # A directory with no finished run in it: one line, exit 2, nothing written.
    (tmp_path / "empty").mkdir()
    capsys.readouterr()
    out = ["--out", str(tmp_path / "o")]
    assert experiments.main(["--import", str(tmp_path / "empty"), *out]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "no finished run found" in err
    assert not (tmp_path / "o").exists()
    assert experiments.main(["--import", str(tmp_path / "nope"), *out]) == 2
    assert "no such path" in capsys.readouterr().err


def test_an_imported_run_imports_again_unchanged(tmp_path):
    """A run directory already imported (its rows thinned into metrics.jsonl.gz, no plain
    metrics.jsonl), as itself or in a directory of runs, imports to the same bytes: `_thin`
    keeps every row it kept before, so a run thinned on the device travels as it is."""
    run = tmp_path / "src" / "h_amf_3m"
    run.mkdir(parents=True)
    rows = [{"seed": s, "iteration": it} for it in range(1, 20) for s in (0, 1)]
    (run / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    (run / "wall.json").write_text('{"finished": true}')
    (run / "config.yaml").write_text("seed: 0\n")
    (first,) = experiments.import_runs(run, tmp_path / "once", every=8)
    gz = (first / "metrics.jsonl.gz").read_bytes()
    kept = [json.loads(line) for line in gzip.decompress(gz).decode().splitlines()]
    assert [r["iteration"] for r in kept] == [1, 1, 8, 8, 16, 16, 19, 19]
    (again,) = experiments.import_runs(first, tmp_path / "twice", every=8)
    (whole,) = experiments.import_runs(tmp_path / "once", tmp_path / "thrice", every=8)
    for run_dir in (again, whole):
        assert run_dir.name == "h_amf_3m"
        assert sorted(p.name for p in run_dir.iterdir()) == sorted(p.name for p in first.iterdir())
        for path in first.iterdir():
            assert (run_dir / path.name).read_bytes() == path.read_bytes()
    # A coarser thinning of the imported rows still keeps each seed's first and last.
    (coarse,) = experiments.import_runs(first, tmp_path / "coarse", every=16)
    text = gzip.decompress((coarse / "metrics.jsonl.gz").read_bytes()).decode()
    assert [json.loads(line)["iteration"] for line in text.splitlines()] == [1, 1, 16, 16, 19, 19]


@pytest.mark.parametrize("source", ["tar", "dir"])
def test_import_thins_rows_but_keeps_each_seeds_first_and_last(tmp_path, source):
    rows = [
        {"seed": s, "iteration": it, "env_steps": it * 10} for it in range(41, 62) for s in (0, 1)
    ]
    files = [
        ("c/r/metrics.jsonl", "".join(json.dumps(r) + "\n" for r in rows)),
        ("c/r/config.yaml", "seed: 0\n"),
        ("c/r/wall.json", "{}"),
        ("c/r/log.txt", "noise\n"),
        ("c/r/tb/events", "x"),
    ]
    if source == "tar":
        src = tmp_path / "c.tar.gz"
        with tarfile.open(src, "w:gz") as tar:
            for name, text in files:
                data = text.encode()
                info = tarfile.TarInfo(name)
                info.size = len(data)
                tar.addfile(info, io.BytesIO(data))
    else:
        src = tmp_path / "c"
        for name, text in files:
            (tmp_path / name).parent.mkdir(parents=True, exist_ok=True)
            (tmp_path / name).write_text(text)
        (src / "running").mkdir()  # no wall.json yet: still going, left out
        (src / "running" / "metrics.jsonl").write_text(json.dumps(rows[0]) + "\n")
    (run_dir,) = experiments.import_runs(src, tmp_path / "out", every=8)
    assert run_dir == tmp_path / "out" / "r"
    text = gzip.decompress((run_dir / "metrics.jsonl.gz").read_bytes()).decode()
    kept = [json.loads(line) for line in text.splitlines()]
    assert sorted({r["iteration"] for r in kept}) == [41, 48, 56, 61]
    assert len(kept) == 8
    assert sorted(p.name for p in run_dir.iterdir()) == [
        "config.yaml",
        "metrics.jsonl.gz",
        "wall.json",
    ]


def test_an_imported_run_reads_back_as_the_run_it_came_from(tmp_path):
    """Committed runs are gzipped: plot.read_metrics (so load_run, report.py and select_variant)
    reads them as the trainer's files, a second import of the same rows gives the same bytes (no
    timestamp), and an earlier uncompressed import is replaced, not kept beside."""
    from amf_jax import plot

    src = _run(tmp_path / "src" / "r", "amf", [10.0, 12.0], 3000)
    (src / "wall.json").write_text("{}")
    dest = tmp_path / "out"
    (dest / "r").mkdir(parents=True)
    (dest / "r" / "metrics.jsonl").write_text("stale\n")
    (run_dir,) = experiments.import_runs(src, dest, every=1)
    assert not (run_dir / "metrics.jsonl").exists()
    assert plot.metrics_path(run_dir) == run_dir / "metrics.jsonl.gz"
    assert plot.load_run(run_dir) == plot.load_run(src)
    assert plot.read_metrics(run_dir) == (src / "metrics.jsonl").read_text()
    first = (run_dir / "metrics.jsonl.gz").read_bytes()
    experiments.import_runs(src, dest, every=1)
    assert (run_dir / "metrics.jsonl.gz").read_bytes() == first
    assert plot.metrics_path(tmp_path) is None
    with pytest.raises(FileNotFoundError, match="no metrics.jsonl"):
        plot.read_metrics(tmp_path)


def _half(path: Path, lo: int, finals: list[float], steps: int, **config) -> Path:
    """One SEED_HALVES run: `_run`'s files with seeds lo, lo + 1, ... and a wall.json."""
    _run(path, "amf", finals, steps)
    cfg = yaml.safe_load((path / "config.yaml").read_text())
    cfg.update(seed=lo, num_seeds=len(finals), run_dir=f"/tmp/cpu/{path.name}", **config)
    (path / "config.yaml").write_text(yaml.safe_dump(cfg))
    lines = (path / "metrics.jsonl").read_text().splitlines()
    rows = [{**r, "seed": r["seed"] + lo} for r in map(json.loads, lines)]
    (path / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    wall = {"device": "cpu", "finished": True, "wall_s": 100.0 + lo, "parallel": 2}
    (path / "wall.json").write_text(json.dumps(wall))
    (path / "run_info.json").write_text(json.dumps({"starts": [{"argv": [f"seed={lo}"]}]}))
    return path


def test_seed_halves_import_as_the_run_of_ten_seeds(tmp_path, capsys):
    from amf_jax import plot

    src = tmp_path / "src"
    finals = [[10.0, 11.0, 12.0, 13.0, 14.0], [20.0, 21.0, 22.0, 23.0, 24.0]]
    # The halves may differ in host-loop keys (a resume with another checkpoint_every).
    for lo, f, every in zip((0, 5), finals, (32, 64), strict=True):
        _half(src / f"halfcheetah_amf_1m_seeds{lo}-{lo + 4}", lo, f, 3000, checkpoint_every=every)
    out = tmp_path / "out"
    assert experiments.main(["--import", str(src), "--out", str(out), "--thin", "1"]) == 0
    assert [p.name for p in out.iterdir()] == ["halfcheetah_amf_1m"]
    run = out / "halfcheetah_amf_1m"
    config, rows = plot.load_run(run)
    assert (config["seed"], config["num_seeds"]) == (0, 10)
    assert config["run_dir"] == "/tmp/cpu/halfcheetah_amf_1m"
    assert config["checkpoint_every"] == 32  # the first half's
    np.testing.assert_array_equal(report_data.returns_at(rows), finals[0] + finals[1])
    assert sorted(rows) == list(range(10))
    wall = json.loads((run / "wall.json").read_text())
    assert wall["wall_s"] == 105.0 and wall["finished"] and wall["device"] == "cpu"
    assert [h["wall_s"] for h in wall["halves"]] == [100.0, 105.0]
    starts = json.loads((run / "run_info.json").read_text())["starts"]
    assert [s["argv"] for s in starts] == [["seed=0"], ["seed=5"]]
    # One half alone, or halves that differ beyond their seeds: one line, exit 2, no files.
    lone = tmp_path / "lone"
    _half(lone / "halfcheetah_ppo_1m_seeds5-9", 5, finals[1], 3000)
    odd = tmp_path / "odd"
    _half(odd / "humanoid_ppo_1m_seeds0-4", 0, finals[0], 3000)
    _half(odd / "humanoid_ppo_1m_seeds5-9", 5, finals[1], 3000, total_steps=7)
    for source, says in ((lone, "both halves"), (odd, "differ in ['total_steps']")):
        capsys.readouterr()
        assert experiments.main(["--import", str(source), "--out", str(tmp_path / "o")]) == 2
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and says in err, err
        assert not (tmp_path / "o").exists()


def test_experiment_overrides_replace_keys_of_the_same_name():
    assert experiments.merge_overrides(["a=1", "b=2"], ["b=3", "c=4"]) == ["a=1", "b=3", "c=4"]


@pytest.mark.parametrize("name", sorted(experiments.EXPERIMENTS))
def test_every_experiment_is_a_valid_config(name):
    from amf_jax import train

    overrides = experiments.merge_overrides(experiments.EXPERIMENTS[name], ["run_dir=/tmp/x"])
    cfg = train.load_config(overrides)
    seeds = (cfg.seed, cfg.num_seeds)
    if name in experiments.SEED_HALVES:  # seeds 0-4 or 5-9 of the run it is half of
        whole, lo = experiments.SEED_HALVES[name]
        assert name.startswith(whole) and seeds == (lo, 5)
        same = experiments.merge_overrides(experiments.EXPERIMENTS[name], ["num_seeds=10"])
        assert [o for o in same if o != f"seed={lo}"] == list(experiments.EXPERIMENTS[whole])
    else:
        assert seeds == (0, 10)
    assert cfg.batch_size == 2048 and cfg.env.delay in (0, 40)
    # Whole chunks of log_every iterations (warm-up included), so the host syncs every 8.
    assert (cfg.warmup_batches + cfg.num_iterations) % cfg.log_every == 0


def test_multigpu_measures_the_median_rate_and_compares_with_one_device(tmp_path):
    import multigpu

    one = _run(tmp_path / "d1", "amf", [10.0, 12.0, 14.0], 3000)
    rows = [json.loads(line) for line in (one / "metrics.jsonl").read_text().splitlines()]
    for row in rows:  # chunk rates 100, 400, 200 at 1000, 2000, 3000 steps; compile 30 s
        row.update(sps=[100.0, 400.0, 200.0][row["iteration"] - 1], compile_s=30.0)
    (one / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    m1 = multigpu.measure(one)
    assert (m1["sps"], m1["compile_s"], m1["env_steps"]) == (200.0, 30.0, 3000)
    assert m1["final_return"] == [10.0, 12.0, 14.0] and m1["final_return_mean"] == 12.0
    m4 = dict(m1, sps=600.0)
    cmp = multigpu.compare(m1, m4, 4)
    assert cmp["speedup"] == 3.0 and cmp["efficiency"] == 0.75  # 600 / (4 * 200)
    assert cmp["p_vs_one_device"] == 1.0  # identical returns


_STUB_RUN = """
import pathlib, signal, sys, time
run_dir = pathlib.Path(next(a for a in sys.argv if a.startswith("run_dir="))[8:])
def stop(signum, frame):
    (run_dir / "got").write_text(signal.Signals(signum).name)
    sys.exit(3)
signal.signal(signal.SIGTERM, stop)
(run_dir / "started").write_text("")
time.sleep(60)
"""

_ORCHESTRATOR = """
import sys
from pathlib import Path
sys.path.insert(0, sys.argv[1])
import experiments
experiments.run(["hopper_ppo", "hopper_amf"], Path(sys.argv[2]), 1, 0, [], 10.0, (sys.argv[3],))
"""


def _orchestrate(tmp_path, stub_source):
    """`_ORCHESTRATOR` started with `stub_source` as the program of its runs, once its first
    run (hopper_ppo) has started: (the process, its --out, the stub's path)."""
    stub = tmp_path / "stub.py"
    stub.write_text(stub_source)
    bench = Path(experiments.__file__).parent
    out = tmp_path / "runs"
    proc = subprocess.Popen([sys.executable, "-c", _ORCHESTRATOR, str(bench), str(out), str(stub)])
    started = out / "hopper_ppo" / "started"
    for _ in range(1200):  # up to 60 s: the CI machine may be busy compiling beside it
        if started.exists():
            break
        time.sleep(0.05)
    assert started.exists()
    return proc, out, stub


def test_sigterm_to_the_experiments_process_stops_its_run_and_starts_no_more(tmp_path):
    proc, out, stub = _orchestrate(tmp_path, _STUB_RUN)
    proc.send_signal(signal.SIGTERM)
    assert proc.wait(timeout=30) == 0
    # The run got the signal (to checkpoint), its wall.json says why it stopped, and the queued
    # run was never started.
    assert (out / "hopper_ppo" / "got").read_text() == "SIGTERM"
    wall = json.loads((out / "hopper_ppo" / "wall.json").read_text())
    assert wall["returncode"] == 3 and not wall["finished"]
    assert wall["stopped_by_signal"] == "SIGTERM" and wall["stopped_at_deadline"] is False
    assert wall["command"].startswith(f"python {stub} preset=paper")
    assert not (out / "hopper_amf").exists()


_STUB_UNTIL_RELEASED = """
import pathlib, signal, sys, time
run_dir = pathlib.Path(next(a for a in sys.argv if a.startswith("run_dir="))[8:])
signal.signal(signal.SIGTERM, lambda *_: sys.exit(3))
(run_dir / "started").write_text("")
while not (run_dir.parent / "release").exists():
    time.sleep(0.05)
"""


def test_sigusr1_lets_the_running_run_finish_and_starts_no_more(tmp_path):
    proc, out, _ = _orchestrate(tmp_path, _STUB_UNTIL_RELEASED)
    proc.send_signal(signal.SIGUSR1)
    time.sleep(2.5)  # past the orchestrator's 1 s poll: the drain is seen before the run ends
    (out / "release").write_text("")
    assert proc.wait(timeout=30) == 0
    wall = json.loads((out / "hopper_ppo" / "wall.json").read_text())
    assert wall["returncode"] == 0 and wall["finished"] and wall["stopped_by_signal"] is None
    assert not (out / "hopper_amf").exists()


_STUB_SEGMENT = """
import pathlib, sys
args = dict(a.split("=", 1) for a in sys.argv[1:] if "=" in a)  # not a sweep's -m
run_dir = pathlib.Path(args.get("run_dir") or args["resume"])
with open(run_dir / "calls", "a") as calls:
    calls.write(" ".join(sys.argv[1:]) + "\\n")
if "resume" in args:
    sys.exit(0)
(run_dir / "checkpoints" / "24").mkdir(parents=True)
(run_dir / "checkpoints" / "32.orbax-checkpoint-tmp-1").mkdir()  # being written: not one
sys.exit(143)
"""


def test_resume_continues_a_stopped_run_from_its_checkpoint_and_skips_a_finished_one(tmp_path):
    stub = tmp_path / "stub.py"
    stub.write_text(_STUB_SEGMENT)
    out = tmp_path / "runs"
    go = lambda resume: experiments.run(  # noqa: E731
        ["hopper_ppo"], out, 1, 0, ["keep_checkpoints=2"], 5.0, (str(stub),), resume=resume
    )
    run_dir = out / "hopper_ppo"
    go(False)
    first = json.loads((run_dir / "wall.json").read_text())
    assert first["returncode"] == 143 and not first["finished"] and "segments" not in first
    go(True)
    calls = (run_dir / "calls").read_text().splitlines()
    assert calls[1] == f"resume={run_dir} progress=lines keep_checkpoints=2"
    wall = json.loads((run_dir / "wall.json").read_text())
    assert wall["finished"] and wall["returncode"] == 0
    assert [s["returncode"] for s in wall["segments"]] == [143, 0]
    assert wall["command"] == first["command"] and wall["started"] == first["started"]
    assert wall["wall_s"] == round(sum(s["wall_s"] for s in wall["segments"]), 1)
    assert wall["wall_s_complete"]
    go(True)  # finished: not started again
    assert len((run_dir / "calls").read_text().splitlines()) == 2


def test_resume_starts_afresh_without_a_checkpoint_and_resumes_a_killed_orchestrators_run(
    tmp_path,
):
    stub = tmp_path / "stub.py"
    stub.write_text(_STUB_SEGMENT)
    out = tmp_path / "runs"
    go = lambda: experiments.run(["hopper_ppo"], out, 1, 0, [], 5.0, (str(stub),), resume=True)  # noqa: E731
    run_dir = out / "hopper_ppo"
    go()  # nothing there: a fresh run
    assert (run_dir / "calls").read_text().startswith("preset=paper")
    # Its orchestrator killed before it wrote wall.json: the checkpoint is still resumed.
    (run_dir / "wall.json").unlink()
    go()
    assert (run_dir / "calls").read_text().splitlines()[1].startswith("resume=")
    wall = json.loads((run_dir / "wall.json").read_text())
    assert wall["finished"] and not wall["wall_s_complete"]
    assert wall["segments"][0]["wall_s"] is None
    assert wall["wall_s"] == wall["segments"][1]["wall_s"]


def test_resume_of_a_sweep_without_a_checkpoint_starts_it_afresh(tmp_path):
    """A sweep killed before its first checkpoint (its variant directory and segment mark
    left, no checkpoint) starts afresh with its own command, its wall.json one complete
    segment; one with a checkpoint in a variant's directory is resumed."""
    stub = tmp_path / "stub.py"
    stub.write_text(_STUB_SEGMENT)
    out = tmp_path / "runs"
    name = "sens_hopper_surprise_b0.002"
    run_dir = out / name
    (run_dir / "0").mkdir(parents=True)
    (run_dir / "0" / "config.yaml").write_text("env: {name: hopper}\n")
    (run_dir / "sweep.json").write_text(json.dumps({"variants": [{"index": 0, "dir": "0"}]}))
    mark = {"command": "python -m amf_jax.train -m ...", "started": "2026-12-18T05:00:44Z"}
    (run_dir / experiments.SEGMENT_MARK).write_text(json.dumps(mark))
    go = lambda: experiments.run([name], out, 1, 0, [], 5.0, (str(stub),), resume=True)  # noqa: E731
    go()
    calls = (run_dir / "calls").read_text().splitlines()
    # Afresh, replacing what the killed start wrote (the CLI refuses a fresh run over a run).
    fresh = [*experiments.SWEEPS[name], f"run_dir={run_dir}", "progress=lines", "overwrite=true"]
    assert calls == [" ".join(fresh)]
    wall = json.loads((run_dir / "wall.json").read_text())
    assert "segments" not in wall and wall["returncode"] == 143
    (run_dir / "0" / "checkpoints" / "24").mkdir(parents=True)
    go()
    assert (run_dir / "calls").read_text().splitlines()[1] == f"resume={run_dir} progress=lines"


_STUB_HANG = """
import pathlib, sys, time
args = dict(a.split("=", 1) for a in sys.argv[1:])
run_dir = pathlib.Path(args.get("run_dir") or args["resume"])
with open(run_dir / "calls", "a") as calls:
    calls.write(" ".join(sys.argv[1:]) + "\\n")
n = len((run_dir / "calls").read_text().splitlines())
if n == 1:  # the first segment stops with a checkpoint
    (run_dir / "checkpoints" / "24").mkdir(parents=True)
    sys.exit(143)
if n == 2:  # the second is still going when its orchestrator is killed
    time.sleep(60)
sys.exit(0)
"""


def test_a_segment_whose_orchestrator_was_killed_is_still_listed(tmp_path):
    stub = tmp_path / "stub.py"
    stub.write_text(_STUB_HANG)
    out = tmp_path / "runs"
    run_dir = out / "hopper_ppo"
    args = f"['hopper_ppo'], pathlib.Path({str(out)!r}), 1, 0, [], 5.0, ({str(stub)!r},)"
    code = f"import pathlib, experiments; experiments.run({args}, resume=True)"
    bench = Path(experiments.__file__).parent
    for segment in (1, 2):  # the first ends (wall.json), the second's orchestrator is killed
        orch = subprocess.Popen([sys.executable, "-c", code], cwd=bench)
        if segment == 1:
            assert orch.wait(timeout=60) == 0
            continue
        t0 = time.time()
        while len((run_dir / "calls").read_text().splitlines()) < 2 and time.time() - t0 < 60:
            time.sleep(0.1)
        time.sleep(0.5)
        orch.kill()  # SIGKILL: no wall.json for this segment
        orch.wait()
        subprocess.run(["pkill", "-KILL", "-f", str(stub)])
    assert json.loads((run_dir / "wall.json").read_text())["returncode"] == 143
    assert (run_dir / experiments.SEGMENT_MARK).exists()
    experiments.run(["hopper_ppo"], out, 1, 0, [], 5.0, (str(stub),), resume=True)
    wall = json.loads((run_dir / "wall.json").read_text())
    assert wall["finished"] and not wall["wall_s_complete"]
    assert [s["returncode"] for s in wall["segments"]] == [143, None, 0]
    lost = wall["segments"][1]
    assert lost["wall_s"] is None and lost["command"].endswith(f"resume={run_dir} progress=lines")
    assert lost["started"] is not None
    assert wall["wall_s"] == round(wall["segments"][0]["wall_s"] + wall["segments"][2]["wall_s"], 1)
    assert not (run_dir / experiments.SEGMENT_MARK).exists()


def test_wall_cell_is_a_lower_bound_when_a_segments_time_is_unknown(tmp_path):
    run = _run(tmp_path / "runs" / "h_ppo", "ppo", [1.0], 1000)
    wall = {"wall_s": 594.8, "finished": True, "device": "cpu", "wall_s_complete": False}
    (run / "wall.json").write_text(json.dumps(wall))
    header, _, row = report_tables.section_table(["h_ppo"], None, tmp_path / "runs").splitlines()
    cells = dict(zip(header.strip("| ").split(" | "), row.strip("| ").split(" | "), strict=True))
    assert cells["wall"] == "≥ 595 s"
    (run / "wall.json").write_text(json.dumps({**wall, "wall_s_complete": True}))
    header, _, row = report_tables.section_table(["h_ppo"], None, tmp_path / "runs").splitlines()
    assert " 595 s " in row and "≥" not in row


def test_device_cell_spans_every_segment_and_both_halves():
    one = {"device": "cpu", "parallel": 1}
    assert report_data.device_cell(one) == "cpu (1)"
    assert report_data.device_cell({}) == "? (1)"
    # humanoid_disagreement_1m: 8 started beside it, then 3, then 2 (the last segment's).
    segments = [{"device": "NVIDIA H200", "parallel": n} for n in (8, 3, 2)]
    wall = {"device": "NVIDIA H200", "parallel": 2, "segments": segments}
    assert report_data.device_cell(wall) == "NVIDIA H200 (2–8)"
    # A segment whose orchestrator was killed is listed with nothing known.
    lost = {"device": None, "parallel": None}
    assert (
        report_data.device_cell({**wall, "segments": [lost, *segments[1:]]}) == "NVIDIA H200 (2–3)"
    )
    halves = [{"device": "cpu", "parallel": 2}, {"device": "cpu", "parallel": 2, "segments": []}]
    assert report_data.device_cell({"device": "cpu", "parallel": 2, "halves": halves}) == "cpu (2)"
    mixed = [{"device": "cpu", "parallel": 1}, {"device": "NVIDIA H100", "parallel": 3}]
    assert report_data.device_cell({"segments": mixed}) == "NVIDIA H100 / cpu (1–3)"


def test_platforms_of_the_claims_table_count_every_segment(tmp_path):
    # The claims table's platform check reads the same segments as the device column: a run
    # resumed on another device is on two platforms, not on its last segment's alone.
    mixed = [{"device": "cpu", "parallel": 1}, {"device": "NVIDIA H100", "parallel": 3}]
    walls = {
        "a": {"device": "NVIDIA H100", "parallel": 3, "segments": mixed},
        "b": {"device": "cpu", "parallel": 2},
    }
    for name, wall in walls.items():
        (tmp_path / name).mkdir()
        (tmp_path / name / "wall.json").write_text(json.dumps(wall))
    assert report_data.devices(tmp_path, ["a"]) == {"cpu", "NVIDIA H100"}
    assert report_data.devices(tmp_path, ["b"]) == {"cpu"}
    # Without wall.json: run_info.json's devices, without the note the table cell carries.
    (tmp_path / "c").mkdir()
    starts = {"starts": [{"devices": ["cuda:0 NVIDIA H200"]}]}
    (tmp_path / "c" / "run_info.json").write_text(json.dumps(starts))
    assert report_data.devices(tmp_path, ["c"]) == {"cuda:0 NVIDIA H200"}


def test_behaviour_columns_from_the_last_rows(tmp_path):
    run = _run(tmp_path / "runs" / "h_amf", "amf", [10.0, 12.0], 2000)
    rows = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]

    def cells_of(rows):  # the run's table row, column -> cell, with `rows` as its metrics
        (run / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
        header, _, row = report_tables.section_table(
            ["h_amf"], None, tmp_path / "runs"
        ).splitlines()
        return dict(zip(header.strip("| ").split(" | "), row.strip("| ").split(" | "), strict=True))

    for r in rows:
        s = r["seed"]
        r["rollout/forward_velocity"] = 0.5 + s  # last rows: 0.5, 1.5
        r["episode_time_limit"] = 1.0 - s
        r["amf/q"] = [0.2, 0.8] if s == 0 else [1.0, 0.0]  # seed 1 one-hot
        r["intrinsic/ensemble_term"] = [3.0, 0.1] if s == 0 else [-1.0, 0.2]
        r["intrinsic/progress"] = [0.5, 0.02]
        r["intrinsic/largest_fraction"] = [0.9, 0.1] if s == 0 else [0.2, 0.8]
    cells = cells_of(rows)
    assert cells["forward velocity"] == f"1.00 ± {statistics.stdev([0.5, 1.5]):.2f}"  # 0.71
    assert cells["time-limit episodes"] == f"0.50 ± {statistics.stdev([1.0, 0.0]):.2f}"
    assert cells["min q"] == "0.100 (1/2 one-hot)"
    for r in rows:  # K = 3: one weight at 0 leaves two models, two at 0 a one-hot q
        r["amf/q"] = [0.2, 0.3, 0.5] if r["seed"] == 0 else [0.6, 0.0, 0.4]
    cells = cells_of(rows)
    assert cells["min q"] == "0.100 (0/2 one-hot, 1/2 with a q < 1e-3)"
    for r in rows:
        r["amf/q"] = [0.2, 0.3, 0.5] if r["seed"] == 0 else [0.0, 1.0, 0.0005]
    cells = cells_of(rows)
    assert cells["min q"] == "0.100 (1/2 one-hot, 1/2 with a q < 1e-3)"
    # seed 0: model 1 largest -> (3.0, 0.5); seed 1: model 2 -> (0.2, 0.02); means over seeds.
    # In brackets each seed's largest ensemble term over the models (3.0 and 0.2), min–max.
    assert cells["ensemble term / progress (largest, range over seeds)"] == "1.60 / 0.26 (0.2–3.0)"
    # A run made before these metrics has empty cells, not NaN.
    _run(tmp_path / "runs" / "h_old", "amf", [1.0], 1000)
    header, _, row = report_tables.section_table(["h_old"], None, tmp_path / "runs").splitlines()
    old = dict(zip(header.strip("| ").split(" | "), row.strip("|").split("|"), strict=True))
    assert old["forward velocity"].strip() == "" and old["min q"].strip() == ""


def test_welch_difference_ci_and_p_match_scipy():
    rng = np.random.default_rng(3)
    a, b = rng.normal(10.0, 2.0, 10), rng.normal(7.0, 5.0, 8)
    diff, low, high, p = report_stats.welch(a, b)
    ref = stats.ttest_ind(a, b, equal_var=False)
    ci = ref.confidence_interval(0.95)
    np.testing.assert_allclose(
        [diff, low, high, p], [a.mean() - b.mean(), ci.low, ci.high, ref.pvalue]
    )
    with_nan = report_stats.welch(np.append(a, np.nan), b)  # a seed without a return is left out
    np.testing.assert_allclose(with_nan, (diff, low, high, p))


def test_mean_std_is_the_sample_sigma_over_the_seeds_with_a_value():
    x = np.array([10.0, 12.0, 15.0, np.nan])  # the seed without a value is left out
    assert report_stats.mean_std(x) == f"{np.mean(x[:3]):.0f} ± {statistics.stdev(x[:3]):.0f}"
    assert report_stats.mean_std(x, ".2f") == "12.33 ± 2.52"  # ddof = 0 would give 2.05
    assert report_stats.sample_std(x) == pytest.approx(np.std(x[:3], ddof=1))
    assert report_stats.mean_std(np.array([7.0, np.nan])) == "7"  # one seed: no σ


def test_report_modules_import_no_circle_and_no_private_name_of_another():
    """benchmarks/report*.py: imports between them form no circle, none uses another's
    `_private` name, and none is over 400 lines."""
    bench = Path(report.__file__).parent
    paths = {p.stem: p for p in bench.glob("report*.py")}
    deps = {}
    for name, path in paths.items():
        text = path.read_text()
        assert len(text.splitlines()) <= 400, name
        tree = ast.parse(text)
        imports = [a for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names]
        imported = {a.name: a.asname or a.name for a in imports if a.name in paths}
        deps[name] = set(imported)
        local = set(imported.values())
        for node in ast.walk(tree):
            if isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name):
                private = node.value.id in local and node.attr.startswith("_")
                assert not private, f"{name} uses {node.value.id}.{node.attr}"

    def reaches(a, b, seen=()):
        return any(d == b or (d not in seen and reaches(d, b, (*seen, d))) for d in deps[a])

    assert not [name for name in deps if reaches(name, name)]


def test_claims_table_verdicts(tmp_path, monkeypatch):
    runs = tmp_path / "runs"
    _run(runs / "amf", "amf", [50.0, 52.0, 51.0, 49.0], 3000)
    _run(runs / "low", "ppo", [10.0, 12.0, 11.0, 9.0], 3000)
    _run(runs / "same", "ppo", [49.0, 53.0, 50.0, 51.0], 3000)
    _run(runs / "high", "ppo", [90.0, 91.0, 92.0, 93.0], 3000)
    for name in ("amf", "low", "same", "high"):
        (runs / name / "wall.json").write_text(json.dumps({"device": "cpu"}))
    _run(runs / "gpu", "ppo", [1.0, 2.0], 3000)
    (runs / "gpu" / "wall.json").write_text(json.dumps({"device": "H100"}))
    claims = [
        ("beats low", [("cpu", "amf", ["low"])]),
        ("beats low and same", [("cpu", "amf", ["low", "same"])]),
        ("beats same and high", [("cpu", "amf", ["same", "high"])]),
        ("no worse than same", [("cpu", "amf", ["same"], "not_worse")]),
        ("no worse than high", [("cpu", "amf", ["high"], "not_worse")]),
        ("mixed", [("cpu", "amf", ["gpu"])]),
        ("mixed, some missing", [("cpu", "amf", ["gpu", "nowhere"])]),
        ("missing", [("cpu", "amf", ["nowhere"])]),
        ("partial", [("cpu", "amf", ["low", "nowhere"])]),
        ("qualitative", None, "not run", "why not"),
    ]
    monkeypatch.setattr(report_claims, "CLAIMS", claims)
    rows = report_claims.claims_table(runs).splitlines()[2:]
    verdicts = [r.rsplit("**", 2)[1] for r in rows]
    assert verdicts == [
        "supported",
        "partly",
        "not supported",
        "supported",
        "not supported",
        "mixed platforms",
        "mixed platforms",
        "not run",
        "not run",
        "not run",
    ]
    diff, low, high, p = report_stats.welch(
        np.array([50.0, 52, 51, 49]), np.array([10.0, 12, 11, 9])
    )
    assert f"`low` {diff:+.0f} [{low:+.0f}, {high:+.0f}], p = {p:.2g}" in rows[0]
    assert "runs missing" not in rows[5] and "runs missing (2 of 3 made)" in rows[6]
    assert "runs missing (1 of 2 made)" in rows[7] and "`" not in rows[7].split("|")[5]
    # Runs missing: the comparisons made so far are shown, the verdict waits for the rest.
    assert f"`low` {diff:+.0f} [{low:+.0f}, {high:+.0f}], p = {p:.2g}" in rows[8]
    assert "runs missing (2 of 3 made): so far, no verdict" in rows[8]
    assert "why not" in rows[-1]


def test_brown_forsythe_is_the_anova_of_absolute_deviations_from_the_median():
    a, b = np.array([1.0, 2.0, 4.0, 3.0, 9.0]), np.array([10.0, -5.0, 30.0, 2.0])
    z = [np.abs(x - np.median(x)) for x in (a, b)]
    grand = np.concatenate(z).mean()
    between = sum(x.size * (x.mean() - grand) ** 2 for x in z)  # k - 1 = 1 degree of freedom
    within = sum(((x - x.mean()) ** 2).sum() for x in z) / (a.size + b.size - 2)
    expected = stats.f.sf(between / within, 1, a.size + b.size - 2)
    np.testing.assert_allclose(report_stats.brown_forsythe(a, b), expected, rtol=1e-12)
    np.testing.assert_allclose(report_stats.brown_forsythe(np.append(a, np.nan), b), expected)


def test_variance_claim_compares_the_envs_that_have_both_runs(tmp_path, monkeypatch):
    runs = tmp_path / "runs"
    tight, wide = [50.0, 51.0, 49.0, 50.5, 49.5, 50.0], [10.0, 90.0, 30.0, 70.0, 0.0, 100.0]
    _run(runs / "a_amf", "amf", tight, 3000)
    _run(runs / "a_module", "module", wide, 3000)
    _run(runs / "b_amf", "amf", wide, 3000)
    _run(runs / "b_module", "module", tight, 3000)
    _run(runs / "c_amf", "amf", tight, 3000)  # c's module was not run
    _run(runs / "d_amf", "amf", tight, 3000)
    _run(runs / "d_module", "module", wide, 3000)
    for name in ("a_amf", "a_module", "b_amf", "b_module", "c_amf", "d_amf"):
        (runs / name / "wall.json").write_text(json.dumps({"device": "cpu"}))
    (runs / "d_module" / "wall.json").write_text(json.dumps({"device": "H100"}))
    pairs = [(e.upper(), f"{e}_amf", f"{e}_module") for e in "abcd"]

    def verdict_and_row(pairs):
        monkeypatch.setattr(report_claims, "CLAIMS", [("variance", "variance", pairs)])
        row = report_claims.claims_table(runs).splitlines()[2]
        return row.rsplit("**", 2)[1], row

    verdict, row = verdict_and_row(pairs)
    assert verdict == "partly"  # smaller in A, larger in B; C has no module, D mixes platforms
    sa, sm = statistics.stdev(tight), statistics.stdev(wide)  # the sample σ
    p = report_stats.brown_forsythe(np.array(tight), np.array(wide))
    assert p < 0.05
    assert f"A (3,000 steps): σ `a_amf` {sa:.0f}, `a_module` {sm:.0f}, ratio {sa / sm:.2f}" in row
    assert f"p = {p:.2g}" in row and "D: mixed platforms" in row and "C (" not in row
    assert "2 of 4 envs compared (C: not run)" in row and row.split(" | ")[1] == "cpu"
    verdict, row = verdict_and_row(pairs[:1])
    assert verdict == "supported" and row.endswith("1 of 1 envs compared | **supported** |")
    assert verdict_and_row(pairs[1:2])[0] == "not supported"
    verdict, row = verdict_and_row(pairs[2:3])
    assert verdict == "not run" and "no protocol run" in row


def _sens_sweep(runs: Path, method: str, finals: dict, status="finished"):
    """`runs/sens_hopper_<method>/` with one variant per β of `finals` (β -> [15] final
    returns of seeds 0-14), each seed logging forward velocity `seed` on its rows."""
    sweep = runs / f"sens_hopper_{method}"
    variants = []
    for i, (beta, last) in enumerate(finals.items()):
        run_dir = sweep / str(i)
        run_dir.mkdir(parents=True)
        config = {
            "env": {"name": "hopper", "beta": beta},
            "method": {"name": method, "fusion": "alpha", "num_models": 2},
        }
        (run_dir / "config.yaml").write_text(yaml.safe_dump(config))
        rows = [
            {
                "iteration": it,
                "seed": s,
                "env_steps": 1000 * it,
                "episode_return": float(last[s]) if it == 2 else 1e6,  # only the last counts
                "rollout/forward_velocity": float(s),
            }
            for it in (1, 2)
            for s in range(15)
        ]
        (run_dir / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
        variants.append({"index": i, "dir": str(i), "values": {"env.beta": beta}, "status": status})
    (sweep / "sweep.json").write_text(json.dumps({"variants": variants}))


def _cells(table: str) -> list[dict]:
    lines = [line for line in table.splitlines() if line.startswith("|")]
    header = lines[0].strip("| ").split(" | ")
    return [dict(zip(header, line[2:-2].split(" | "), strict=True)) for line in lines[2:]]


def test_sensitivity_chooses_on_seeds_10_to_14_and_reports_seeds_0_to_9(tmp_path):
    assert report_beta.TABLE1_BETA == experiments.SENSITIVITY_BETAS[1]
    rng = np.random.default_rng(0)
    # AMF: β = 0.2 is best on seeds 10-14 (mean 300), β = 0.002 on seeds 0-9 (and on all 15).
    amf = {
        0.2: np.r_[rng.normal(100.0, 20.0, 10), np.full(5, 300.0)],
        0.02: np.r_[rng.normal(200.0, 20.0, 10), np.full(5, 200.0)],
        0.002: np.r_[rng.normal(900.0, 20.0, 10), np.full(5, 250.0)],
    }
    # Surprise: Table 1's β wins on seeds 10-14.
    surprise = {
        b: np.r_[rng.normal(150.0, 30.0, 10), np.full(5, s)]
        for b, s in ((0.2, 100.0), (0.02, 400.0), (0.002, 50.0))
    }
    _sens_sweep(tmp_path, "amf", amf)
    _sens_sweep(tmp_path, "surprise", surprise)
    table = report_beta.sensitivity_table("hopper", tmp_path)
    assert "seeds 10–14 is chosen" in table and "seeds 0–9 of every β are reported" in table
    rows = _cells(table)
    assert [(r["method"], r["β"]) for r in rows] == [
        ("amf", "**0.2**"),
        ("amf", "0.02 (Table 1)"),
        ("amf", "0.002"),
        ("surprise", "0.2"),
        ("surprise", "**0.02 (Table 1)**"),
        ("surprise", "0.002"),
    ]
    score = "selection score (seeds 10–14)"
    assert [r[score] for r in rows[:3]] == ["**300**", "200", "250"]
    for row, last in zip(rows, [*amf.values(), *surprise.values()], strict=True):
        reported = last[:10]
        sd = statistics.stdev(reported)
        assert row["final return (seeds 0–9)"] == f"{reported.mean():.0f} ± {sd:.0f}"
        assert row["forward velocity"] == "4.50 ± 3.03"  # seeds 0-9's 0..9, not 0..14's
        assert row["env steps"] == "2,000" and row["status"] == "finished"
    bullets = [line for line in table.splitlines() if line.startswith("- ")]
    welch_lines = [bullets[0], *bullets[2:]]
    assert bullets[0].startswith("- AMF, chosen β = 0.2 − Table 1's β (seeds 0–9")
    assert bullets[1] == "- Surprise: the chosen β is Table 1's 0.02"
    # AMF chosen − AMF Table 1's; AMF − Surprise at Table 1's β; each at its chosen β
    pairs = [(amf[0.2], amf[0.02]), (amf[0.02], surprise[0.02]), (amf[0.2], surprise[0.02])]
    assert len(bullets) == 4 and "(0.2, 0.02)" in welch_lines[2]
    for line, (a, b) in zip(welch_lines, pairs, strict=True):
        ref = stats.ttest_ind(a[:10], b[:10], equal_var=False)
        ci = ref.confidence_interval(0.95)
        diff = a[:10].mean() - b[:10].mean()
        assert line.endswith(
            f"{diff:+.0f} [{ci.low:+.0f}, {ci.high:+.0f}] (95 % CI), p = {ref.pvalue:.2g}"
        )


def test_sensitivity_without_runs_and_with_an_unfinished_sweep(tmp_path):
    empty = report_beta.sensitivity_table("hopper", tmp_path)
    assert empty.startswith("Selection protocol: three β") and "0.2, 0.02, 0.002" in empty
    assert empty.splitlines()[-2].startswith("| method | β |") and "AMF −" not in empty
    _sens_sweep(tmp_path, "amf", {b: np.arange(15.0) for b in (0.2, 0.02)}, "stopped")
    rows = _cells(report_beta.sensitivity_table("hopper", tmp_path))
    assert [r["β"] for r in rows] == ["0.2", "0.02 (Table 1)"]  # nothing chosen, no bold
    assert rows[0]["status"] == "stopped"


def test_sensitivity_progress_counts_finished_runs_and_names_the_missing_beta(tmp_path):
    sweeps = list(experiments.SENSITIVITY)
    assert len(sweeps) == 4 and len(experiments.SENSITIVITY_BETAS) == 3
    assert report_beta.sensitivity_progress(tmp_path) == (
        "Progress: 0 of 12 runs (sweep × β) have finished; still to run: "
        + "; ".join(f"`{name}` at β 0.2, 0.02, 0.002" for name in sweeps)
        + "."
    )
    _sens_sweep(tmp_path, "amf", {b: np.arange(15.0) for b in (0.2, 0.02, 0.002)})
    _sens_sweep(tmp_path, "surprise", {b: np.arange(15.0) for b in (0.2, 0.02)})
    record = json.loads((tmp_path / "sens_hopper_surprise" / "sweep.json").read_text())
    record["variants"][1]["status"] = "stopped"  # β 0.02 stopped, β 0.002 has no variant
    (tmp_path / "sens_hopper_surprise" / "sweep.json").write_text(json.dumps(record))
    line = report_beta.sensitivity_progress(tmp_path)
    assert line.startswith("Progress: 4 of 12 runs (sweep × β) have finished; still to run: ")
    assert "`sens_hopper_surprise` at β 0.02, 0.002" in line and "sens_hopper_amf`" not in line
    walker = [name for name in sweeps if "walker2d" in name]
    for name in walker:
        assert f"`{name}` at β 0.2, 0.02, 0.002" in line
        (tmp_path / name).mkdir()
        variants = [
            {"index": i, "values": {"env.beta": b}, "status": "finished"}
            for i, b in enumerate(experiments.SENSITIVITY_BETAS)
        ]
        (tmp_path / name / "sweep.json").write_text(json.dumps({"variants": variants}))
    record["variants"][1]["status"] = "finished"
    record["variants"].append({"index": 2, "values": {"env.beta": 0.002}, "status": "finished"})
    (tmp_path / "sens_hopper_surprise" / "sweep.json").write_text(json.dumps(record))
    assert report_beta.sensitivity_progress(tmp_path) == (
        "Progress: 12 of 12 runs (sweep × β) have finished; every sweep is whole."
    )


def _sens_part(src: Path, beta: float, last, status="finished") -> Path:
    """A part `src/sens_hopper_amf_b<β>/` as experiments.py leaves it: the sweep.json that
    amf_jax.sweep writes for that one-β program (no swept axis, so no β in its variant), its
    wall.json, and variant 0 with seeds 0-14 ending at `last`."""
    from amf_jax import sweep

    part = src / f"sens_hopper_amf_b{beta:g}"
    argv = [*experiments.SWEEPS[part.name], f"run_dir={part}"]
    plan = sweep.plan(argv)
    assert [c.env.beta for c in plan.configs] == [beta] and plan.variants[0]["values"] == {}
    plan.variants[0]["status"] = status
    _sens_sweep(src / "made", "amf", {beta: last})
    part.mkdir(parents=True)
    (src / "made" / "sens_hopper_amf" / "0").rename(part / plan.variants[0]["dir"])
    sweep.write_sweep(part, argv, plan)
    (part / "wall.json").write_text(json.dumps({"wall_s": 100 * beta}))
    return part


def test_sensitivity_parts_import_into_their_sweep_and_choose_once_all_are_in(tmp_path):
    """A sweep run one β per program (experiments.SENSITIVITY_PARTS) is imported as the whole
    sweep: variant i is the β at place i of SENSITIVITY_BETAS, the others are listed "not run",
    and nothing is chosen until all three are in; importing again changes nothing."""
    parts = experiments.SENSITIVITY_PARTS
    assert parts["sens_walker2d_amf_b0.02"] == ("sens_walker2d_amf", 1) and len(parts) == 12
    assert experiments.SWEEPS["sens_walker2d_amf_b0.02"] == tuple(
        o.replace("0.2,0.02,0.002", "0.02") for o in experiments.SWEEPS["sens_walker2d_amf"]
    )
    finals = {0.2: np.arange(15.0), 0.02: np.arange(15.0) + 50, 0.002: np.arange(15.0) + 9}
    src, dest = tmp_path / "src", tmp_path / "runs"
    for beta in (0.002, 0.2):
        _sens_part(src, beta, finals[beta])
    imported = experiments.import_runs(src, dest, every=1)
    sweep = dest / "sens_hopper_amf"
    assert sorted(imported) == [sweep / "0", sweep / "2"]
    assert sorted(p.name for p in sweep.iterdir()) == ["0", "2", "sweep.json"]
    assert sorted(p.name for p in (sweep / "2").iterdir()) == [
        "config.yaml",
        "metrics.jsonl.gz",
        "wall.json",
    ]
    assert json.loads((sweep / "2" / "wall.json").read_text()) == {"wall_s": 0.2}
    record = json.loads((sweep / "sweep.json").read_text())
    assert [v["status"] for v in record["variants"]] == ["finished", "not run", "finished"]
    assert [v["values"] for v in record["variants"]] == [{"env.beta": b} for b in finals]
    assert [v["dir"] for v in record["variants"]] == ["0", "1", "2"]
    assert list(record["parts"]) == ["0", "2"]  # by β, whatever the order of import
    assert record["parts"]["2"]["name"] == "sens_hopper_amf_b0.002"
    with pytest.raises(ValueError, match="variant 1 is not run"):
        experiments.select_variant(sweep, experiments.SENSITIVITY_SELECT)
    table = report_beta.sensitivity_table("hopper", dest)
    assert [r["β"] for r in _cells(table)] == ["0.2", "0.002"]  # nothing chosen yet
    assert "`sens_hopper_amf_b0.2`, `sens_hopper_amf_b0.002`" in table
    # The last part, from a tar: now the β best on seeds 10-14 is chosen, as in one sweep.
    _sens_part(tmp_path / "src2", 0.02, finals[0.02])
    experiments.pack(tmp_path / "src2", tmp_path / "p.tar.gz")
    experiments.import_runs(tmp_path / "p.tar.gz", dest, every=1)
    assert experiments.select_variant(sweep, experiments.SENSITIVITY_SELECT)["index"] == 1
    rows = _cells(report_beta.sensitivity_table("hopper", dest))
    assert [r["β"] for r in rows] == ["0.2", "**0.02 (Table 1)**", "0.002"]
    reported = finals[0.02][:10]
    assert rows[1]["final return (seeds 0–9)"] == (
        f"{np.mean(reported):.0f} ± {statistics.stdev(reported):.0f}"
    )
    first = (sweep / "sweep.json").read_bytes()
    experiments.import_runs(src, dest, every=1)
    assert (sweep / "sweep.json").read_bytes() == first


def test_a_sweep_made_of_parts_imports_again_whole_and_onto_itself(tmp_path):
    """An imported sweep of parts has no wall.json of its own: importing the directory that
    holds it (benchmarks/results/runs, say) again copies it whole, byte for byte, and onto
    itself changes nothing, while a sweep still going (no wall.json, plain metrics) stays out."""
    src, dest, again = tmp_path / "src", tmp_path / "runs", tmp_path / "again"
    for beta in (0.002, 0.2):
        _sens_part(src, beta, np.arange(15.0) + beta)
    experiments.import_runs(src, dest, every=1)
    assert not (dest / "sens_hopper_amf" / "wall.json").exists()

    def tree(root):
        return {str(p.relative_to(root)): p.read_bytes() for p in root.rglob("*") if p.is_file()}

    before = tree(dest)
    imported = experiments.import_runs(dest, again, every=1)
    assert sorted(imported) == [again / "sens_hopper_amf" / "0", again / "sens_hopper_amf" / "2"]
    assert tree(again) == before
    experiments.import_runs(dest, dest, every=1)
    assert tree(dest) == before
    _sens_sweep(tmp_path / "live", "amf", {0.2: np.arange(15.0)})  # going: no wall.json
    assert experiments.import_runs(tmp_path / "live", tmp_path / "none", every=1) == []


def test_a_bad_sensitivity_part_import_writes_nothing(tmp_path, capsys):
    """A part that is not its name's one-β program, a part without its sweep.json, and parts
    mixed with a whole sweep of the same name: one line, exit 2, nothing written."""
    last = np.arange(15.0)
    out = tmp_path / "runs"
    bad = _sens_part(tmp_path / "a", 0.2, last)
    record = json.loads((bad / "sweep.json").read_text())
    record["argv"] = [a.replace("env.beta=0.2", "env.beta=0.5") for a in record["argv"]]
    (bad / "sweep.json").write_text(json.dumps(record))
    (tmp_path / "b").mkdir()
    (_sens_part(tmp_path / "b", 0.02, last) / "sweep.json").unlink()
    _sens_part(tmp_path / "c", 0.2, last)
    _sens_sweep(tmp_path / "c", "amf", {0.2: last})
    (tmp_path / "c" / "sens_hopper_amf" / "wall.json").write_text("{}")
    for src, message in (
        ("a", "sens_hopper_amf_b0.2: not the one-β sweep env.beta=0.2"),
        ("b", "sens_hopper_amf_b0.02: a part without its sweep.json"),
        ("c", "sens_hopper_amf and its part sens_hopper_amf_b0.2 in one import"),
    ):
        capsys.readouterr()
        assert experiments.main(["--import", str(tmp_path / src), "--out", str(out)]) == 2
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and message in err, err
        assert not out.exists()
    # A whole sweep imported over one made of parts, and a part over a whole sweep.
    _sens_part(tmp_path / "d", 0.02, last)
    experiments.import_runs(tmp_path / "d", out, every=1)
    before = sorted(p.relative_to(out) for p in out.rglob("*"))
    (tmp_path / "c" / "sens_hopper_amf_b0.2").rename(tmp_path / "e")
    with pytest.raises(ValueError, match="was made of parts"):
        experiments.import_runs(tmp_path / "c", out, every=1)
    whole = tmp_path / "w"
    _sens_sweep(whole, "amf", {0.2: last})
    (whole / "sens_hopper_amf" / "wall.json").write_text("{}")
    experiments.import_runs(whole, tmp_path / "out2", every=1)
    with pytest.raises(ValueError, match="imported as one whole sweep"):
        experiments.import_runs(tmp_path / "d", tmp_path / "out2", every=1)
    assert sorted(p.relative_to(out) for p in out.rglob("*")) == before


def test_report_writes_the_sensitivity_sections(tmp_path):
    (tmp_path / "runs").mkdir()
    (tmp_path / "REPORT.md").write_text(
        "<!-- table:sens_hopper -->\nstale\n<!-- /table -->\n"
        "<!-- table:sens_walker2d -->\nstale\n<!-- /table -->\n"
    )
    assert report.main(["--results", str(tmp_path)]) == 0
    text = (tmp_path / "REPORT.md").read_text()
    assert "stale" not in text and text.count("Selection protocol: three β") == 2


def test_protocol_sections_and_claims_name_every_fig2_method():
    envs = [env for env, _, _ in report_claims.PROTOCOL_ENVS]
    assert envs == ["hopper", "walker2d", "ant", "halfcheetah", "humanoid", "inverted_pendulum"]
    for env, suffix, _ in report_claims.PROTOCOL_ENVS:
        names, reference = report.SECTIONS[f"protocol_{env}"]
        assert reference == f"{env}_amf{suffix}"
        assert all(n in experiments.EXPERIMENTS for n in names)
        assert len(names) == 8
        assert names == [f"{env}_{m}{suffix}" for m in experiments.FIG2_METHODS]


def test_platform_rows_names_the_first_row_to_differ_and_the_spread_at_the_last(tmp_path):
    a = _run(tmp_path / "a", "disagreement", [10.0, 20.0, 40.0], 3000)
    b = _run(tmp_path / "b", "disagreement", [10.0, 20.0, 40.0], 3000)
    rows = [json.loads(line) for line in (b / "metrics.jsonl").read_text().splitlines()]
    for r in rows:
        r["sps"] = 123.0  # a timing: never counted as a difference
    same = "".join(json.dumps(r) + "\n" for r in rows)
    (b / "metrics.jsonl").write_text(same)
    text = report_tables.platform_rows(a, b)
    assert "9 rows" in text and ", 9 agree" in text and text.endswith("timings.")
    # seed 1 at iteration 2, then every seed's last return
    for r in rows:
        if (r["seed"], r["iteration"]) == (1, 2):
            r["episode_length"] += 1.0
        if r["iteration"] == 3:
            r["episode_return"] *= {0: 1.1, 1: 0.5, 2: 1.0}[r["seed"]]
    (b / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    text = report_tables.platform_rows(a, b)
    assert ", 6 agree" in text  # (1, 2), (0, 3) and (1, 3) differ; seed 2 ends equal
    assert "iteration 2 (seed 1: return 3.0 against 3.0)" in text
    x, y = np.array([10.0, 20.0, 40.0]), np.array([11.0, 10.0, 40.0])
    rel = np.abs(x - y) / y
    assert f"{100 * np.median(rel):.1f} % in the median ({100 * rel.max():.1f} % at most)" in text
    p = stats.ttest_ind(x, y, equal_var=False).pvalue
    sx, sy = statistics.stdev(x), statistics.stdev(y)
    assert f"{x.mean():.0f} ± {sx:.0f} against {y.mean():.0f} ± {sy:.0f}" in text
    assert f"Welch p = {p:.2g})." in text
    assert report_tables.platform_rows(a, tmp_path / "none") == "`none` is not run."
