"""`python -m amf_jax.render`: an episode from a checkpoint, opened in headless Chromium.

Needs the `chromium` binary (Debian package) and the viewer's npm packages in
`$AMF_JAX_JS_ASSETS` (`.ci/run` installs both); skipped, saying which, when either is missing.
"""

import os
import re
import shutil
import subprocess
import sys

import numpy as np
import pytest
import test_install

from amf_jax import render

pytestmark = [pytest.mark.slow, pytest.mark.compile_bound]  # as test_install: one program
# The Hopper run that tests/test_install.py trains with the installed copy (a session
# fixture, imported here); the viewer needs real physics, not a trained policy.
XDIST_GROUP = test_install.XDIST_GROUP
installed, installed_run = test_install.installed, test_install.installed_run
HOPPER_BODIES = ("torso", "thigh", "leg", "foot")


def _chromium() -> str | None:
    return shutil.which("chromium") or shutil.which("chromium-browser")


@pytest.fixture(scope="module")
def rendered(tmp_path_factory, installed_run):
    assets = os.environ.get(render.ASSETS_ENV)
    if not assets or not os.path.isdir(os.path.join(assets, "node_modules", "three")):
        pytest.skip(f"${render.ASSETS_ENV} does not hold the npm packages three, lil-gui, pako")
    run_dir, train = installed_run
    assert train.returncode == 0, train.stderr[-3000:]
    page = tmp_path_factory.mktemp("render") / "rollout.html"
    proc = subprocess.run(
        [sys.executable, "-m", "amf_jax.render", str(run_dir), "--out", str(page)],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    return run_dir, page, proc.stdout


def test_page_is_self_contained_and_states_the_return(rendered):
    _, page, stdout = rendered
    text = page.read_text()
    assert not re.search(r"""src=["']https?:""", text)
    assert "unpkg.com" not in text and "cdn.jsdelivr" not in text
    printed = re.search(r"return (-?[\d.]+) over (\d+) steps \(self-contained\)", stdout)
    assert printed, stdout
    shown = re.search(r'<b id="amf-return">(-?[\d.]+)</b> over (\d+) steps', text)
    assert shown.groups() == printed.groups()
    assert "checkpoint iteration 3" in text  # the run's last: 1 warm-up + 2 training


def test_episode_is_the_deterministic_policy_and_its_return(rendered):
    run_dir, _, stdout = rendered
    a, b = render.play(run_dir), render.play(run_dir)
    assert a.length == b.length and a.episode_return == b.episode_return
    assert f"return {a.episode_return:.2f} over {a.length} steps" in stdout
    assert 1 <= a.length <= 200 and len(a.pipeline_states) == a.length
    # The torso's height moves over the episode: the pages show motion, not one frame.
    z = np.array([s.x.pos[0, 2] for s in a.pipeline_states])
    assert np.ptp(z) > 1e-3


def test_headless_chromium_draws_the_robot(rendered, tmp_path):
    chromium = _chromium()
    if chromium is None:
        pytest.skip("no chromium binary (Debian package chromium); .ci/run installs it")
    _, page, _ = rendered
    # A probe: after the viewer built its scene, list the scene's body groups in the DOM.
    probed = tmp_path / "probed.html"
    text = page.read_text()
    hook = "var viewer = new Viewer(domElement, system);"
    assert hook in text
    probe = "document.body.dataset.bodies = viewer.scene.children.map(c => c.name).join(',');"
    probed.write_text(text.replace(hook, hook + "\n" + probe))
    flags = [
        "--headless",
        "--no-sandbox",
        "--disable-gpu",
        "--disable-background-networking",
        "--no-first-run",
        "--enable-unsafe-swiftshader",
        "--use-angle=swiftshader",
        f"--user-data-dir={tmp_path / 'profile'}",
        "--window-size=900,700",
        "--virtual-time-budget=10000",
    ]
    dom = subprocess.run(
        [chromium, *flags, "--dump-dom", probed.as_uri()],
        capture_output=True,
        text=True,
        timeout=180,
    )
    bodies = re.search(r'data-bodies="([^"]*)"', dom.stdout)
    assert bodies, dom.stderr[-2000:]
    names = bodies.group(1).split(",")
    for body in HOPPER_BODIES:
        assert any(body in n for n in names), names
    shot = tmp_path / "shot.png"
    subprocess.run(
        [chromium, *flags, f"--screenshot={shot}", page.as_uri()],
        capture_output=True,
        timeout=180,
    )
    from PIL import Image

    img = np.asarray(Image.open(shot).convert("RGB")).astype(int)
    scene = img[60:, :]
    # WebGL drew: the viewer's grey sky fills the top of the scene, not a blank page...
    sky = scene[20, 20]
    assert abs(sky - 160).max() <= 12 and not (img[5:25].min() == 255).all()
    # ...and something lit (robot, floor) differs from it over a large area.
    assert (np.abs(scene - sky).sum(-1) > 40).mean() > 0.2
    # Around the scene's centre, where the camera aims at the robot, many distinct colours.
    h, w = scene.shape[:2]
    centre = scene[h // 4 : 3 * h // 4, w // 3 : 2 * w // 3].reshape(-1, 3)
    assert len({tuple(c) for c in centre}) > 30
