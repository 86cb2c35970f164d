"""What a fault leaves behind: the libraries' output during a checkpoint save, held back, and
the log file that the command line's one-line error names.

While orbax writes a checkpoint, its writer threads log through absl, tensorstore reports its
callbacks on a closed event loop through `sys.unraisablehook`, and native code writes to file
descriptor 2. `quiet()` takes all of these for the length of a save (and, after a failed one,
until its threads fall silent) and then restores them: a save that succeeds hands what it
took back to stderr, one that fails attaches it to the exception, so the fault ends with the
project's own line. `write_log` puts the exception's traceback and that output into
`RUN_DIR/fault.log`. `hold_signals()` keeps SIGINT/SIGTERM from acting in the middle of a save
and delivers them once it is over.

Nothing here is traced: the host loop calls it between chunks.
"""

import contextlib
import datetime
import gc
import logging
import os
import signal
import sys
import tempfile
import threading
import time
import traceback
from pathlib import Path

LOG = "fault.log"  # in the run directory
# orbax logs through absl's logger; asyncio logs the failed tasks of orbax's closed loops.
LOGGERS = ("absl", "orbax", "asyncio")
SETTLE_S = 0.5  # after a failed save: wait until its threads have been silent this long,
SETTLE_MAX_S = 5.0  # but no longer than this
_ATTR = "_amf_jax_library_output"  # where `quiet` leaves the output on the exception


class _Taken:
    """The text taken so far, from any thread, and when the last of it came."""

    def __init__(self):
        self._parts: list[str] = []
        self._lock = threading.Lock()
        self.last = time.monotonic()

    def add(self, text: str) -> None:
        with self._lock:
            self._parts.append(text)
            self.last = time.monotonic()

    def text(self) -> str:
        with self._lock:
            return "".join(self._parts)


class _Handler(logging.Handler):
    def __init__(self, taken: _Taken):
        super().__init__()
        self._taken = taken
        self.setFormatter(logging.Formatter("%(levelname)s:%(name)s:%(message)s"))

    def emit(self, record: logging.LogRecord) -> None:
        self._taken.add(self.format(record) + "\n")


def _exception_text(exc_type, value, tb, head: str = "") -> str:
    return head + "".join(traceback.format_exception(exc_type, value, tb))


@contextlib.contextmanager
def _loggers(taken: _Taken):
    saved = {}
    for name in LOGGERS:
        logger = logging.getLogger(name)
        saved[name] = (logger.handlers[:], logger.propagate)
        logger.handlers, logger.propagate = [_Handler(taken)], False
    try:
        yield
    finally:
        for name, (handlers, propagate) in saved.items():
            logger = logging.getLogger(name)
            logger.handlers, logger.propagate = handlers, propagate


@contextlib.contextmanager
def _hooks(taken: _Taken):
    def unraisable(u):
        head = f"{u.err_msg or 'Exception ignored in'}: {u.object!r}\n"
        taken.add(_exception_text(u.exc_type, u.exc_value, u.exc_traceback, head))

    def thread(a):
        head = f"Exception in thread {a.thread.name if a.thread else '?'}:\n"
        taken.add(_exception_text(a.exc_type, a.exc_value, a.exc_traceback, head))

    old = sys.unraisablehook, threading.excepthook
    sys.unraisablehook, threading.excepthook = unraisable, thread
    try:
        yield
    finally:
        sys.unraisablehook, threading.excepthook = old


@contextlib.contextmanager
def _fd2(taken: _Taken):
    """File descriptor 2 into an unnamed temporary file (native code's output)."""
    try:
        sink = tempfile.TemporaryFile()
        saved = os.dup(2)
    except OSError:  # no temporary file to be had: native output goes where it went
        yield
        return
    for stream in (sys.stderr, sys.__stderr__):
        with contextlib.suppress(Exception):
            stream.flush()
    os.dup2(sink.fileno(), 2)
    try:
        yield
    finally:
        with contextlib.suppress(Exception):
            sys.__stderr__.flush()
        os.dup2(saved, 2)
        os.close(saved)
        sink.seek(0)
        text = sink.read().decode("utf-8", "replace")
        sink.close()
        if text:
            taken.add(text)


@contextlib.contextmanager
def quiet():
    """Hold back absl/orbax logging, unraisable and thread exceptions and file descriptor 2.

    On success what was held back is written to stderr as it would have been; on an exception
    it is attached to it (`library_output`), after waiting (at most `SETTLE_MAX_S`) until the
    failed operation's threads have been silent for `SETTLE_S` and collecting its garbage."""
    taken = _Taken()
    try:
        with _loggers(taken), _hooks(taken), _fd2(taken):
            try:
                yield
            except BaseException:
                deadline = time.monotonic() + SETTLE_MAX_S
                while time.monotonic() < deadline and time.monotonic() - taken.last < SETTLE_S:
                    time.sleep(0.05)
                # The failed tasks of the closed loops log "Task exception was never
                # retrieved" when collected: collect them now, while that is taken.
                gc.collect()
                raise
    except BaseException as err:
        with contextlib.suppress(AttributeError, TypeError):
            setattr(err, _ATTR, library_output(err) + taken.text())
        raise
    if taken.text():
        sys.stderr.write(taken.text())


def library_output(err: BaseException) -> str:
    """What the libraries printed while `err` was raised inside `quiet()` ("" if nothing)."""
    return getattr(err, _ATTR, "")


@contextlib.contextmanager
def hold_signals(signums=(signal.SIGINT, signal.SIGTERM)):
    """SIGINT/SIGTERM arriving inside are recorded, then delivered in order to the handlers
    they had once inside is over (a second Ctrl-C cannot cut a save short). Only in the main
    thread; elsewhere a no-op."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    arrived: list[int] = []
    old = {s: signal.signal(s, lambda signum, frame: arrived.append(signum)) for s in signums}
    try:
        yield
    finally:
        for s, handler in old.items():
            signal.signal(s, handler)
        for s in arrived:
            signal.raise_signal(s)


def mute_stderr() -> None:
    """Send what is still written to stderr (file descriptor 2) to /dev/null: for a process
    that has printed its last line and exits, so that the libraries' teardown (tasks of a
    failed save collected at exit) adds nothing after it."""
    with contextlib.suppress(Exception):
        sys.stderr.flush()
    with contextlib.suppress(OSError):
        null = os.open(os.devnull, os.O_WRONLY)
        os.dup2(null, 2)
        os.close(null)


def write_log(run_dir: str | Path, err: BaseException) -> Path | None:
    """Append `err`'s traceback and the libraries' output to `run_dir/fault.log`, or, where that
    cannot be written (a full disk, a read-only directory), to a file in the temporary
    directory. Returns the file written, or None if neither could be."""
    stamp = datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds")
    text = f"--- {stamp} pid {os.getpid()}: {type(err).__name__}\n" + "".join(
        traceback.format_exception(err)
    )
    if library_output(err):
        text += "--- what the libraries printed meanwhile:\n" + library_output(err)
    fallback = Path(tempfile.gettempdir()) / f"amf_jax-{os.getpid()}-{LOG}"
    for path in (Path(run_dir) / LOG, fallback):
        existed = path.exists()
        try:
            with open(path, "a", encoding="utf-8") as f:
                f.write(text)
                f.flush()
                os.fsync(f.fileno())
            return path
        except OSError:
            if not existed:
                with contextlib.suppress(OSError):
                    path.unlink()
    return None
