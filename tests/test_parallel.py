"""Data-parallel training over 2 forced host devices equals one device up to float rounding.

The one-device side is the shared tiny AMF run of conftest.py (compiled in this process); the
two-device side runs in a subprocess with 2 forced host devices, started first so that the two
compiles overlap on the CI's two cores. Both run the toy env: XLA's partitioning of the MJX
physics step over devices is tested nowhere else.
"""

import json
import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest

pytestmark = [pytest.mark.slow, pytest.mark.compile_bound]

SCRIPT = textwrap.dedent(
    """
    import dataclasses, json, sys
    import jax
    from amf_jax import parallel, train, trainer as trainer_lib

    assert jax.device_count() == 2, jax.devices()
    cfg = train.load_config(["env=toy", "method=amf", "preset=smoke", "env.episode_length=50"])
    cfg = dataclasses.replace(cfg, warmup_batches=1, total_steps=2 * cfg.batch_size)
    trainer = trainer_lib.make_trainer(cfg)
    state = parallel.place(jax.jit(trainer.init)(jax.random.PRNGKey(0)), 2)
    # As train.py does: one AOT-compiled program, which refuses inputs laid out otherwise than
    # at compile time, so three calls also check that the state keeps its shardings.
    step = jax.jit(trainer.iteration, **parallel.jit_shardings(state, 2)).lower(state).compile()
    rows = []
    for _ in range(3):
        state, m = step(state)
        rows.append({k: jax.device_get(v).tolist() for k, v in m.items()})
    devices = len(state.env_state.obs.sharding.device_set)
    json.dump({"rows": rows, "devices": devices, "config": str(cfg)}, sys.stdout)
    """
)


def test_two_devices_match_one_device(request):
    env = dict(os.environ)  # with conftest.py's persistent cache, which serves it too
    env["XLA_FLAGS"] = (
        env.get("XLA_FLAGS", "") + " --xla_force_host_platform_device_count=2"
    ).strip()
    proc = subprocess.Popen(
        [sys.executable, "-c", SCRIPT],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
    )
    try:
        trainer, states, metrics, _ = request.getfixturevalue("tiny_amf_run")
        out, err = proc.communicate(timeout=900)
    finally:
        proc.kill()
    assert proc.returncode == 0, err[-3000:]
    two = json.loads(out.strip().splitlines()[-1])
    assert two["config"] == str(trainer.config), "the two sides must run the same config"
    assert two["devices"] == 2 and len(states[-1].env_state.obs.sharding.device_set) == 1
    assert len(two["rows"]) == len(metrics) == 3
    for r1, r2 in zip(metrics, two["rows"], strict=True):
        assert r1.keys() == r2.keys()
        for key in r1:
            a, b = np.asarray(r1[key], float), np.asarray(r2[key], float)
            np.testing.assert_allclose(a, b, rtol=2e-3, atol=1e-5, err_msg=key)
