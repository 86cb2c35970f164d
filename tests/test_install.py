"""A non-editable install can train (issue 21, item 2): the configs ship inside the wheel as
`amf_jax/configs`. The wheel is built from a copy of the sources (offline, without build
isolation), installed with `pip install --target` and run from a folder without `configs/`."""

import json
import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
# Real Hopper physics, PPO: what is checked is that the installed copy trains and writes its
# run, not a method (AMF's program compiles on Hopper in test_examples and test_x64).
# tests/test_render.py trains the same program, so one of the two compiles it.
HOPPER_SMOKE = [
    "env=hopper",
    "method=ppo",
    "preset=smoke",
    "total_steps=256",
    "warmup_batches=1",
    "log_every=2",
]
XDIST_GROUP = "hopper_smoke"  # conftest: on one worker with test_render (one compile)
pytestmark = pytest.mark.compile_bound  # conftest.fast_compile (its subprocesses too)


@pytest.fixture(scope="session")
def installed(tmp_path_factory):
    """(site folder with the installed wheel, wheel path, an env that imports from it)."""
    tmp = tmp_path_factory.mktemp("install")
    src = tmp / "src"
    src.mkdir()
    for name in ("pyproject.toml", "README.md", "LICENSE"):
        shutil.copy(ROOT / name, src / name)
    ignore = shutil.ignore_patterns("__pycache__", "*.pyc")
    for name in ("amf_jax", "configs"):
        shutil.copytree(ROOT / name, src / name, ignore=ignore)
    pip = [sys.executable, "-m", "pip", "--disable-pip-version-check", "-q"]
    subprocess.run(
        [*pip, "wheel", "--no-deps", "--no-build-isolation", "-w", str(tmp / "dist"), str(src)],
        check=True,
        capture_output=True,
        cwd=tmp,
    )
    (wheel,) = (tmp / "dist").glob("amf_jax-*.whl")
    site = tmp / "site"
    subprocess.run(
        [*pip, "install", "--no-deps", "--target", str(site), str(wheel)],
        check=True,
        capture_output=True,
    )
    env = {
        **os.environ,
        "PYTHONPATH": str(site),  # before the editable install of this checkout
    }
    env.pop("AMF_JAX_CONFIG_DIR", None)
    work = tmp / "elsewhere"
    work.mkdir()
    return site, wheel, env, work


def _run(installed, *args, timeout=120):
    site, _, env, work = installed
    return subprocess.run(
        [sys.executable, *args], capture_output=True, text=True, env=env, cwd=work, timeout=timeout
    )


def test_wheel_holds_every_config_and_the_license(installed):
    _, wheel, _, _ = installed
    names = set(zipfile.ZipFile(wheel).namelist())
    for path in sorted(ROOT.glob("configs/**/*.yaml")):
        assert f"amf_jax/{path.relative_to(ROOT)}" in names, path
    assert any(n.endswith("licenses/LICENSE") for n in names)


def test_installed_copy_reads_its_own_configs(installed):
    site = installed[0]
    code = "import amf_jax, amf_jax.compose as c; print(amf_jax.__file__); print(c.CONFIG_DIR)"
    proc = _run(installed, "-c", code)
    assert proc.returncode == 0, proc.stderr[-3000:]
    module, config_dir = proc.stdout.split()
    assert Path(module).is_relative_to(site)
    assert Path(config_dir) == site / "amf_jax" / "configs"
    proc = _run(installed, "-m", "amf_jax.train", "--cfg", "job", "env=walker2d", "method=ppo")
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "name: walker2d" in proc.stdout and "name: ppo" in proc.stdout


@pytest.fixture(scope="session")
def installed_run(installed):
    """The Hopper smoke run trained by the installed copy (HOPPER_SMOKE): (run dir, process).
    tests/test_render.py renders it."""
    run = installed[3] / "run"
    proc = _run(installed, "-m", "amf_jax.train", *HOPPER_SMOKE, f"run_dir={run}",
                "progress=lines", timeout=1500)  # fmt: skip
    return run, proc


@pytest.mark.slow
def test_installed_copy_trains(installed_run):
    run, proc = installed_run
    assert proc.returncode == 0, proc.stderr[-3000:]
    rows = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]
    assert [r["iteration"] for r in rows] == [2, 3] and rows[-1]["env_steps"] == 256
    assert json.loads((run / "run_info.json").read_text())["starts"][0]["amf_jax"] == "0.1.0"
    assert (run / "checkpoints" / "3").is_dir()
