"""Progress display of the host loop: a rich progress bar on a terminal, plain lines otherwise.

`make(mode, total_steps, total_iterations, warmup, done_steps, num_seeds)`: mode `auto` picks
`bar` when stdout is a terminal and `lines` when it is not (a log file, CI, a pipe); `off`
shows nothing. The display goes through three phases: `compiling` (from `make` until `begin`,
the first compile of the init and chunk programs), `warm-up i/B` (the replay warm-up, no
training steps yet) and training.

The rate shown is the real one: training env steps (all seeds) per second of wall time over
the last `RATE_WINDOW_S`, measured between the host loop's updates, so it includes what the
host does between chunks (logging, checkpoints) and not only the compiled chunk (the `sps` of
`metrics.jsonl`). The bar fits 80 columns.
"""

import datetime
import sys
import time

from rich import progress
from rich.text import Text

from amf_jax import logging as log_lib

MODES = ("auto", "bar", "lines", "off")
RATE_WINDOW_S = 60.0
WIDTH = 80  # the bar's line never grows past this many columns


def si(value: float | None) -> str:
    """A count in at most 5 characters: 999, 1.23k, 12.3k, 123k, 1.00M, 12.3M."""
    if value is None:
        return "-"
    for scale, suffix in ((1e9, "G"), (1e6, "M"), (1e3, "k")):
        v = value / scale
        if abs(v) >= 0.9995:
            digits = 2 if abs(v) < 9.995 else 1 if abs(v) < 99.95 else 0
            return f"{v:.{digits}f}{suffix}"
    return f"{value:.0f}"


def clock(seconds: float | None) -> str:
    if seconds is None or seconds != seconds or seconds == float("inf"):
        return "-:--:--"
    s = int(seconds)
    return f"{s // 3600}:{s // 60 % 60:02d}:{s % 60:02d}"


class Rate:
    """Training env steps per second of wall time over the last `window` seconds.

    `add(t, steps)` after each update; `reset(t, steps)` where training (re)starts, so the
    compile and the warm-up do not count as slow training.
    """

    def __init__(self, window: float = RATE_WINDOW_S):
        self.window = window
        self._samples: list[tuple[float, float]] = []

    def reset(self, t: float, steps: float) -> None:
        self._samples = [(t, steps)]

    def add(self, t: float, steps: float) -> None:
        self._samples.append((t, steps))
        # Keep one sample at or before the window's start, so the window is always covered.
        while len(self._samples) > 2 and self._samples[1][0] <= t - self.window:
            self._samples.pop(0)

    def value(self) -> float | None:
        if len(self._samples) < 2:
            return None
        (t0, s0), (t1, s1) = self._samples[0], self._samples[-1]
        return (s1 - s0) / (t1 - t0) if t1 > t0 else None


class _Display:
    """What Lines and Bar share: the phase, the real rate and the ETA."""

    def __init__(self, total_steps, total_iterations, warmup, done_steps, num_seeds):
        self._total_steps, self._total_iterations = total_steps, total_iterations
        self._warmup, self._seeds = warmup, num_seeds
        self._steps = done_steps
        self._rate = Rate()
        self._t0 = time.perf_counter()

    def begin(self) -> None:
        """The programs are compiled: training (or the warm-up) starts now."""
        self._rate.reset(time.perf_counter(), self._steps)

    def _advance(self, row: dict | None) -> None:
        now = time.perf_counter()
        if row is None:  # warm-up: no training steps yet
            self._rate.reset(now, self._steps)
        else:
            self._steps = row["env_steps"]
            self._rate.add(now, self._steps)

    def rate(self) -> float | None:
        """Training env steps per second, all seeds together."""
        per_seed = self._rate.value()
        return None if per_seed is None else per_seed * self._seeds

    def eta(self) -> float | None:
        per_seed = self._rate.value()
        if not per_seed:
            return None
        return max(0.0, self._total_steps - self._steps) / per_seed


class Lines(_Display):
    """One `logging.headline` per chunk (its `sps` the real rate), and warm-up progress."""

    def __init__(
        self, total_steps, total_iterations, warmup, done_steps=0, num_seeds=1, stream=None
    ):
        super().__init__(total_steps, total_iterations, warmup, done_steps, num_seeds)
        self._stream = stream or sys.stdout

    def update(self, row: dict | None, iteration: int) -> None:
        self._advance(row)
        if row is None:
            print(f"warm-up {iteration}/{self._warmup}", file=self._stream, flush=True)
        else:
            log_lib.headline({**row, "sps": self.rate()}, self._total_iterations, self._stream)

    def note(self, text: str) -> None:
        print(text, file=self._stream, flush=True)

    def close(self) -> None:
        pass


class Off(Lines):
    def update(self, row: dict | None, iteration: int) -> None:
        pass

    def note(self, text: str) -> None:
        pass


class Bar(_Display):
    """A rich progress bar over training env steps (per seed), one line of at most 80 columns:

    `train  ━━━━━━━━━━  412k/1.00M  2.9k/s  eta 0:03:12  R 1234.5  α 0.000123`

    The first field says `compiling` (with the elapsed time, the bar pulsing) until `begin`,
    then `warm-up i/B`, then `train`.
    """

    def __init__(
        self, total_steps, total_iterations, warmup, done_steps=0, num_seeds=1, console=None
    ):
        super().__init__(total_steps, total_iterations, warmup, done_steps, num_seeds)
        self._progress = progress.Progress(
            progress.TextColumn("{task.description:<13}"),
            progress.BarColumn(bar_width=10),
            progress.TextColumn("{task.fields[steps]:>11}"),
            progress.TextColumn("{task.fields[rate]:>7}"),
            _TimeColumn(),
            progress.TextColumn("{task.fields[stats]}"),
            refresh_per_second=4,
            console=console,
        )
        self._progress.start()
        # While compiling the bar pulses and the elapsed time ticks (rich redraws from its own
        # thread while XLA compiles).
        self._task = self._progress.add_task(
            "compiling", total=None, steps="", rate="", time=None, stats=""
        )
        self._fields = {}

    def begin(self) -> None:
        super().begin()
        self._show(f"warm-up 0/{self._warmup}" if self._steps == 0 and self._warmup else "train")

    def _show(self, description: str, row: dict | None = None) -> None:
        fmt = log_lib.fmt_value
        if row is not None:
            self._fields = {
                "stats": f"R {fmt(row.get('episode_return'), '.1f')}  "
                f"α {fmt(_scalar(row.get('amf/alpha')), '.3g')}"
            }
        rate = self.rate()
        self._progress.update(
            self._task,
            description=description,
            total=self._total_steps,
            completed=self._steps,
            steps=f"{si(self._steps)}/{si(self._total_steps)}",
            rate=f"{si(rate)}/s",
            time=f"eta {clock(self.eta())}",
            stats=self._fields.get("stats", ""),
        )

    def update(self, row: dict | None, iteration: int) -> None:
        self._advance(row)
        if row is None:
            self._show(f"warm-up {iteration}/{self._warmup}")
        else:
            self._show("train", row)

    def note(self, text: str) -> None:
        self._progress.console.print(text, highlight=False)

    def close(self) -> None:
        self._progress.stop()


class _TimeColumn(progress.ProgressColumn):
    """The elapsed time while compiling (`time` field None), else the `time` field (the ETA)."""

    def render(self, task) -> Text:
        shown = task.fields["time"]
        return Text(f"{clock(task.elapsed) if shown is None else shown:>12}")


def _scalar(value):
    """α as one number: the mean when a method learns several (a list)."""
    if isinstance(value, list):
        present = [v for v in value if v is not None]
        return sum(present) / len(present) if present else None
    return value


def make(
    mode: str,
    total_steps: int,
    total_iterations: int,
    warmup: int,
    done_steps: int = 0,
    num_seeds: int = 1,
):
    if mode == "auto":
        mode = "bar" if sys.stdout.isatty() else "lines"
    cls = {"bar": Bar, "lines": Lines}.get(mode, Off)
    return cls(total_steps, total_iterations, warmup, done_steps, num_seeds)


class Sweep:
    """A sweep's program as a whole: iterations, env steps/s over all lanes, ETA, and the best
    and worst variant's return (mean over its seeds). Modes as `make`'s."""

    def __init__(self, mode: str, total: int, num_v: int, num_s: int, label: str, indices):
        if mode == "auto":
            mode = "bar" if sys.stdout.isatty() else "lines"
        self._mode, self._total, self._num_s = mode, total, num_s
        self._lanes, self._label, self._indices = num_v * num_s, label, list(indices)
        self._bar = None
        if mode == "bar":
            self._bar = progress.Progress(
                progress.TextColumn("[bold]{task.description}"),
                progress.BarColumn(),
                progress.MofNCompleteColumn(),
                progress.TextColumn("it  {task.fields[sps]} env steps/s"),
                progress.TimeRemainingColumn(),
                progress.TextColumn("{task.fields[spread]}"),
                refresh_per_second=4,
            )
            self._bar.start()
            self._task = self._bar.add_task(label, total=total, sps="-", spread="")

    def spread(self, means: list) -> str:
        """`return best R (variant i) worst R (variant j)` over the variants logged."""
        got = [
            (m["episode_return"], i)
            for m, i in zip(means, self._indices, strict=True)
            if m is not None and m.get("episode_return") is not None
        ]
        if not got:
            return "return -"
        (best, i), (worst, j) = max(got), min(got)
        return f"return best {best:.1f} (variant {i}) worst {worst:.1f} (variant {j})"

    def update(self, means: list, done: int, seconds_per_iteration: float) -> None:
        """After a chunk: `means` per variant (a seed mean row, or None), the iteration."""
        rows = [m for m in means if m is not None]
        # A row's sps is one variant's (its seeds'); the sweep's is that times the variants.
        sps = f"{rows[0]['sps'] * self._lanes / self._num_s:.0f}" if rows else "-"
        eta = datetime.timedelta(seconds=round((self._total - done) * seconds_per_iteration))
        if self._bar is not None:
            self._bar.update(self._task, completed=done, sps=sps, spread=self.spread(means))
        elif self._mode == "lines":
            steps = f"steps {rows[0]['env_steps']}" if rows else "warm-up"
            print(
                f"{self._label}  it {done}/{self._total}  {steps}  {self.spread(means)}  "
                f"sps {sps} ({self._lanes} lanes)  ETA {eta}",
                flush=True,
            )

    def note(self, text: str) -> None:
        if self._bar is not None:
            self._bar.console.print(text)
        elif self._mode != "off":
            print(text, flush=True)

    def close(self) -> None:
        if self._bar is not None:
            self._bar.stop()
