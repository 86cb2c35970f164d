"""The keys beyond the paper: `method.center` (eq. 16's numerator f − c·mean f) and
`method.ensemble_weight` (r^j = w·ensemble term + progress), by hand, against today's code
bit for bit at their defaults, through the trainer and the meta-gradient, and the REPORT
section "Beyond the paper" (benchmarks/report_beyond.py) on hand-made runs."""

import dataclasses
import json
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import meta_problem
import numpy as np
import pytest
import yaml
from scipy import stats

from amf_jax import config as config_lib
from amf_jax import meta, sweep, train
from amf_jax import trainer as trainer_lib
from amf_jax.intrinsic import amf

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
import experiments  # noqa: E402
import report_beyond  # noqa: E402

pytestmark = pytest.mark.compile_bound  # toy trainers compiled three times, run once each


def _eq16_before(f, hold=False, center=0.0):
    """Eq. 16 as published (no `center`): the reference for c = 0."""
    del center
    denominator = jnp.maximum(jnp.abs(jnp.mean(f)), 1.0)
    return f / (jax.lax.stop_gradient(denominator) if hold else denominator)


def _eq15_before(mixture, log_p, log_p_prev):
    """Eq. 15's r^j as published (no `ensemble_weight`): the reference for w = 1."""
    del log_p
    return mixture[None] - log_p_prev


def _log_likelihoods(seed=0, k=2, b=5):
    rng = np.random.default_rng(seed)
    log_p = rng.normal(size=(k, b)).astype(np.float32) * 30.0
    log_p_prev = log_p + rng.normal(size=(k, b)).astype(np.float32)
    q = np.asarray([0.3, 0.7][:k], np.float32) if k == 2 else np.full(k, 1 / k, np.float32)
    mixture = np.logaddexp.reduce(log_p + np.log(q)[:, None], axis=0).astype(np.float32)
    return mixture, log_p, log_p_prev


# --- method.center -------------------------------------------------------------------------


def test_center_by_hand():
    f = np.array([[1.0, 3.0], [2.0, 6.0]], np.float32)  # mean 3: the denominator is 3
    np.testing.assert_allclose(meta.normalize_intrinsic(f, center=1.0), (f - 3.0) / 3.0)
    np.testing.assert_allclose(meta.normalize_intrinsic(f, center=0.5), (f - 1.5) / 3.0)
    assert float(jnp.mean(meta.normalize_intrinsic(f, center=1.0))) == pytest.approx(0, abs=1e-7)
    g = np.array([[0.2, -0.4], [0.6, 0.0]], np.float32)  # |mean| = 0.1 < 1: denominator 1
    np.testing.assert_allclose(meta.normalize_intrinsic(g, center=1.0), g - 0.1, rtol=1e-6)
    h = -f  # a negative mean: the denominator is |mean|, the numerator subtracts the mean
    np.testing.assert_allclose(meta.normalize_intrinsic(h, center=1.0), (h + 3.0) / 3.0)
    # Traced (a sweep's lane), held or not: the same values.
    for hold in (False, True):
        fn = jax.jit(lambda x, c, hold=hold: meta.normalize_intrinsic(x, hold=hold, center=c))
        np.testing.assert_allclose(fn(f, 1.0), (f - 3.0) / 3.0, rtol=1e-6)
    # Through the spec: the trainer's `normalized` reads spec.center; normalize=False skips it.
    spec = meta.MetaSpec(None, None, None, beta=0.5, center=1.0)
    np.testing.assert_allclose(meta.normalized(f, spec), (f - 3.0) / 3.0)
    np.testing.assert_array_equal(meta.normalized(f, dataclasses.replace(spec, normalize=False)), f)


def test_center_zero_is_eq16_bit_for_bit():
    rng = np.random.default_rng(1)
    for scale, shift in ((1.0, 0.0), (40.0, 25.0), (3.0, -9.0), (0.3, 0.1)):
        f = jnp.asarray(rng.normal(size=(16, 4)) * scale + shift, jnp.float32)
        before = np.asarray(_eq16_before(f))
        np.testing.assert_array_equal(meta.normalize_intrinsic(f), before)
        np.testing.assert_array_equal(meta.normalize_intrinsic(f, center=0.0), before)
        traced = jax.jit(lambda x, c: meta.normalize_intrinsic(x, center=c))
        np.testing.assert_array_equal(traced(f, jnp.float32(0.0)), jax.jit(_eq16_before)(f))


# --- method.ensemble_weight ----------------------------------------------------------------


def test_ensemble_weight_by_hand():
    mixture, log_p, log_p_prev = _log_likelihoods()
    ensemble, progress = mixture[None] - log_p, log_p - log_p_prev  # log q_j − log γ_j; progress
    # log q_j − log γ_j by its definition, γ_j = q_j P_j / P_K:
    q = np.asarray([0.3, 0.7], np.float32)
    gamma = q[:, None] * np.exp(log_p - mixture[None])
    np.testing.assert_allclose(ensemble, np.log(q)[:, None] - np.log(gamma), atol=2e-4)
    for w in (0.0, 0.25, 0.5):
        got = amf.weighted_inputs(mixture, log_p, log_p_prev, w)
        np.testing.assert_allclose(got, w * ensemble + progress, rtol=1e-5, atol=1e-4)
        traced = jax.jit(amf.weighted_inputs)(mixture, log_p, log_p_prev, jnp.float32(w))
        np.testing.assert_allclose(traced, w * ensemble + progress, rtol=1e-5, atol=1e-4)
    # w = 0: the learning progress alone, exactly as log P^(l) − log P^(l−1).
    np.testing.assert_array_equal(amf.weighted_inputs(mixture, log_p, log_p_prev, 0.0), progress)
    # K = 1 (Surprise): the ensemble term is 0, so w changes nothing.
    m1, p1, pp1 = _log_likelihoods(k=1)
    np.testing.assert_allclose(
        amf.weighted_inputs(m1, p1, pp1, 0.0), amf.weighted_inputs(m1, p1, pp1, 1.0), atol=1e-5
    )


def test_ensemble_weight_one_is_eq15_bit_for_bit():
    for seed in range(3):
        mixture, log_p, log_p_prev = _log_likelihoods(seed)
        before = np.asarray(_eq15_before(mixture, log_p, log_p_prev))
        np.testing.assert_array_equal(amf.weighted_inputs(mixture, log_p, log_p_prev, 1.0), before)
        traced = jax.jit(amf.weighted_inputs)(mixture, log_p, log_p_prev, jnp.float32(1.0))
        np.testing.assert_array_equal(traced, before)


# --- the trainer ---------------------------------------------------------------------------


def _toy_config(**method):
    cfg = train.load_config(["env=toy", "method=amf", "preset=smoke", "env.episode_length=50"])
    return dataclasses.replace(cfg, method=dataclasses.replace(cfg.method, **method))


def _warm_state(cfg):
    """A toy AMF state after its replay warm-up (the buffer filled, nothing learned)."""
    trainer = trainer_lib.make_trainer(cfg)
    state = trainer.init(jax.random.PRNGKey(3))
    rollout = jax.jit(trainer.phases.rollout)
    for i in range(cfg.warmup_batches):
        state, _ = rollout(state, jax.random.PRNGKey(10 + i))
    return state


def _iteration(cfg, state):
    """One training iteration of a (possibly traced) config: its state and metrics."""
    return trainer_lib.make_trainer(cfg, validated=True).iteration(state, jnp.asarray(False))


@pytest.fixture(scope="module")
def toy():
    cfg = _toy_config()
    return cfg, _warm_state(cfg)


@pytest.mark.slow
def test_trainer_defaults_and_traced_keys_give_todays_numbers_bit_for_bit(toy, monkeypatch):
    """One toy AMF iteration: the default config, and c = 0, w = 1 as traced values (a sweep's
    lanes), against the same iteration with eq. 15 and eq. 16 as they were before the keys."""
    cfg, state = toy
    now = jax.jit(lambda s: _iteration(cfg, s))(state)

    def traced(s, c, w):
        values = {"method.center": c, "method.ensemble_weight": w}
        return _iteration(sweep.substitute(cfg, values), s)

    lanes = jax.jit(traced)
    at_defaults = lanes(state, jnp.float32(0.0), jnp.float32(1.0))
    with monkeypatch.context() as patch:
        patch.setattr(meta, "normalize_intrinsic", _eq16_before)
        patch.setattr(amf, "weighted_inputs", lambda m, lp, lpp, w: _eq15_before(m, lp, lpp))
        before = jax.jit(lambda s: _iteration(cfg, s))(state)
    for got in (now, at_defaults):
        jax.tree.map(np.testing.assert_array_equal, got, before)
    assert float(before[1]["intrinsic/reward_mean"]) != 0.0  # the comparison is not empty
    # The keys reach the policy's reward and the inputs: c = 1 centres the bonus, w = 0 fuses
    # the learning progress alone (the logged decomposition's second part).
    _, m = lanes(state, jnp.float32(1.0), jnp.float32(0.0))
    assert abs(float(m["intrinsic/reward_mean"])) < 1e-6
    assert abs(float(m["intrinsic/fused_mean"])) > 1e-3  # f itself is not centred
    np.testing.assert_allclose(m["intrinsic/input_mean"], m["intrinsic/progress"], rtol=1e-4)
    assert float(m["amf/alpha"]) != float(before[1]["amf/alpha"])  # J saw another r_int


# --- the meta-gradient under x64 (test_meta's fixture and finite differences) -------------


def _meta_problem(seed=0, center=1.0, normalizer="hold"):
    """test_meta's small meta problem, with inputs whose fused mean is far above 1 (as
    AMF's), so eq. 16 divides and the centring moves the bonus's level."""
    return meta_problem.make(seed, inputs=(4.0, 12.0), normalizer=normalizer, center=center)


@pytest.mark.parametrize("normalizer", ["hold", "differentiate"])
@pytest.mark.parametrize("alpha", [0.0, -2.5])
def test_meta_gradient_with_center_one_matches_central_finite_differences(x64, normalizer, alpha):
    """∇_α J with c = 1 against central differences of J; under `hold` of the J whose eq. 16
    denominator is frozen at its value at α (what `hold` differentiates), the centring's mean
    in the numerator still moving with α."""
    policy, batch, idx, spec = _meta_problem(normalizer=normalizer)
    f = lambda a, s=spec: meta.meta_objective(a, policy, batch, idx, s)  # noqa: E731
    grad = float(jax.jit(jax.grad(f))(jnp.asarray(alpha)))
    target = spec
    if normalizer == "hold":
        d0 = jnp.maximum(jnp.abs(jnp.mean(spec.fuse(alpha, batch.intrinsic_input))), 1.0)

        def frozen(a, r):
            fused = spec.fuse(a, r)
            return (fused - jnp.mean(fused)) / d0

        target = dataclasses.replace(spec, normalize=False, fuse=frozen)
    j = jax.jit(lambda a: f(a, target))
    h = 1e-5
    fd = (float(j(jnp.asarray(alpha + h))) - float(j(jnp.asarray(alpha - h)))) / (2 * h)
    assert np.isfinite(grad) and abs(grad) > 1e-9
    assert grad == pytest.approx(fd, rel=1e-4, abs=1e-10)
    # The centring is in J: its gradient differs from eq. 16's, and the bonus inside J has
    # batch mean 0.
    uncentred = dataclasses.replace(spec, center=0.0)
    g0 = float(jax.jit(jax.grad(lambda a: f(a, uncentred)))(jnp.asarray(alpha)))
    assert abs(grad - g0) > 1e-3 * max(abs(grad), abs(g0))
    r_int = jax.jit(lambda a: meta.intrinsic_reward(a, batch, spec))(jnp.asarray(alpha))
    assert abs(float(jnp.mean(r_int))) < 1e-12


# --- config, sweep and experiments ---------------------------------------------------------


@pytest.mark.parametrize(
    "override, key",
    [
        ("method.center=1.5", "method.center"),
        ("method.center=-0.1", "method.center"),
        ("method.ensemble_weight=2", "method.ensemble_weight"),
        ("method.ensemble_weight=-1e-3", "method.ensemble_weight"),
    ],
)
def test_keys_outside_zero_one_are_refused_in_one_line(override, key):
    with pytest.raises(config_lib.ConfigError) as err:
        train.load_config([override])
    assert err.value.key == key and "[0, 1]" in str(err.value) and "\n" not in str(err.value)


def test_defaults_are_the_papers_and_both_keys_sweep_as_lanes():
    for method in ("amf", "surprise", "amf_nn", "curiosity"):
        cfg = train.load_config([f"method={method}"])
        assert (cfg.method.center, cfg.method.ensemble_weight) == (0.0, 1.0)
    yaml_text = (Path(__file__).resolve().parents[1] / "configs/method/amf.yaml").read_text()
    assert "\ncenter: 0.0 " in yaml_text and "\nensemble_weight: 1.0 " in yaml_text
    assert {"method.center", "method.ensemble_weight"} <= set(sweep.SWEEPABLE)
    # The AMF program: one program of four variants, in the order the report reads.
    argv = [a for a in experiments.SWEEPS["center_hopper_amf"] if a != "-m"]
    argv = [a for a in argv if not a.startswith(("env=", "preset="))] + ["env=toy", "preset=smoke"]
    plan = sweep.plan([*argv, "run_dir=/nonexistent/center"])
    assert len(plan.programs) == 1 and len(plan.variants) == 4
    assert [tuple(v["values"].values()) for v in plan.variants] == [
        (0.0, 1.0),
        (0.0, 0.0),
        (1.0, 1.0),
        (1.0, 0.0),
    ]
    assert [(c.method.center, c.method.ensemble_weight) for c in plan.configs] == [
        (0.0, 1.0),
        (0.0, 0.0),
        (1.0, 1.0),
        (1.0, 0.0),
    ]
    assert "method.center=0,1" in experiments.SWEEPS["center_hopper_surprise"]
    assert experiments.EXPERIMENTS["hopper_ppo_3m_gpu"] == experiments.EXPERIMENTS["hopper_ppo_3m"]


@pytest.mark.parametrize("method", ["amf", "surprise"])
def test_centred_beta_grid_is_section_6s_grid_at_c_1_and_its_rerun_the_3m_protocol(method):
    plan = sweep.plan([*experiments.SWEEPS[f"cbeta_walker2d_{method}"], "run_dir=/nonexistent"])
    assert len(plan.programs) == 1  # the whole grid in one program
    assert [c.env.beta for c in plan.configs] == list(experiments.BETA_GRID)
    settings = {(c.seed, c.num_seeds, c.total_steps, c.method.center) for c in plan.configs}
    assert settings == {(100, 5, 999424, 1.0)}  # the selection seeds, at 1M, centred
    assert {c.method.ensemble_weight for c in plan.configs} == {1.0}
    sweep_name, base = experiments.CHOSEN[f"centred_walker2d_{method}_chosen_beta"]
    assert sweep_name == f"cbeta_walker2d_{method}"
    cfg = train.load_config([*experiments.EXPERIMENTS[base], "env=walker2d", "env.beta=0.05"])
    assert (cfg.seed, cfg.num_seeds, cfg.total_steps) == (0, 10, 2998272)
    assert (cfg.method.name, cfg.method.center, cfg.env.beta) == (method, 1.0, 0.05)


# --- the REPORT section (benchmarks/report_beyond.py) on hand-made runs --------------------


def _rows(finals, steps, alpha=None, bonus=None, extra=None):
    """Rows of seeds i: returns 100 + i before the last row, finals[i] at `steps`."""
    rows = []
    for seed, final in enumerate(finals):
        for it, env_steps in enumerate(range(100_000, steps + 1, 100_000), start=1):
            row = {"seed": seed, "iteration": it, "env_steps": env_steps}
            row["episode_return"] = final if env_steps == steps else 100.0 + seed
            row.update(episode_length=200.0, episode_time_limit=0.0)
            row["rollout/forward_velocity"] = 1.0 + seed / 10
            if alpha is not None:
                row["amf/alpha"] = alpha(seed, env_steps)
            if bonus is not None:
                row["intrinsic/reward_mean"] = bonus[seed]
            row.update(extra or {})
            rows.append(row)
    return rows


def _write_run(path, method, rows, wall=None, fusion="alpha"):
    path.mkdir(parents=True)
    config = {"env": {"name": "hopper"}, "method": {"name": method, "fusion": fusion}}
    (path / "config.yaml").write_text(yaml.safe_dump(config))
    (path / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    if wall is not None:
        (path / "wall.json").write_text(json.dumps(wall))


def _write_sweep(path, method, variants, device="H100", finished=True):
    """variants: [(values, rows)]; the sweep's wall.json names `device`."""
    record = {"variants": []}
    for i, (values, rows) in enumerate(variants):
        _write_run(path / str(i), method, rows)
        status = "finished" if finished else "running"
        record["variants"].append({"index": i, "dir": str(i), "values": values, "status": status})
    path.mkdir(exist_ok=True)
    (path / "sweep.json").write_text(json.dumps(record))
    (path / "wall.json").write_text(json.dumps({"device": device, "finished": finished}))


AMF_FINALS = {  # (c, w) -> four seeds' final returns
    (0.0, 1.0): [900.0, 950.0, 1000.0, 1050.0],
    (0.0, 0.0): [800.0, 900.0, 1000.0, 1100.0],
    (1.0, 1.0): [2000.0, 2100.0, 2200.0, 2300.0],
    (1.0, 0.0): [1900.0, 2150.0, 2250.0, 2400.0],
}
STEPS = 500_000


def _hopper_runs(runs, ppo_device="H100", part=False):
    variants = [
        (
            {"method.center": c, "method.ensemble_weight": w},
            _rows(finals, STEPS, alpha=lambda s, t: s + t / 100_000, bonus=[float(c == 0)] * 4),
        )
        for (c, w), finals in AMF_FINALS.items()
    ]
    _write_sweep(runs / ("center_hopper_amf" + ("_part" if part else "")), "amf", variants,
                 finished=not part)  # fmt: skip
    surprise = [
        ({"method.center": c}, _rows([1000.0 + 10 * i for i in range(4)], STEPS))
        for c in (0.0, 1.0)
    ]
    _write_sweep(runs / "center_hopper_surprise", "surprise", surprise)
    ppo_wall = {"device": ppo_device, "finished": True}
    _write_run(runs / "hopper_ppo_3m_gpu", "ppo", _rows([500.0, 600.0, 700.0, 800.0], STEPS),
               wall=ppo_wall)  # fmt: skip


def _claims(text):
    return [line for line in text.splitlines() if line.startswith("| Beyond the paper")]


def test_beyond_section_numbers_on_hand_made_runs(tmp_path):
    runs = tmp_path / "runs"
    _hopper_runs(runs)
    text = report_beyond.section(runs, "hopper", "3m")
    arms = {line.split(" | ")[0].strip("| "): line.split(" | ") for line in text.splitlines()}
    centred = arms["AMF, c = 1, w = 1 (centred)"]
    assert centred[1] == "`center_hopper_amf/2`" and centred[3] == "500,000"
    assert (
        centred[4]
        == f"{np.mean(AMF_FINALS[1.0, 1.0]):.0f} ± {np.std(AMF_FINALS[1.0, 1.0], ddof=1):.0f}"
    )
    assert centred[7] == "1.15 ± 0.13"  # forward velocity 1 + seed/10 over four seeds, sample σ
    assert centred[9] == "+0.00 (+0.00 to +0.00)"  # the bonus's batch mean: 0 at c = 1
    assert arms["AMF, c = 0, w = 1 (the paper)"][9] == "+1.00 (+1.00 to +1.00)"
    # α's trajectory: seed s logs s + steps / 1e5; at 0.1M, 0.4M and the end, then its peak.
    path = "0.1M: 2.5 ± 1.3; 0.4M: 5.5 ± 1.3; 500,000: 6.5 ± 1.3; peak of the mean 6.5 at 500,000"
    assert centred[10] == path
    assert arms["PPO"][9] == "" and arms["PPO"][10] == ""
    assert arms["AMF, c = 1, w = 1 (centred)"][11] == "yes"
    # The claims rows: Welch by hand; centred AMF is above all three at p < 0.05: supported.
    first, w_centred, w_uncentred, chosen = _claims(text)
    assert "runs missing (1 of 3 made)" in chosen and chosen.endswith("| **not run** |")
    a = np.asarray(AMF_FINALS[1.0, 1.0])
    surprise, ppo_finals = 1000.0 + 10 * np.arange(4), np.array([500.0, 600, 700, 800])
    for other in (surprise, ppo_finals):
        p = stats.ttest_ind(a, other, equal_var=False).pvalue
        diff = a.mean() - other.mean()
        va, vb = a.var(ddof=1) / 4, other.var(ddof=1) / 4
        df = (va + vb) ** 2 / (va**2 / 3 + vb**2 / 3)
        half = stats.t.ppf(0.975, df) * np.sqrt(va + vb)
        assert f"{diff:+.0f} [{diff - half:+.0f}, {diff + half:+.0f}], p = {p:.2g}" in first
    assert first.endswith("| **supported** |") and "| H100 | 500,000 |" in first
    # w = 1 against w = 0: level at c = 1 and at c = 0, so not supported.
    assert w_centred.endswith("| **not supported** |")
    assert w_uncentred.endswith("| **not supported** |")
    assert "make the paper's claim hold (Hopper at 3M)? yes" in text


def test_beyond_section_gives_no_verdict_for_a_part_run_or_mixed_platforms(tmp_path):
    runs = tmp_path / "runs"
    _hopper_runs(runs, part=True)  # AMF stopped part-way: its `_part` sweep stands in
    text = report_beyond.section(runs, "hopper", "3m")
    assert "`center_hopper_amf_part/2`" in text and "no (stopped part-way)" in text
    first = _claims(text)[0]
    assert "2 stopped part-way: so far, no verdict" in first and first.endswith("**not run** |")
    assert "p = " in first  # the comparisons made so far are still shown
    assert "not decided" in text
    # A whole run is preferred to its part; PPO on another card: mixed platforms.
    mixed = tmp_path / "mixed"
    _hopper_runs(mixed, ppo_device="H200")
    values = {"method.center": 1.0, "method.ensemble_weight": 1.0}
    _write_sweep(mixed / "center_hopper_amf_part", "amf", [(values, _rows([0.0] * 4, STEPS))])
    text = report_beyond.section(mixed, "hopper", "3m")
    assert "`center_hopper_amf/2`" in text and "_part" not in text
    assert _claims(text)[0].endswith("| **mixed platforms** |")
    assert _claims(text)[1].endswith("| **not supported** |")  # AMF arms alone: one card
    # Nothing of the centring runs: one line.
    assert report_beyond.section(tmp_path / "none", "hopper", "3m") == "Hopper at 3M: not run."
    assert set(report_beyond.tables(runs)) == {
        f"beyond_{e}_{b}" for e in ("hopper", "walker2d") for b in ("3m", "1m", "beta")
    }


def test_beyond_section_centred_arms_at_their_chosen_beta(tmp_path):
    """The centred β grids (`cbeta_*`, the selected β in bold) and the chosen-β reruns: their
    rows, labelled with their β, and the fourth claim, by Welch by hand."""
    runs = tmp_path / "runs"
    _hopper_runs(runs)
    grid = [({"env.beta": b}, _rows([100.0 * b] * 3, STEPS)) for b in (0.2, 0.05, 0.01)]
    _write_sweep(runs / "cbeta_hopper_amf", "amf", grid)
    table = report_beyond.beta_section(runs, "hopper")
    rows = [line.split(" | ") for line in table.splitlines() if "`cbeta_hopper_amf`" in line]
    assert [r[2] for r in rows] == ["**0.2**", "0.05", "0.01"]  # the highest final return
    assert report_beyond.beta_section(runs, "walker2d") == (
        "Walker2d: the centred β grids have not run."
    )
    amf_chosen, surprise_chosen = [3000.0, 3100.0, 3200.0, 3300.0], [1000.0, 1500.0, 900.0, 1200.0]
    for method, beta, finals in (("amf", 0.2, amf_chosen), ("surprise", 0.05, surprise_chosen)):
        run = runs / f"centred_hopper_{method}_chosen_beta"
        _write_run(run, method, _rows(finals, STEPS), wall={"device": "H100", "finished": True})
        config = yaml.safe_load((run / "config.yaml").read_text())
        config["env"]["beta"] = beta
        (run / "config.yaml").write_text(yaml.safe_dump(config))
    text = report_beyond.section(runs, "hopper", "3m")
    arms = {line.split(" | ")[0].strip("| "): line.split(" | ") for line in text.splitlines()}
    assert arms["AMF, c = 1, w = 1 (centred), chosen β = 0.2"][1] == (
        "`centred_hopper_amf_chosen_beta`"
    )
    assert "Surprise, c = 1 (centred), chosen β = 0.05" in arms and "Not run" not in text
    chosen = _claims(text)[3]
    a, ppo_finals = np.asarray(amf_chosen), np.array([500.0, 600, 700, 800])
    for other in (np.asarray(surprise_chosen), ppo_finals):
        p = stats.ttest_ind(a, other, equal_var=False).pvalue
        assert f"{a.mean() - other.mean():+.0f} [" in chosen and f"p = {p:.2g}" in chosen
    assert chosen.endswith("| **supported** |")
    assert (
        "make the paper's claim hold (Hopper at 3M, each at its chosen β)? yes: centred AMF is "
        "above centred Surprise and PPO (p < 0.05)." in text
    )
    # At 1M there are no chosen-β arms: three claims, and none of them is listed as not run.
    assert [k for k in report_beyond.budget_arms("1m") if "chosen" in k] == []
    assert report_beyond.budget_claims("1m") == list(report_beyond.CLAIMS[:3])
