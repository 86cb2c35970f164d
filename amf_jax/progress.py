"""Progress display of the host loop: a rich progress bar on a terminal, plain lines otherwise.

`make(mode, total_steps, total_iterations)`: mode `auto` picks `bar` when stdout is a terminal
and `lines` when it is not (a log file, CI, a pipe); `off` shows nothing. The bar shows
training env steps, steps/s, ETA and the latest return and α; a line is `logging.headline`.
"""

import sys
from typing import IO

from amf_jax import logging as log_lib

MODES = ("auto", "bar", "lines", "off")


class Lines:
    """One `logging.headline` per chunk, and warm-up progress while the buffer fills."""

    def __init__(self, total_iterations: int, warmup: int, stream: IO[str] = sys.stdout):
        self._total, self._warmup, self._stream = total_iterations, warmup, stream

    def update(self, row: dict | None, iteration: int) -> None:
        if row is None:
            print(f"warm-up {iteration}/{self._warmup}", file=self._stream, flush=True)
        else:
            log_lib.headline(row, self._total, self._stream)

    def note(self, text: str) -> None:
        print(text, file=self._stream, flush=True)

    def close(self) -> None:
        pass


class Off(Lines):
    def update(self, row: dict | None, iteration: int) -> None:
        pass

    def note(self, text: str) -> None:
        pass


class Bar:
    """A rich progress bar over training env steps (per seed), with return and α fields."""

    def __init__(self, total_steps: int, done_steps: int = 0):
        from rich import progress

        self._progress = progress.Progress(
            progress.TextColumn("[bold]{task.description}"),
            progress.BarColumn(),
            progress.MofNCompleteColumn(),
            progress.TextColumn("env steps  {task.fields[sps]} steps/s"),
            progress.TimeRemainingColumn(),
            progress.TextColumn("return {task.fields[ret]}  α {task.fields[alpha]}"),
            refresh_per_second=4,
        )
        self._progress.start()
        self._task = self._progress.add_task(
            "warm-up", total=total_steps, completed=done_steps, sps="-", ret="-", alpha="-"
        )

    def update(self, row: dict | None, iteration: int) -> None:
        if row is None:
            return
        fmt = log_lib._fmt
        self._progress.update(
            self._task,
            description="train",
            completed=row["env_steps"],
            sps=fmt(row.get("sps"), ".0f"),
            ret=fmt(row.get("episode_return"), ".1f"),
            alpha=fmt(row.get("amf/alpha"), ".3f"),
        )

    def note(self, text: str) -> None:
        self._progress.console.print(text)

    def close(self) -> None:
        self._progress.stop()


def make(mode: str, total_steps: int, total_iterations: int, warmup: int, done_steps: int = 0):
    if mode == "auto":
        mode = "bar" if sys.stdout.isatty() else "lines"
    if mode == "bar":
        return Bar(total_steps, done_steps)
    if mode == "lines":
        return Lines(total_iterations, warmup)
    return Off(total_iterations, warmup)
