"""Rollout viewer: `python -m amf_jax.render RUN_DIR [--out PAGE.html] [--assets DIR]`.

Restores the latest checkpoint of a run, plays one episode of the deterministic policy
(the Gaussian's mean, clipped to the action box, on observations normalised with the
checkpoint's running statistics) in one environment of the run's config, and writes brax's
HTML viewer of it (`brax.io.html`) with the episode's undelayed return above the scene.
With `num_seeds > 1` the policy of seed `--seed-index` is shown.

brax's page loads three.js, lil-gui, pako and its own viewer scripts from CDNs. With
`--assets DIR` (or `$AMF_JAX_JS_ASSETS`), a folder holding the npm packages
`three@0.150.1`, `lil-gui@0.18.0` and `pako@2.1.0` under `DIR/node_modules/` (e.g. made by
`npm install --prefix DIR three@0.150.1 lil-gui@0.18.0 pako@2.1.0`), the page is
self-contained instead: every script is inlined, the viewer's own modules taken from the
installed brax package, so it opens offline. Without it the page needs internet to show.
"""

import argparse
import base64
import dataclasses
import functools
import html
import json
import os
import re
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import yaml

from amf_jax import checkpoint, envs, networks, running_stats, train_state
from amf_jax import config as config_lib
from amf_jax import trainer as trainer_lib

ASSETS_ENV = "AMF_JAX_JS_ASSETS"
# Import specifier -> file under node_modules, as brax's index.html maps them (three 0.150.1).
_NPM_MODULES = {
    "three": "three/build/three.module.js",
    "three/addons/controls/OrbitControls.js": "three/examples/jsm/controls/OrbitControls.js",
    "lilgui": "lil-gui/dist/lil-gui.esm.min.js",
}
_BRAX_MODULES = ("viewer", "animator", "selector", "system")


@dataclasses.dataclass(frozen=True)
class Episode:
    pipeline_states: list  # brax pipeline states, one per step shown
    episode_return: float  # undelayed extrinsic return
    length: int
    iteration: int  # the checkpoint's iteration


def run_config(run_dir: str | Path) -> config_lib.TrainConfig:
    values = yaml.safe_load((Path(run_dir) / "config.yaml").read_text())
    return config_lib.from_dict(values)


@functools.cache
def _player(cfg: config_lib.TrainConfig):
    """(the checkpoint's state structure, the jitted episode) of a run config: built once per
    config in a process, so a second episode of the same run compiles nothing."""
    trainer = trainer_lib.make_trainer(cfg)
    init = trainer.init if cfg.num_seeds == 1 else jax.vmap(trainer.init)
    keys = (
        jax.random.PRNGKey(0)
        if cfg.num_seeds == 1
        else jax.random.split(jax.random.PRNGKey(0), cfg.num_seeds)
    )
    env = train_state.make_env(cfg.env)
    policy = networks.make_policy(env.observation_size, env.action_size, cfg.ppo.hidden)

    def episode(params, stats, rng):
        def step(env_state, _):
            mean, _ = policy.apply(params, running_stats.normalize(stats, env_state.obs))
            nxt = env.step(env_state, jnp.clip(mean, -1.0, 1.0))
            return nxt, (env_state.pipeline_state, nxt.done, nxt.info["episode/return"])

        first = env.reset(rng)
        return jax.lax.scan(step, first, None, length=cfg.env.episode_length)[1]

    return jax.eval_shape(init, keys), jax.jit(episode)


def play(run_dir: str | Path, seed_index: int = 0, key: int = 0) -> Episode:
    """One deterministic-policy episode from the run's latest checkpoint (at most
    env.episode_length steps; it ends at the first done)."""
    cfg = run_config(run_dir)
    like, episode = _player(cfg)
    state, record = checkpoint.load(run_dir, like)
    if cfg.num_seeds > 1:
        state = jax.tree.map(lambda x: x[seed_index], state)
    out = episode(state.policy.params, state.obs_stats, jax.random.PRNGKey(key))
    states, done, returns = jax.device_get(out)  # NumPy: cheap to slice per step
    length = int(np.argmax(done > 0)) + 1 if np.any(done > 0) else len(done)
    # states[t] is the state the t-th action was taken in; after the done step the env has
    # auto-reset, so the episode shows states 0 .. length-1.
    shown = [jax.tree.map(lambda x, t=t: x[t], states) for t in range(length)]
    return Episode(shown, float(returns[length - 1]), length, int(record["iteration"]))


def _data_url(text: str) -> str:
    return "data:text/javascript;base64," + base64.b64encode(text.encode()).decode("ascii")


def _inline(page: str, assets: Path) -> str:
    """Replace brax's CDN script tags with the scripts themselves (see the module docstring)."""
    modules = {name: (assets / "node_modules" / f).read_text() for name, f in _NPM_MODULES.items()}
    brax_js = Path(envs.brax_envs.__file__).resolve().parent.parent / "visualizer" / "js"
    for name in _BRAX_MODULES:
        source = (brax_js / f"{name}.js").read_text()
        # Relative imports can't resolve from a data: URL; give them import-map names.
        source = re.sub(r"from '\./(\w+)\.js'", r"from 'brax/\1'", source)
        modules[name if name == "viewer" else f"brax/{name}"] = source
    importmap = json.dumps({"imports": {k: _data_url(v) for k, v in modules.items()}})
    pako = (assets / "node_modules" / "pako" / "dist" / "pako.min.js").read_text()
    pako = pako.replace("</script", "<\\/script")
    page = re.sub(r'<script async src="[^"]*es-module-shims[^"]*"></script>', "", page)
    page = re.sub(
        r'<script type="importmap">.*?</script>',
        lambda _: f'<script type="importmap">{importmap}</script>',
        page,
        flags=re.S,
    )
    page = re.sub(
        r'<script src="[^"]*pako[^"]*"></script>',
        lambda _: f"<script>{pako}</script>",
        page,
    )
    if "unpkg.com" in page or "cdn.jsdelivr" in page:
        raise RuntimeError("brax's viewer page changed: a CDN script is left after inlining")
    return page


def page(run_dir: str | Path, episode: Episode, assets: Path | None) -> str:
    """brax's viewer page of the episode with a line naming the run, iteration and return."""
    from brax.io import html as brax_html

    cfg = run_config(run_dir)
    env = envs.make_env(cfg.env.name, episode_length=cfg.env.episode_length)
    text = brax_html.render(env.sys, episode.pipeline_states, height="92vh", colab=False)
    if assets is not None:
        text = _inline(text, assets)
    info = (
        f'<div id="amf-info" style="font:15px sans-serif;padding:6px 10px">'
        f"{html.escape(cfg.env.name)} | {html.escape(cfg.method.name)} | checkpoint iteration "
        f"{episode.iteration} | deterministic policy | episode return "
        f'<b id="amf-return">{episode.episode_return:.2f}</b> over {episode.length} steps</div>'
    )
    return text.replace("<body>", "<body>\n" + info, 1)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m amf_jax.render", description=__doc__.split("\n")[0]
    )
    parser.add_argument("run_dir")
    parser.add_argument("--out", help="the HTML page (default RUN_DIR/rollout.html)")
    parser.add_argument("--assets", default=os.environ.get(ASSETS_ENV), help="npm folder to inline")
    parser.add_argument("--seed-index", type=int, default=0)
    parser.add_argument("--key", type=int, default=0, help="PRNG seed of the episode's reset")
    args = parser.parse_args(argv)
    if checkpoint.latest_step(args.run_dir) is None:
        print(f"amf_jax.render: no checkpoint in {args.run_dir}", file=sys.stderr)
        return 2
    episode = play(args.run_dir, args.seed_index, args.key)
    out = Path(args.out or Path(args.run_dir) / "rollout.html")
    assets = Path(args.assets) if args.assets else None
    out.write_text(page(args.run_dir, episode, assets))
    where = "self-contained" if assets else "loads its scripts from CDNs"
    print(f"{out}: return {episode.episode_return:.2f} over {episode.length} steps ({where})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
