"""Sweeps (amf_jax/sweep.py): the grid, bad sweeps, and variant i seed s == the single run.

The runs share one small PPO program on the toy env (smoke preset, 2 warm-up + 4 training
iterations of 128 env steps; 2 variants of ppo.policy_lr x 2 seeds): an uninterrupted sweep,
the same sweep stopped after its first training chunk and resumed (the persistent compile cache
serves it), and the single run of variant 1 seed 1 (a second compile). MJX physics is not
compiled here: tests/test_envs.py and tests/test_methods.py run it.
"""

import dataclasses
import json

import jax
import numpy as np
import pytest
import yaml

from amf_jax import checkpoint, sweep, variants
from amf_jax import config as config_lib
from amf_jax import lanes as lanes_lib
from amf_jax import train as train_lib
from amf_jax import trainer as trainer_lib

pytestmark = pytest.mark.compile_bound  # conftest.fast_compile: XLA's optimisations off

LRS = ("0.0003", "0.003")
DIRS = tuple(f"ppo.policy_lr={lr}" for lr in LRS)  # the variants' directories
SWEEP = [
    "-m",
    f"ppo.policy_lr={','.join(LRS)}",
    "num_seeds=2",
    "env=toy",
    "method=ppo",
    "preset=smoke",
]
# 2 warm-up + 4 training iterations, chunks of 2. Toy episodes run to the time limit: at 50
# they end inside the run, so every row has an episode_return.
SMALL = ["total_steps=512", "env.episode_length=50", "progress=off"]
WALL_CLOCK = ("sps", "compile_s")
# (rtol, atol): a lane of the vmapped sweep against the unbatched single run (float rounding
# of batched kernels only; the two variants differ by far more).
CLOSE = {"episode_return": (1e-4, 0), "ppo/value_loss": (1e-3, 1e-6), "ppo/approx_kl": (1e-2, 1e-7)}


def _rows(run_dir) -> list[dict]:
    return [json.loads(line) for line in (run_dir / "metrics.jsonl").read_text().splitlines()]


def _no_wall(rows):
    return [{k: v for k, v in r.items() if k not in WALL_CLOCK} for r in rows]


def test_split_values_keeps_brackets_and_quotes():
    assert sweep.split_values("0.1,0.2") == ["0.1", "0.2"]
    assert sweep.split_values("[64,64],[32,32]") == ["[64,64]", "[32,32]"]
    assert sweep.split_values("'a,b',c") == ["'a,b'", "c"]
    assert sweep.split_values("0.1") == ["0.1"]


def test_parse_sorts_axes_into_programs_and_variants():
    grid = sweep.parse(["-m", "env=hopper,walker2d", "env.beta=0.1,0.2,0.3", "num_seeds=2"])
    assert grid.fixed == ["num_seeds=2"]
    assert grid.programs == {"env": ["hopper", "walker2d"]}
    assert grid.variants == {"env.beta": ["0.1", "0.2", "0.3"]}
    # A float read as a Python number (method.h) expands into programs, not variants.
    assert sweep.parse(["-m", "method.h=0.1,0.2"]).programs == {"method.h": ["0.1", "0.2"]}


def test_plan_numbers_variants_over_programs_then_values(tmp_path):
    args = ["-m", "method=ppo,surprise", "env.beta=0.1,0.2", "preset=smoke"]
    plan = sweep.plan([*args, f"run_dir={tmp_path}"])
    got = [(v["index"], v["program"], v["overrides"]) for v in plan.variants]
    assert got == [
        (0, 0, {"method": "ppo", "env.beta": "0.1"}),
        (1, 0, {"method": "ppo", "env.beta": "0.2"}),
        (2, 1, {"method": "surprise", "env.beta": "0.1"}),
        (3, 1, {"method": "surprise", "env.beta": "0.2"}),
    ]
    assert [p["variants"] for p in plan.programs] == [[0, 1], [2, 3]]
    assert [c.env.beta for c in plan.configs] == [0.1, 0.2, 0.1, 0.2]
    assert [c.method.name for c in plan.configs] == ["ppo", "ppo", "surprise", "surprise"]
    dirs = [f"method={m}+env.beta={b}" for m in ("ppo", "surprise") for b in ("0.1", "0.2")]
    assert [v["dir"] for v in plan.variants] == dirs
    assert [c.run_dir for c in plan.configs] == [str(tmp_path / d) for d in dirs]


def test_variant_dirs_are_named_by_their_overrides_safe_and_unique():
    names = variants.dir_names(
        [
            {"env.beta": "0.02"},
            {"method": "amf", "+method.center": "-1e-3"},  # `+key`: an addition
            {"ppo.hidden": "[64,64]"},
            {"ppo.hidden": "[32, 32]"},
            {"x": "[1]"},  # both x=1 once made safe: told apart by their index
            {"x": "(1)"},
            {"run": "a/b'c"},
            {"k": "9" * 130},
        ]
    )
    assert names == [
        "env.beta=0.02",
        "method=amf+method.center=-1e-3",
        "ppo.hidden=64_64",
        "ppo.hidden=32_32",
        "x=1_4",
        "x=1_5",
        "run=a_b_c",
        "k=" + "9" * 118 + "_7",
    ]
    assert variants.dir_names([{}]) == ["0"]  # a sweep without axes: its one variant


def test_substitute_replaces_nested_fields_only():
    cfg = config_lib.TrainConfig()
    new = sweep.substitute(cfg, {"env.beta": 0.5, "method.model.kappa": 0.25})
    assert new.env.beta == 0.5 and new.method.model.kappa == 0.25
    assert new.env.name == cfg.env.name and new.method.model.c_reg == cfg.method.model.c_reg
    assert cfg.env.beta == 0.02  # frozen: the original is untouched


@pytest.mark.parametrize(
    "args, key, words",
    [
        (["env.betaa=0.1,0.2"], "env.betaa", "unknown key"),
        (["seed=0,1"], "seed", "num_seeds"),
        (["run_dir=a,b"], "run_dir", "cannot be swept"),
        (["env.beta="], "env.beta", "empty sweep list"),
        (["env.beta=0.1,,0.2"], "env.beta", "empty item"),
        (["method.meta_lr=null,0.01"], "method.meta_lr", "a number in every variant"),
        (["env.beta=0.1,0.2", "env.beta=0.3,0.4"], "env.beta", "given twice"),
        (["env.beta=0.1,0.2", "keep_checkpoints=0"], "keep_checkpoints", "in a sweep"),
    ],
)
def test_bad_sweep_is_one_line_naming_the_key_and_exit_2(args, key, words, tmp_path, capsys):
    run_dir = tmp_path / "bad"
    rc = train_lib.main(["-m", *args, "preset=smoke", f"run_dir={run_dir}"])
    err = capsys.readouterr().err.strip()
    assert rc == 2
    assert len(err.splitlines()) == 1, err
    assert err.startswith(f"amf_jax.train: bad config: {key}:") and words in err, err
    assert not run_dir.exists()  # nothing written before the whole sweep is known good


@pytest.mark.parametrize("method", ["amf", "curiosity"])
def test_every_sweepable_key_traces_inside_one_program(method):
    """Every SWEEPABLE key swept at once: the iteration traces with those floats as tracers
    (a Python comparison or float() on one of them would raise here). amf reads the trust
    region's and α's keys, curiosity the Adam models' (adam_lr, forward_weight)."""
    base = train_lib.load_config(
        ["env=toy", f"method={method}", "preset=smoke", "method.meta_lr=0.01"]
    )
    scaled = lambda f: {k: float(lanes_lib.value(base, k)) * f for k in sweep.SWEEPABLE}  # noqa: E731
    cfgs = [config_lib.validate(sweep.substitute(base, scaled(f))) for f in (1.0, 0.5)]
    lanes = lanes_lib.make_lanes(cfgs, list(sweep.SWEEPABLE))
    state = jax.eval_shape(lanes.init, lanes.keys)
    state, metrics = jax.eval_shape(lanes.iteration, state)
    assert state.iteration.shape == (2,)  # [V], one seed
    assert metrics["ppo/value_loss"].shape == (2,)


@pytest.fixture(scope="module")
def swept(tmp_path_factory):
    run_dir = tmp_path_factory.mktemp("sweep")
    assert sweep.run([*SWEEP, *SMALL, f"run_dir={run_dir}"], verbose=False) == 0
    return run_dir


@pytest.mark.slow
def test_sweep_writes_a_run_dir_per_variant_and_sweep_json(swept):
    record = json.loads((swept / "sweep.json").read_text())
    assert [v["status"] for v in record["variants"]] == ["finished", "finished"]
    assert [v["values"]["ppo.policy_lr"] for v in record["variants"]] == [3e-4, 3e-3]
    assert [v["dir"] for v in record["variants"]] == list(DIRS)
    for name, lr in zip(DIRS, LRS, strict=True):
        cfg = yaml.safe_load((swept / name / "config.yaml").read_text())
        assert cfg["ppo"]["policy_lr"] == float(lr) and cfg["run_dir"] == str(swept / name)
        assert cfg["num_seeds"] == 2
        rows = _rows(swept / name)
        # Per chunk seed by seed, as a num_seeds run writes them.
        assert [(r["iteration"], r["seed"]) for r in rows] == [
            (it, s) for chunk in ((3, 4), (5, 6)) for s in (0, 1) for it in chunk
        ]
        assert rows[-1]["env_steps"] == 512
        assert (swept / name / "tb" / "seed_1").is_dir()
        assert sorted(int(p.name) for p in (swept / name / "checkpoints").iterdir())[-1] == 6
    # A variant's directory is a num_seeds=2 run's: its config and checkpoint are what
    # `resume=RUN_DIR/ppo.policy_lr=0.003` composes and restores (that variant's state alone,
    # [S, ...]); the `=` in the path reaches Hydra quoted.
    cfg = train_lib.load_config([f"resume={swept / DIRS[1]}"])
    assert cfg.ppo.policy_lr == float(LRS[1]) and cfg.num_seeds == 2
    trainer = trainer_lib.make_trainer(cfg)
    like = jax.eval_shape(jax.vmap(trainer.init), jax.vmap(jax.random.PRNGKey)(np.arange(2)))
    host, record = checkpoint.load(swept / DIRS[1], like)
    assert record["iteration"] == 6 and host.iteration.tolist() == [6, 6]
    # The variants are different runs: the policy lr reached the program.
    kl = [np.array([r["ppo/approx_kl"] for r in _rows(swept / name)]) for name in DIRS]
    assert np.all(kl[1] > 3 * kl[0])


@pytest.mark.slow
def test_variant_1_seed_1_is_the_single_run_of_its_values(swept, tmp_path):
    cfg = train_lib.load_config(
        [f"ppo.policy_lr={LRS[1]}", "seed=1", "env=toy", "method=ppo", "preset=smoke", *SMALL]
    )
    cfg = dataclasses.replace(cfg, run_dir=str(tmp_path / "single"))
    train_lib.train(cfg, verbose=False)
    single = _rows(tmp_path / "single")
    lane = [r for r in _rows(swept / DIRS[1]) if r["seed"] == 1]
    assert [r["iteration"] for r in lane] == [r["iteration"] for r in single]
    for key, (rtol, atol) in CLOSE.items():
        got = np.array([r[key] for r in lane], dtype=float)
        want = np.array([r[key] for r in single], dtype=float)
        np.testing.assert_allclose(got, want, rtol=rtol, atol=atol, err_msg=key)
        other = np.array([r[key] for r in _rows(swept / DIRS[0]) if r["seed"] == 1], dtype=float)
        if key != "episode_return":  # the policy lr changes the losses at once
            assert not np.allclose(other, want, rtol=rtol, atol=atol), key


@pytest.mark.slow
def test_resume_of_the_whole_sweep_equals_the_uninterrupted_one(swept, tmp_path, capsys):
    run_dir = tmp_path / "stopped"
    args = [*SWEEP, *SMALL, f"run_dir={run_dir}"]
    assert sweep.run(args, verbose=False, stop_after=4) == 128 + 15
    record = json.loads((run_dir / "sweep.json").read_text())
    assert [v["status"] for v in record["variants"]] == ["stopped at iteration 4"] * 2
    assert max(r["iteration"] for r in _rows(run_dir / DIRS[0])) == 4
    # The layout of older sweeps, variant directories 0/ and 1/: sweep.json names them.
    for i, var in enumerate(record["variants"]):
        (run_dir / var["dir"]).rename(run_dir / str(i))
        var["dir"] = str(i)
    (run_dir / "sweep.json").write_text(json.dumps(record))
    # `python -m amf_jax.train resume=RUN_DIR`: the whole sweep, no -m needed.
    assert train_lib.main([f"resume={run_dir}", "progress=off"]) == 0
    record = json.loads((run_dir / "sweep.json").read_text())
    assert [v["status"] for v in record["variants"]] == ["finished"] * 2
    for i, name in enumerate(DIRS):
        assert _no_wall(_rows(run_dir / str(i))) == _no_wall(_rows(swept / name))
    # The closing lines: each variant's seeds and final return (mean ± sample σ over seeds).
    out = capsys.readouterr().out.splitlines()
    assert out[-3] == (
        f"amf_jax.train: sweep {run_dir} ended, 2 variant(s); plot them with "
        f"`python -m amf_jax.plot {run_dir}`"
    )
    for line, i in zip(out[-2:], (0, 1), strict=True):
        last = [r["episode_return"] for r in _rows(swept / DIRS[i]) if r["iteration"] == 6]
        mean, sd = np.mean(last), np.std(last, ddof=1)
        assert line == f"  {i}  seeds 0-1  final return {mean:.1f} ± {sd:.1f}", line


@pytest.mark.slow
def test_a_sweep_of_one_variant_is_the_plain_run_bit_for_bit_and_so_is_its_resume(tmp_path):
    """A program of one variant runs the plain run's program (no variant axis, its values as
    constants), so its rows are those of the plain run of the same overrides, bit for bit,
    stopped and resumed too. Variants side by side are lanes of one program, equal to their
    plain runs to float rounding (test_variant_1_seed_1_is_the_single_run_of_its_values)."""
    args = [f"ppo.policy_lr={LRS[1]}", "num_seeds=2", "env=toy", "method=ppo", "preset=smoke"]
    plain = tmp_path / "plain"
    assert train_lib.main([*args, *SMALL, f"run_dir={plain}"]) == 0
    top = tmp_path / "sweep"
    assert sweep.run(["-m", *args, *SMALL, f"run_dir={top}"], verbose=False, stop_after=4) == 143
    (variant,) = json.loads((top / "sweep.json").read_text())["variants"]
    assert max(r["iteration"] for r in _rows(top / variant["dir"])) == 4
    assert train_lib.main([f"resume={top}", "progress=off"]) == 0
    (variant,) = json.loads((top / "sweep.json").read_text())["variants"]
    assert variant["status"] == "finished"
    assert _no_wall(_rows(top / variant["dir"])) == _no_wall(_rows(plain))


def _benchmarks():
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "benchmarks"))
    import experiments
    import report_beta

    return experiments, report_beta


@pytest.mark.parametrize("name", ["beta_hopper_amf", "beta_walker2d_surprise"])
def test_beta_sweeps_of_experiments_are_valid_sweeps(name, tmp_path):
    experiments, _ = _benchmarks()
    plan = sweep.plan([*experiments.SWEEPS[name], f"run_dir={tmp_path}"])
    assert [c.env.beta for c in plan.configs] == list(experiments.BETA_GRID)
    assert {(c.seed, c.num_seeds) for c in plan.configs} == {(100, 5)}  # selection seeds
    assert len(plan.programs) == 1  # the whole grid in one program
    # The chosen-β run reruns the experiment on seeds 0-9 with the selected β only.
    assert experiments.CHOSEN[name[5:] + "_chosen_beta"] == (name, name[5:])


@pytest.mark.parametrize("name", ["sens_walker2d_amf", "sens_hopper_surprise_b0.002"])
def test_sensitivity_sweeps_and_their_parts_are_valid_sweeps(name, tmp_path):
    """The β-sensitivity sweep is one program of Table 1's β x {10, 1, 0.1} on seeds 0-14; a
    part (experiments.SENSITIVITY_PARTS) is the same program with its one β."""
    experiments, _ = _benchmarks()
    plan = sweep.plan([*experiments.SWEEPS[name], f"run_dir={tmp_path}"])
    betas = [c.env.beta for c in plan.configs]
    whole, i = experiments.SENSITIVITY_PARTS.get(name, (name, None))
    assert betas == (list(experiments.SENSITIVITY_BETAS) if i is None else [0.002])
    assert {(c.seed, c.num_seeds, c.total_steps) for c in plan.configs} == {(0, 15, 999424)}
    assert len(plan.programs) == 1 and whole in experiments.SENSITIVITY


def test_selection_picks_the_best_mean_final_return_and_the_table_marks_it(tmp_path):
    experiments, report_beta = _benchmarks()
    finals = {0: (100.0, 300.0), 1: (250.0, 260.0), 2: (400.0, 0.0)}  # means 200, 255, 200
    variants = []
    for i, (a, b) in finals.items():
        run_dir = tmp_path / "beta_hopper_amf" / str(i)
        run_dir.mkdir(parents=True)
        (run_dir / "config.yaml").write_text(yaml.safe_dump({"env": {"beta": 0.1 / (i + 1)}}))
        rows = [
            {
                "iteration": it,
                "seed": s,
                "env_steps": 128 * it,
                "episode_return": r * it / 2,
                "rollout/forward_velocity": 0.5 * i + (s - 100),  # seeds i·0.5 and i·0.5 + 1
                "episode_time_limit": 0.25 * it,
            }
            for it in (1, 2)
            for s, r in ((100, a), (101, b))
        ]
        (run_dir / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
        variants.append(
            {"index": i, "dir": str(i), "values": {"env.beta": 0.1 / (i + 1)}, "status": "finished"}
        )
    (tmp_path / "beta_hopper_amf" / "sweep.json").write_text(json.dumps({"variants": variants}))
    best = experiments.select_variant(tmp_path / "beta_hopper_amf")
    assert best["index"] == 1 and best["final_return"] == 255.0
    table = report_beta.sweep_table(["beta_hopper_amf"], tmp_path)
    assert "seeds 100–104" in table and "0–9" in table
    rows = [line for line in table.splitlines() if line.startswith("| `beta_hopper_amf`")]
    assert len(rows) == 3
    assert "**0.05**" in rows[1] and "**255 ± 7**" in rows[1] and "**" not in rows[0] + rows[2]
    # the last rows' forward velocity and time-limit fraction, mean ± sample σ over the two seeds
    assert rows[2].endswith("| 1.50 ± 0.71 | 0.50 ± 0.00 | finished |")
    variants[2]["status"] = "stopped at iteration 1"
    (tmp_path / "beta_hopper_amf" / "sweep.json").write_text(json.dumps({"variants": variants}))
    with pytest.raises(ValueError, match="variant 2"):
        experiments.select_variant(tmp_path / "beta_hopper_amf")


@pytest.mark.slow
def test_a_diverging_variant_stops_alone_and_the_sweep_exits_3(swept, tmp_path, capsys):
    """policy_lr = 1e30 turns variant 1 non-finite in its first training chunk; variant 0 (the
    fixture's variant 0, same program: the values are arguments) runs on unchanged."""
    run_dir = tmp_path / "nan"
    args = ["-m", "ppo.policy_lr=0.0003,1e30", *SWEEP[2:], *SMALL, f"run_dir={run_dir}"]
    assert sweep.run(args, verbose=False) == 3
    assert "variant ppo.policy_lr=1e30: non-finite" in capsys.readouterr().err
    status = [v["status"] for v in json.loads((run_dir / "sweep.json").read_text())["variants"]]
    assert status[0] == "finished" and status[1].startswith("non-finite")
    assert _no_wall(_rows(run_dir / DIRS[0])) == _no_wall(_rows(swept / DIRS[0]))
    # nothing past the divergence
    assert not (run_dir / "ppo.policy_lr=1e30" / "metrics.jsonl").read_text()


def test_a_run_dir_that_is_a_file_is_one_line_and_exit_2(tmp_path, capsys):
    path = tmp_path / "a_file"
    path.write_text("not a folder")
    rc = train_lib.main(["-m", "env.beta=0.1,0.2", "preset=smoke", f"run_dir={path}"])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and len(err.splitlines()) == 1 and err.startswith("amf_jax.train: cannot use")
