"""examples/quickstart.py runs as a user would run it and does what it says (issue 21)."""

import re
import subprocess
import sys
from pathlib import Path

import pytest

EXAMPLE = Path(__file__).resolve().parent.parent / "examples" / "quickstart.py"

pytestmark = pytest.mark.compile_bound  # conftest.fast_compile: XLA's optimisations off


@pytest.mark.slow
def test_quickstart_trains_takes_the_meta_gradient_and_plots_alpha(tmp_path):
    out = tmp_path / "alpha.png"
    proc = subprocess.run(
        [sys.executable, str(EXAMPLE), "--iterations", "5", "--out", str(out)],
        capture_output=True,
        text=True,
        timeout=1500,
        cwd=tmp_path,
    )
    assert proc.returncode == 0, proc.stderr[-4000:]
    match = re.fullmatch(r"alpha (\S+)  grad_alpha_J (\S+)  plot (\S+)", proc.stdout.strip())
    assert match, proc.stdout
    alpha, grad = float(match[1]), float(match[2])
    # 3 training iterations of 8 meta-steps each moved α off α₀ = 0, and ∇_α J is finite
    # and not exactly 0 (α reaches J through the fused intrinsic reward).
    assert alpha != 0.0 and abs(alpha) < 1.0
    assert grad == grad and grad != 0.0 and abs(grad) < 1.0
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and out.stat().st_size > 5000
