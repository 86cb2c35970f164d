"""SIGINT/SIGTERM while a program compiles: one line on stderr and an exit at once.

XLA compiles inside one C++ call, and Python runs its signal handlers only between bytecodes
of the main thread, so a handler (or KeyboardInterrupt) would wait for the compile to return.
`exit_on_signal` has the C-level handler wake a thread instead (`signal.set_wakeup_fd`): the
thread calls `cleanup` (undo what the start wrote), prints the line and ends the process with
exit code 128 + the signal's number, while the compile is still running.
"""

import contextlib
import os
import signal
import sys
import threading
from collections.abc import Callable
from pathlib import Path

SIGNALS = (signal.SIGINT, signal.SIGTERM)


@contextlib.contextmanager
def exit_on_signal(line: Callable[[str], str], cleanup: Callable[[], None]):
    """Inside: SIGINT or SIGTERM runs `cleanup()`, prints `line(signal name)` on stderr and
    exits with 128 + its number (`os._exit`: no Python cleanup, the compile is abandoned).
    Outside the main thread it does nothing (signals reach only the main thread)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    read_fd, write_fd = os.pipe()
    os.set_blocking(write_fd, False)
    received: list[int] = []
    closing, left = threading.Lock(), threading.Event()

    def watch():
        data = os.read(read_fd, 1)
        with closing:
            if not data or left.is_set():  # the block was left meanwhile
                return
            try:
                cleanup()
            finally:
                name = signal.Signals(data[0]).name
                print(line(name), file=sys.stderr, flush=True)
                os._exit(128 + data[0])

    old_fd = signal.set_wakeup_fd(write_fd, warn_on_full_buffer=False)
    note = lambda signum, frame: received.append(signum)  # noqa: E731
    old = {sig: signal.signal(sig, note) for sig in SIGNALS}
    thread = threading.Thread(target=watch, name="exit_on_signal", daemon=True)
    thread.start()
    try:
        yield
    finally:
        with closing:
            left.set()
            signal.set_wakeup_fd(old_fd)
            for sig, handler in old.items():
                signal.signal(sig, handler)
            os.close(write_fd)  # the watcher reads end-of-file and returns
        thread.join()
        os.close(read_fd)
        if received:  # arrived as the block was left: the caller's handlers take it
            signal.raise_signal(received[0])


def nothing_written(run_dir: Path) -> Callable[[str], str]:
    """The line of a stop while the first program of a fresh run or sweep compiles."""
    return lambda name: (
        f"amf_jax.train: {name} while compiling: stopped before the first iteration; "
        f"nothing written to {run_dir}"
    )


def sweep_resumable(run_dir: Path, label: str) -> Callable[[str], str]:
    """The line of a stop while a later program of a sweep (or one of a resumed sweep)
    compiles: `resume=run_dir` continues the sweep."""
    return lambda name: (
        f"amf_jax.train: {name} while compiling {label}: stopped; resume={run_dir} continues "
        "the sweep"
    )
