"""The orchestrator of benchmarks/experiments.py: `run` starts named runs as `amf_jax.train`
processes, `parallel` at a time on the one device, stops them at a deadline or on SIGINT/SIGTERM,
starts no more of them on SIGUSR1, resumes those stopped with a checkpoint, and writes each run
directory's `wall.json`.
"""

import json
import os
import shlex
import signal
import subprocess
import sys
import time
from pathlib import Path

from experiments_table import merge_overrides, overrides_of

from amf_jax.variants import SWEEP_FILE


def _device() -> str:
    try:
        out = subprocess.run(
            ["nvidia-smi", "--query-gpu=name", "--format=csv,noheader"],
            capture_output=True,
            text=True,
            check=True,
        )
        return out.stdout.strip().splitlines()[0]
    except (OSError, subprocess.CalledProcessError, IndexError):
        return "cpu"


def _stop(proc: subprocess.Popen, grace: float) -> None:
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(timeout=grace)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


_STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)


def run(
    names,
    out: Path,
    parallel: int,
    deadline: float,
    extra: list[str],
    grace: float,
    program: tuple[str, ...] = ("-m", "amf_jax.train"),
    resume: bool = False,
):
    """Run the named experiments, `parallel` at a time, until done, the deadline, or SIGINT/
    SIGTERM to this process: those stop the runs as the deadline does (each checkpoints, gets
    its wall.json) and start no more. SIGUSR1 drains the queue: the running runs go on to
    their end and no queued one starts (`kill -USR1 PID`, to free the device for something
    else). With `resume`, a run stopped with a checkpoint continues from it and a finished one
    is skipped (`_resumable`)."""
    received: list[int] = []
    drain: list[int] = []
    handlers = {s: signal.signal(s, lambda n, _: received.append(n)) for s in _STOP_SIGNALS}
    handlers[signal.SIGUSR1] = signal.signal(signal.SIGUSR1, lambda n, _: drain.append(n))
    try:
        _run(names, out, parallel, deadline, extra, grace, program, received, drain, resume)
    finally:
        for sig, handler in handlers.items():
            signal.signal(sig, handler)


def _resumable(run_dir: Path) -> tuple[str, dict]:
    """("finished" | "resume" | "fresh", the run's wall.json or {}): a run resumes when it
    has a complete checkpoint, the one `amf_jax.train resume=` would restore (a sweep: when
    one of its variants' directories has one), and its wall.json, if any (a killed
    orchestrator leaves none), does not say it finished. Without a checkpoint it starts
    afresh, as `resume=` would, and its wall.json then lists no segment of the lost start."""
    from amf_jax import checkpoint  # only with --resume: jax and orbax take seconds to import

    wall = run_dir / "wall.json"
    record = json.loads(wall.read_text()) if wall.exists() else {}
    if record.get("finished"):
        return "finished", record
    dirs = [run_dir]
    sweep = run_dir / SWEEP_FILE
    if sweep.exists():  # a sweep: `resume=` continues its programs from their variants' dirs
        dirs = [run_dir / var["dir"] for var in json.loads(sweep.read_text())["variants"]]
    has = any(checkpoint.latest_step(d) is not None for d in dirs)
    return ("resume" if has else "fresh"), record


def _run(names, out, parallel, deadline, extra, grace, program, received, drain, resume=False):
    start = time.time()
    device = _device()
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    if parallel > 1:
        env["XLA_PYTHON_CLIENT_MEM_FRACTION"] = f"{0.9 / parallel:.3f}"
    queue = list(names)
    running: dict[str, tuple[subprocess.Popen, float, dict, object]] = {}
    # name -> (wall.json of the segments before this one, the SEGMENT_MARK a killed
    # orchestrator left or None)
    earlier: dict[str, tuple[dict, dict | None]] = {}
    while queue or running:
        if drain and queue:
            print(
                f"[{time.time() - start:6.0f} s] drain: not starting {' '.join(queue)}", flush=True
            )
            queue.clear()
        while queue and len(running) < parallel:
            name = queue.pop(0)
            run_dir = out / name
            state, previous = _resumable(run_dir) if resume else ("fresh", {})
            if state == "finished":
                print(f"[{time.time() - start:6.0f} s] skip  {name}: finished", flush=True)
                continue
            # --resume restarts a run without a checkpoint afresh: what it wrote is replaced.
            restart = ["overwrite=true"] if resume and run_dir.exists() else []
            run_dir.mkdir(parents=True, exist_ok=True)
            if state == "resume":
                mark = run_dir / SEGMENT_MARK  # left by a segment killed before wall.json
                earlier[name] = (previous, json.loads(mark.read_text()) if mark.exists() else None)
                overrides = [f"resume={run_dir}", "progress=lines", *extra]
            else:
                overrides = merge_overrides(
                    overrides_of(name, out),
                    [f"run_dir={run_dir}", "progress=lines", *restart, *extra],
                )
            cmd = [sys.executable, *program, *overrides]
            log = open(run_dir / "log.txt", "a" if state == "resume" else "w")
            print(f"[{time.time() - start:6.0f} s] start {name}: {shlex.join(cmd)}", flush=True)
            proc = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, env=env)
            t0 = time.time()
            head = {  # this segment's fields known at its start (wall.json's and the mark's)
                "command": "python " + shlex.join(cmd[1:]),
                "device": device,
                "started": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime(t0)),
                "parallel": parallel,
            }
            running[name] = (proc, t0, head, log)
            mark = {**head, "returncode": None, "wall_s": None}
            (run_dir / SEGMENT_MARK).write_text(json.dumps(mark, indent=2))
        time.sleep(1.0)
        over = bool(received) or bool(deadline and time.time() - start > deadline)
        for name, (proc, t0, head, log) in list(running.items()):
            if over:
                _stop(proc, grace)
            if proc.poll() is None:
                continue
            t1 = time.time()
            log.close()
            record = {
                "name": name,
                "command": head["command"],
                "device": head["device"],
                "returncode": proc.returncode,
                "finished": proc.returncode == 0,
                "wall_s": round(t1 - t0, 1),
                "started": head["started"],
                "parallel": head["parallel"],
                "stopped_at_deadline": over and not received,
                "stopped_by_signal": signal.Signals(received[0]).name if received else None,
            }
            if name in earlier:
                previous, lost = earlier.pop(name)
                record = _with_segments(previous, record, lost)
            (out / name / "wall.json").write_text(json.dumps(record, indent=2))
            (out / name / SEGMENT_MARK).unlink(missing_ok=True)
            print(
                f"[{t1 - start:6.0f} s] done  {name}: rc {proc.returncode}, {t1 - t0:.0f} s",
                flush=True,
            )
            del running[name]
        if over:
            queue.clear()


_SEGMENT = ("command", "device", "returncode", "wall_s", "started", "parallel")
# Written into a run's directory when a segment starts and removed once its wall.json is
# written: one left behind is a segment whose orchestrator was killed (SIGKILL, the machine
# taken back), so a resumed run still lists it, with unknown wall time.
SEGMENT_MARK = "segment.json"


def _with_segments(previous: dict, record: dict, lost: dict | None = None) -> dict:
    """The wall.json of a resumed run: this segment's record, with `segments` listing every
    segment (the earlier ones first; one that left no wall.json, its orchestrator killed,
    is listed with unknown wall time: from its SEGMENT_MARK `lost` when there is one, else
    as a segment of which nothing is known), `wall_s` the sum of the known ones and `started`
    the first one's start."""
    if previous.get("segments"):
        segments = previous["segments"]
    elif previous or lost is None:
        segments = [{k: previous.get(k) for k in _SEGMENT}]
    else:
        segments = []
    if lost is not None:
        segments = [*segments, {k: lost.get(k) for k in _SEGMENT}]
    segments = [*segments, {k: record[k] for k in _SEGMENT}]
    known = [s["wall_s"] for s in segments if s["wall_s"] is not None]
    return {
        **record,
        "command": segments[0]["command"] or record["command"],
        "started": segments[0]["started"] or record["started"],
        "wall_s": round(sum(known), 1),
        "wall_s_complete": len(known) == len(segments),
        "segments": segments,
    }
