"""benchmarks/ant_episodes.py: where a random episode would have ended, against a plain loop."""

import math
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
import ant_episodes  # noqa: E402


def _loop(z, low, high):
    lengths, causes = [], []
    for episode in range(z.shape[1]):
        for t in range(z.shape[0]):
            if not low <= z[t, episode] <= high:
                lengths.append(t + 1)
                causes.append("high" if z[t, episode] > high else "low")
                break
        else:
            lengths.append(z.shape[0])
            causes.append("limit")
    return lengths, causes


def test_first_exits_match_a_loop_for_each_range():
    rng = np.random.default_rng(3)
    z = 0.6 + np.cumsum(rng.normal(0.0, 0.08, (200, 40)), axis=0)
    z[:, 0] = 0.5  # never leaves any range
    z[0, 1] = 1.0  # on the bound is healthy
    z[4, 1] = 1.0001
    for low, high in ant_episodes.RANGES.values():
        ends = ant_episodes.first_exits(z, low, high)
        lengths, causes = _loop(z, low, high)
        assert ends["lengths"].tolist() == lengths
        assert ends["cause"].tolist() == causes
    ends = ant_episodes.first_exits(z, 0.2, 1.0)
    assert ends["lengths"][0] == 200 and ends["cause"][0] == "limit"
    assert ends["cause"][1] in ("high", "low") and ends["lengths"][1] <= 5


def test_summary_counts_add_up():
    rng = np.random.default_rng(4)
    z = 0.6 + np.cumsum(rng.normal(0.0, 0.05, (300, 25)), axis=0)
    out = ant_episodes.summary(z)
    for name, (low, high) in ant_episodes.RANGES.items():
        row = out[name]
        assert row["high"] + row["low"] + row["limit"] == 25
        lengths, _ = _loop(z, low, high)
        assert row["median_length"] == float(np.median(lengths))
        assert row["within_150"] == sum(n <= 150 for n in lengths)
    assert out["none"]["limit"] == 25 and math.isinf(ant_episodes.RANGES["none"][1])
