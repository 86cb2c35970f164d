"""Data-parallel training over 2 forced host devices equals one device up to float rounding."""

import json
import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest

pytestmark = pytest.mark.slow

SCRIPT = textwrap.dedent(
    """
    import dataclasses, json, sys
    import jax
    from amf_jax import parallel, train, trainer as trainer_lib

    assert jax.device_count() == 2, jax.devices()
    cfg = train.load_config(["env=hopper", "preset=smoke"])
    cfg = dataclasses.replace(cfg, warmup_batches=1, total_steps=2 * cfg.batch_size)
    trainer = trainer_lib.make_trainer(cfg)
    out = {}
    for n in (1, 2):
        state = parallel.place(jax.jit(trainer.init)(jax.random.PRNGKey(0)), n)
        step = jax.jit(trainer.iteration)
        rows = []
        for _ in range(3):
            state, m = step(state)
            rows.append({k: jax.device_get(v).tolist() for k, v in m.items()})
        shards = state.env_state.obs.sharding
        out[n] = {"rows": rows, "devices": len(shards.device_set)}
    json.dump(out, sys.stdout)
    """
)


def test_two_devices_match_one_device():
    env = dict(os.environ)
    env["XLA_FLAGS"] = (
        env.get("XLA_FLAGS", "") + " --xla_force_host_platform_device_count=2"
    ).strip()
    proc = subprocess.run(
        [sys.executable, "-c", SCRIPT], capture_output=True, text=True, env=env, timeout=900
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    one, two = out["1"], out["2"]
    assert one["devices"] == 1 and two["devices"] == 2
    for r1, r2 in zip(one["rows"], two["rows"], strict=True):
        assert r1.keys() == r2.keys()
        for key in r1:
            a, b = np.asarray(r1[key], float), np.asarray(r2[key], float)
            np.testing.assert_allclose(a, b, rtol=2e-3, atol=1e-5, err_msg=key)
