"""`python -m amf_jax.plot`: grouping by config, mean ± σ over seeds, the PNGs (no training)."""

import json
from statistics import stdev

import numpy as np
import pytest
import yaml

from amf_jax import plot


def _run(path, method, k, seeds, alpha_scale=1.0, offset=0.0, fusion="alpha", beta=0.02):
    """A synthetic run: config.yaml like the trainer's, 4 rows per seed in metrics.jsonl."""
    path.mkdir(parents=True)
    config = {
        "seed": seeds[0],
        "num_seeds": len(seeds),
        "run_dir": str(path),
        "env": {"name": "hopper", "delay": 40},
        "ppo": {"hidden": [64, 64]},
        "method": {"name": method, "num_models": k, "fusion": fusion, "beta": beta},
    }
    (path / "config.yaml").write_text(yaml.safe_dump(config))
    rows = []
    for seed in seeds:
        for i in range(1, 5):
            ret = None if i == 1 and seed == 0 else offset + 10.0 * i + seed
            rows.append(
                {
                    "seed": seed,
                    "iteration": i,
                    "env_steps": 128 * i,
                    "episode_return": ret,
                    "amf/alpha": alpha_scale * i * (seed + 1),
                }
            )
    (path / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    return path


@pytest.fixture
def runs(tmp_path):
    # Folder names say nothing true: grouping must come from config.yaml.
    return [
        _run(tmp_path / "k3_a", "amf", 2, [0, 1]),  # one run, two vmapped seeds
        _run(tmp_path / "k2_b", "amf", 2, [2]),
        _run(tmp_path / "x", "amf", 3, [0, 1], offset=100.0),
        _run(tmp_path / "y", "ppo", 2, [0, 1], offset=-5.0),
    ]


def test_groups_come_from_configs_not_folder_names(runs):
    groups = plot.group_runs(runs)
    assert [g["label"] for g in groups] == [
        "amf (method.num_models=2)",
        "amf (method.num_models=3)",
        "ppo",  # the only ppo group: nothing to tell apart
    ]
    assert [len(g["seeds"]) for g in groups] == [3, 2, 2]


def test_curve_is_mean_and_std_over_seeds_with_missing_values_left_out(runs):
    group = plot.group_runs(runs)[0]  # seeds 0, 1, 2; seed 0 has no return at step 128
    x, mean, std, n = plot.curve(group, "episode_return")
    assert n == 3 and list(x) == [128, 256, 384, 512]
    np.testing.assert_allclose(mean, [11.5, 21.0, 31.0, 41.0])  # (11+12)/2, (20+21+22)/3, ...
    # the sample σ (ddof = 1), as statistics.stdev computes it
    np.testing.assert_allclose(std, [stdev([11, 12])] + [stdev([0, 1, 2])] * 3)
    _, alpha, _, _ = plot.curve(group, "amf/alpha")
    np.testing.assert_allclose(alpha, np.arange(1, 5) * 2.0)  # mean of (seed + 1) = 2


def test_final_return_vs_k(runs):
    groups = plot.group_runs(runs)
    np.testing.assert_allclose(plot.final_return(groups[1], rows=2), [135.0, 136.0])


def test_cli_writes_the_three_pngs(runs, tmp_path, capsys):
    out = tmp_path / "plots"
    assert plot.main([str(r) for r in runs] + ["--out", str(out)]) == 0
    names = sorted(p.name for p in out.iterdir())
    assert names == ["alpha.png", "learning_curves.png", "return_vs_k.png"]
    for name in names:
        data = (out / name).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 10_000
    assert capsys.readouterr().out.split() == [
        str(out / n) for n in ("learning_curves.png", "alpha.png", "return_vs_k.png")
    ]


def test_a_label_keeps_its_colour_in_every_env_panel(tmp_path, monkeypatch):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    runs = [_run(tmp_path / "h_amf", "amf", 2, [0]), _run(tmp_path / "h_ppo", "ppo", 2, [0])]
    walker = [_run(tmp_path / "w_ppo", "ppo", 2, [0])]  # ppo comes first in this panel
    config = yaml.safe_load((walker[0] / "config.yaml").read_text())
    config["env"]["name"] = "walker2d"
    (walker[0] / "config.yaml").write_text(yaml.safe_dump(config))
    closed = []
    monkeypatch.setattr(plt, "close", closed.append)
    plot._band_plot(plt, plot.group_runs(runs + walker), "episode_return", "r", tmp_path / "a.png")
    hopper, walker2d = closed[0].axes
    colour = {
        ax.get_title(): {ln.get_label(): ln.get_color() for ln in ax.lines}
        for ax in (hopper, walker2d)
    }
    assert colour["hopper"]["ppo [1 seed]"] == colour["walker2d"]["ppo [1 seed]"] == "C1"
    assert colour["hopper"]["amf [1 seed]"] == "C0"


def test_a_legend_below_a_panel_leaves_the_panel_under_it_uncovered(tmp_path, monkeypatch):
    """Four envs make two rows of panels; each panel's legend hangs below it, so the layout
    must push the second row down past the first row's legends (README's summary figure)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    runs = []
    for env in ("hopper", "walker2d", "ant", "halfcheetah"):
        for method in ("amf", "ppo", "surprise", "curiosity", "hashing", "infogain"):
            path = _run(tmp_path / f"{env}_{method}", method, 2, [0])
            config = yaml.safe_load((path / "config.yaml").read_text())
            config["env"]["name"] = env
            (path / "config.yaml").write_text(yaml.safe_dump(config))
            runs.append(path)
    closed = []
    monkeypatch.setattr(plt, "close", closed.append)
    plot._band_plot(plt, plot.group_runs(runs), "episode_return", "r", tmp_path / "a.png")
    fig = closed[0]
    renderer = fig.canvas.get_renderer()
    axes = {ax.get_title(): ax for ax in fig.axes if ax.get_visible()}
    legend = axes["hopper"].get_legend().get_window_extent(renderer)
    below = axes["halfcheetah"].get_tightbbox(renderer)  # its title and tick labels too
    assert len(axes["hopper"].get_legend().get_texts()) == 6
    assert legend.y0 > below.y1, (legend, below)


def test_no_k_plot_when_runs_share_k(runs, tmp_path):
    paths = plot.plot(runs[:2], tmp_path / "p")
    assert sorted(p.name for p in paths) == ["alpha.png", "learning_curves.png"]


def test_k_axis_has_learned_alpha_only_and_never_pools_two_experiments(tmp_path, capsys):
    ppo = _run(tmp_path / "ppo", "ppo", 2, [0, 1], offset=-5.0)
    learned = _run(tmp_path / "a", "amf", 2, [0, 1, 2])
    static = _run(tmp_path / "m", "amf", 2, [0, 1], offset=500.0, fusion="max")
    other = _run(tmp_path / "c", "curiosity", 2, [0], offset=900.0)
    # Seed s returns offset + 10 i + s at rows i = 1..4 (seed 0: none at i = 1), so its final
    # return over the last 5 rows is offset + 25 + s, and offset + 30 for seed 0.
    panels = plot.k_axis(plot.group_runs([ppo, learned, static, other]))
    assert list(panels) == ["hopper"] and list(panels["hopper"]) == [0, 2]
    np.testing.assert_allclose(panels["hopper"][0], [25.0, 21.0])
    np.testing.assert_allclose(panels["hopper"][2], [30.0, 26.0, 27.0])
    assert capsys.readouterr().err == ""
    # Two learned-α runs at K = 2 that differ in β: no panel rather than one mixed point.
    small_beta = _run(tmp_path / "b", "amf", 2, [0, 1], beta=0.002)
    assert plot.k_axis(plot.group_runs([ppo, learned, small_beta])) == {}
    err = capsys.readouterr().err
    assert "no K plot for hopper: K = 2 has" in err and "beta=0.002" in err


def test_missing_metrics_is_an_error(tmp_path, capsys):
    assert plot.main([str(tmp_path)]) == 2
    assert "no metrics.jsonl" in capsys.readouterr().err


def test_bonus_and_behaviour_plots_from_list_metrics(tmp_path):
    run = _run(tmp_path / "amf", "amf", 2, [0, 1])
    rows = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]
    for r in rows:  # model j's ensemble term = (j + 1) * (seed + 1) * iteration
        s, i = r["seed"], r["iteration"]
        r["intrinsic/ensemble_term"] = [1.0 * (s + 1) * i, 2.0 * (s + 1) * i]
        r["intrinsic/progress"] = [0.1, None if s == 0 else 0.3]
        r["intrinsic/largest_fraction"] = [0.25, 0.75]
        r["model/param_norm_sq"] = [10.0, 20.0]
        r["rollout/forward_velocity"] = 0.5 * s
        r["episode_time_limit"] = None if i == 1 else 1.0 - s
    (run / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    (group,) = plot.group_runs([run])
    _, mean, std, n = plot.curve(group, "intrinsic/ensemble_term", 1)
    assert n == 2
    np.testing.assert_allclose(mean, 3.0 * np.arange(1, 5))  # 2 * mean(seed + 1) * i
    np.testing.assert_allclose(std, [stdev([2.0 * i, 4.0 * i]) for i in range(1, 5)])
    _, progress, _, _ = plot.curve(group, "intrinsic/progress", 1)
    np.testing.assert_allclose(progress, 0.3)  # seed 0's None left out
    x, y = plot.seed_series(group, "episode_time_limit")
    assert y.shape == (2, 4) and np.isnan(y[:, 0]).all()
    np.testing.assert_allclose(y[:, 1:], [[1.0] * 3, [0.0] * 3])
    paths = plot.plot([run], tmp_path / "p")
    assert sorted(p.name for p in paths) == [
        "alpha.png",
        "behaviour.png",
        "bonus.png",
        "learning_curves.png",
    ]
    # Runs without the new metrics (the committed ones) get neither plot.
    assert "bonus.png" not in {
        p.name for p in plot.plot([_run(tmp_path / "old", "amf", 2, [0])], tmp_path / "q")
    }


def _sweep(path, dirs, run=(True, True, False)):
    """A sweep's folder: sweep.json naming `dirs`, β 0.1, 0.2, ... (the last not run)."""
    variants = []
    path.mkdir()
    for i, (name, ran) in enumerate(zip(dirs, run, strict=True)):
        if ran:
            _run(path / name, "amf", 2, [0, 1], offset=10.0 * i, beta=0.1 * (i + 1))
        status = "finished" if ran else "pending"
        variants.append({"index": i, "dir": name, "status": status})
    (path / "sweep.json").write_text(json.dumps({"variants": variants}))
    return path


@pytest.mark.parametrize("dirs", [("method.beta=0.1", "method.beta=0.2", "method.beta=0.3"), "012"])
def test_a_sweep_folder_plots_each_variant_that_ran(tmp_path, capsys, dirs):
    """Variant directories named by overrides, or numbered as older sweeps have them."""
    sweep = _sweep(tmp_path / "sweep", list(dirs))
    assert plot.expand([sweep]) == [sweep / dirs[0], sweep / dirs[1]]
    groups = plot.group_runs(plot.expand([sweep]))
    assert [(g["label"], len(g["seeds"])) for g in groups] == [
        ("amf (method.beta=0.1)", 2),
        ("amf (method.beta=0.2)", 2),
    ]
    assert plot.main([str(sweep)]) == 0
    assert (sweep / "learning_curves.png").is_file()
    assert str(sweep / "learning_curves.png") in capsys.readouterr().out.split()


def test_a_sweep_with_no_variant_run_is_an_error(tmp_path, capsys):
    sweep = _sweep(tmp_path / "sweep", ["a=1", "a=2", "a=3"], run=(False, False, False))
    assert plot.main([str(sweep)]) == 2
    assert capsys.readouterr().err.strip() == f"amf_jax.plot: no metrics.jsonl(.gz) in {sweep}"


def test_runs_that_repeat_a_seed_are_drawn_apart_and_a_folder_counts_once(tmp_path, capsys):
    """A sweep variant on seeds 0-2 and a run of seed 0 of the same config: not one group of
    "[4 seeds]" with seed 0 twice, but one curve each, told apart by folder."""
    variant = _run(tmp_path / "beta" / "method.beta=0.02", "amf", 2, [0, 1, 2])
    single = _run(tmp_path / "hopper_amf_s0", "amf", 2, [0], offset=50.0)
    groups = plot.group_runs([variant, single, variant])
    assert [(g["label"], sorted(s for _, s in g["seeds"])) for g in groups] == [
        ("amf (method.beta=0.02)", [0, 1, 2]),
        ("amf (hopper_amf_s0)", [0]),
    ]
    err = capsys.readouterr().err.strip()
    assert err == f"amf_jax.plot: {variant}, {single} repeat a seed of one config: drawn apart"
    _, mean, _, n = plot.curve(groups[1], "episode_return")
    assert n == 1  # 50 + 10 i + seed 0 (none at i = 1), alone
    np.testing.assert_array_equal(mean, [np.nan, 70.0, 80.0, 90.0])
    # Distinct seeds of one config stay one group (the fixture's k3_a and k2_b: seeds 0-2).
    assert [len(g["seeds"]) for g in plot.group_runs([variant, variant])] == [3]
