"""The progress display (issue 21, item 1): `compiling` until the programs are compiled, then
the warm-up, then training at the real rate (wall time between the host's updates, logging and
checkpoints included), in at most 80 columns."""

import io

import pytest
from rich.console import Console

from amf_jax import progress


class _Clock:
    def __init__(self):
        self.t = 1000.0

    def __call__(self):
        return self.t


@pytest.fixture
def clock(monkeypatch):
    fake = _Clock()
    monkeypatch.setattr(progress.time, "perf_counter", fake)
    return fake


def _line(bar: progress.Bar) -> str:
    """The bar's line as a terminal of any width would draw it (its natural width)."""
    console = Console(file=io.StringIO(), width=400, color_system=None)
    console.print(bar._progress.make_tasks_table(bar._progress.tasks))
    (line,) = console.file.getvalue().rstrip("\n").splitlines()
    return line.rstrip()


def _row(steps, ret=-1234.5, alpha=-0.123, sps=99999.0):
    return {"iteration": 0, "env_steps": steps, "episode_return": ret, "amf/alpha": alpha,
            "sps": sps}  # fmt: skip


def test_rate_counts_wall_time_between_updates_and_restarts_with_training():
    rate = progress.Rate(window=60.0)
    rate.reset(0.0, 0)
    assert rate.value() is None
    rate.add(10.0, 2048)  # a chunk of 2048 steps in 10 s, host work included
    assert rate.value() == pytest.approx(204.8)
    rate.add(40.0, 4096)  # then 30 s for the next (a checkpoint was written)
    assert rate.value() == pytest.approx(4096 / 40)
    rate.add(100.0, 8192)  # from the newest sample at or before t - 60 (t = 40)
    assert rate.value() == pytest.approx((8192 - 4096) / 60)
    rate.add(161.0, 10240)  # from t = 100
    assert rate.value() == pytest.approx((10240 - 8192) / 61)


def test_bar_says_compiling_then_warm_up_then_the_real_rate_in_80_columns(clock):
    console = Console(file=io.StringIO(), width=80)
    bar = progress.Bar(1_000_000, 529, 40, num_seeds=2, console=console)
    try:
        assert _line(bar).startswith("compiling ")
        clock.t += 110.0  # the compile
        bar.begin()
        assert _line(bar).startswith("warm-up 0/40 ")
        clock.t += 5.0
        bar.update(None, 40)
        assert _line(bar).startswith("warm-up 40/40")
        clock.t += 4.0  # 2 x 10,240 steps in 4 s of wall time: 5.12k/s, not the row's sps
        bar.update(_row(10240), 45)
        line = _line(bar)
        assert line.startswith("train ")
        assert "10.2k/1.00M" in line and "5.12k/s" in line and "R -1234.5  α -0.123" in line
        # ETA at the per-seed rate: (1,000,000 - 10,240) / 2,560 s.
        assert "eta 0:06:26" in line
        assert len(line) <= progress.WIDTH
        bar.update(_row(12288, alpha=-0.000123), 46)  # a small α keeps its digits
        assert "α -0.000123" in _line(bar) and len(_line(bar)) <= progress.WIDTH
        bar.update(_row(999_424, ret=None, alpha=[0.5, 1.5]), 529)
        line = _line(bar)
        assert "999k/1.00M" in line and line.endswith("R -  α 1") and len(line) <= progress.WIDTH
    finally:
        bar.close()


def test_lines_print_the_real_rate_not_the_chunk_programs(clock):
    out = io.StringIO()
    lines = progress.Lines(1_000_000, 529, 40, stream=out)
    lines.begin()
    clock.t += 2.0
    lines.update(None, 5)
    clock.t += 8.0
    lines.update(_row(2048, sps=99999.0), 45)
    assert out.getvalue().splitlines()[0] == "warm-up 5/40"
    headline = out.getvalue().splitlines()[1]
    assert headline.startswith("it 0/529  steps 2048  return -1234.5")
    assert headline.endswith("sps 256")  # 2048 steps in 8 s


@pytest.mark.parametrize(
    "value, text",
    [(None, "-"), (0, "0"), (999, "999"), (1234, "1.23k"), (99_949, "99.9k"), (123_456, "123k"),
     (999_424, "999k"), (1_000_000, "1.00M"), (25_000_000, "25.0M")],
)  # fmt: skip
def test_counts_take_at_most_5_characters(value, text):
    assert progress.si(value) == text
