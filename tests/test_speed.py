"""Issue 20's speed pieces: named recipes, supersampled rendering, the speed bench's bookkeeping."""

from __future__ import annotations

import json

import mujoco
import numpy as np
import pytest

from april.config import ConfigError, EnvConfig, RunConfig, load_config
from april.envs import make
from april.envs.render import Renderer, make_camera
from april.recipes import RECIPES, recipe


def test_a_recipe_lies_under_the_file_and_the_overrides(tmp_path):
    cfg = load_config(preset="quick")
    for key, value in recipe("quick").items():
        node = cfg
        for part in key.split("."):
            node = getattr(node, part)
        assert (node.value if hasattr(node, "value") else node) == value, key
    f = tmp_path / "c.json"
    f.write_text(json.dumps({"perception": {"epochs": 2}, "budget": {"eval_episodes": 7}}))
    layered = load_config(f, ["budget.eval_episodes=9"], preset="quick")
    assert layered.perception.epochs == 2  # the file over the recipe
    assert layered.budget.eval_episodes == 9  # --set over the file
    assert (
        layered.budget.iterations == recipe("quick")["budget.iterations"]
    )  # the recipe where nothing else speaks
    assert layered.explore.goal_resamples == recipe("quick")["explore.goal_resamples"]


def test_default_is_the_defaults_and_v1_is_the_old_recipe():
    assert load_config(preset="default") == RunConfig()
    v1 = load_config(preset="v1")
    assert v1.perception.epochs == 30 and v1.env.antialias == "msaa"
    assert (v1.perception.batch_size, v1.perception.lr) == (64, 3e-3)
    new = RunConfig().perception
    assert new.epochs < v1.perception.epochs and new.batch_size < v1.perception.batch_size
    assert RunConfig().env.antialias == "supersample" != v1.env.antialias
    assert set(RECIPES) == {"default", "v1", "quick"}
    assert v1.perception.draw_epochs == 0 < new.draw_epochs  # v1 decoded with the fit's own decoder


def test_unknown_preset_and_non_object_file_are_refused(tmp_path):
    with pytest.raises(ConfigError, match="preset 'turbo'.*default, v1, quick"):
        load_config(preset="turbo")
    f = tmp_path / "list.json"
    f.write_text("[1, 2]")
    with pytest.raises(ConfigError, match="must hold one object"):
        load_config(f)


def test_supersampling_is_the_mean_of_a_twice_as_large_render():
    env = make(EnvConfig(antialias="supersample"))
    try:
        env.reset(seed=3)
        img = env.render()
        model, data = env.model, env.data
        model.vis.quality.offsamples = 0
        big = mujoco.Renderer(model, height=128, width=128)
        try:
            big.update_scene(data, camera=make_camera(env.cfg.camera))
            full = big.render().astype(np.float64)
        finally:
            big.close()
        expect = np.floor(full.reshape(64, 2, 64, 2, 3).sum(axis=(1, 3)) / 4 + 0.5)
        assert img.shape == (64, 64, 3) and img.dtype == np.uint8
        assert np.abs(img.astype(np.float64) - expect).max() <= 1
    finally:
        env.close()


def test_the_antialias_modes_differ_only_at_edges():
    images = {}
    for mode in ("msaa", "supersample", "none"):
        env = make(EnvConfig(antialias=mode))
        try:
            env.reset(seed=5)
            images[mode] = env.render().astype(np.float64)
        finally:
            env.close()
    ss, ms, none = images["supersample"], images["msaa"], images["none"]
    assert 0 < np.abs(ss - ms).mean() < 4  # four samples a pixel either way
    assert np.abs(none - ms).mean() > np.abs(ss - ms).mean()  # one sample: further off
    assert np.median(np.abs(ss - ms)) == 0  # flat regions are the same


def test_unknown_antialias_is_refused_at_the_field():
    with pytest.raises(ConfigError, match="env.antialias"):
        load_config(overrides={"env.antialias": "fxaa"})
    env = make(EnvConfig())
    with pytest.raises(ValueError, match="antialias"):
        Renderer(env.model, 64, env.cfg.camera, "fxaa")
    env.close()


def test_speed_bench_phase_grouping_and_summary():
    from april.bench.speed import PHASES, phase_seconds, report, summarise

    secs = {"explore": 3.0, "fit_gp": 1.0, "fit_perception": 5.0, "imagine": 2.0, "relabel": 0.5,
            "update": 1.5, "evaluate": 4.0, "done": 9.0}  # fmt: skip
    grouped = phase_seconds(secs)
    assert grouped == {"explore": 3.0, "fit_gp": 1.0, "fit_perception": 5.0, "rl": 4.0, "evaluate": 4.0}

    def seed(total: float, fit: float) -> dict:
        row = {"wall_s": total, "phases": dict.fromkeys(PHASES, 1.0) | {"fit_perception": fit},
               "quality": {"avg_len": 3.0, "success": 1.0}}  # fmt: skip
        return {"total_s": total, "rows": {"gt": row, "perceived_n6_m6_w1.0": dict(row)}}

    per = {"v1": [seed(1000.0, 200.0), seed(800.0, 100.0)], "default": [seed(300.0, 50.0), seed(200.0, 25.0)]}
    quick = {"wall_s": 60.0, "avg_len": 3.0, "success": 0.95, "eval_episodes": 30}
    d = summarise(per, quick, None)
    assert d["seed_speedup"] == pytest.approx(900 / 250)
    assert d["fit_perception_speedup"] == pytest.approx(300 / 75)  # two rows per seed, mean over seeds
    assert d["rows"]["gt"]["old_s"] == 900 and d["rows"]["gt"]["new_s"] == 250
    assert d["quality"]["v1"]["gt"]["avg_len"] == [3.0, 3.0]
    d.update(device="cpu", seeds=2, quick=False, load_avg_1m=0.0, validation_seed=50_000)
    text = report(d)
    assert "[x] fit_perception_speedup 4.00×" in text and "[x] seed_speedup 3.60×" in text
    assert "[x] quick preset 60 s" in text


@pytest.mark.parametrize(
    "device",
    ["cpu", pytest.param("cuda", marks=pytest.mark.skipif("not __import__('torch').cuda.is_available()"))],
)
def test_the_auto_encoder_the_actor_critic_and_the_gp_train_on_the_device(device):
    import torch

    from april.a2c import A2C
    from april.config import A2CConfig, GPConfig, PerceptionConfig
    from april.envs.dataset import collect_random
    from april.episodes import EpisodeBatch
    from april.gp import GPDynamics
    from april.perception import train_perception
    from april.pipeline import resolve_device

    dev = torch.device(resolve_device(device))
    ds = collect_random(EnvConfig(max_steps=10), 2, seed=1_000_000, goal_resamples=1)
    frames, states = ds.perception_frames()
    cfg = PerceptionConfig(epochs=1, channels=(8, 8, 8, 8), hidden=16)
    model, _ = train_perception(frames, states, cfg, seed=0, device=device)
    assert model.device.type == dev.type
    gp = GPDynamics.from_dataset(ds, GPConfig(train_iters=2), device=device)
    assert gp.device.type == dev.type and next(gp.model.parameters()).device.type == dev.type
    agent = A2C(obs_dim=6, cfg=A2CConfig(hidden=8, batch_size=4), device=device, seed=0)
    assert next(agent.net.parameters()).device.type == dev.type
    n, h = 2, 3
    batch = EpisodeBatch(np.zeros((n, h + 1, 6)), np.zeros((n, h, 3)), -np.ones((n, h)),
                         np.full(n, h), np.zeros(n, bool), "sim")  # fmt: skip
    from april.replay import ReplayBuffer

    buf = ReplayBuffer(10, h, 6, 3, 0.95)
    buf.add(batch)
    stats = agent.update(buf.sample(4, np.random.default_rng(0)))
    assert np.isfinite(stats["loss"])


def test_bench_flags_are_for_the_speed_bench_only():
    from typer.testing import CliRunner

    from april.cli import app

    res = CliRunner().invoke(app, ["bench", "envs", "--seeds", "2"])
    assert res.exit_code == 2 and "--seeds is for `april bench speed` only" in res.output
    res = CliRunner().invoke(app, ["bench", "speed", "--device", "tpu"])
    assert res.exit_code == 2 and "--device: one of auto, cpu, cuda" in res.output


def test_train_refuses_an_unknown_preset_before_anything_runs(tmp_path):
    from typer.testing import CliRunner

    from april.cli import app

    res = CliRunner().invoke(app, ["train", "--preset", "turbo", "--out", str(tmp_path)])
    assert res.exit_code == 2 and "preset 'turbo'" in res.output
    assert not any(tmp_path.iterdir())


def test_only_re_measures_the_named_part_and_carries_every_other_figure(tmp_path):
    """``april bench speed --only quick``: the quick preset is run again (here at the bench's smoke
    size) and replaces its figures; every other figure is the earlier run's, byte for byte, and the
    report says which run each comes from. A part it does not know, or no earlier run, is refused."""
    import json

    from april.bench.speed import PHASES, remeasure, report, summarise
    from april.results import write_results

    row = {"wall_s": 100.0, "phases": dict.fromkeys(PHASES, 1.0), "quality": {"avg_len": 3.0, "success": 1.0}}
    per = {
        "v1": [{"total_s": 900.0, "rows": {"gt": row}}],
        "default": [{"total_s": 300.0, "rows": {"gt": row}}],
    }
    earlier = summarise(per, {"wall_s": 1e6, "avg_len": 9.0, "success": 0.1, "eval_episodes": 30}, None)
    earlier.update(device="cpu", seeds=1, quick=True, load_avg_1m=0.0, validation_seed=50_000)
    with pytest.raises(ValueError, match="needs .*speed_quick.json"):
        remeasure("speed_quick", "quick", True, "cpu", results_dir=tmp_path)
    write_results(
        "speed_quick", earlier, report(earlier), command="april bench speed --quick", results_dir=tmp_path
    )
    with pytest.raises(ValueError, match="--only: one or more of quick, table3"):
        remeasure("speed_quick", "quick,turbo", True, "cpu", results_dir=tmp_path)
    before = json.loads((tmp_path / "speed_quick.json").read_text())
    remeasure("speed_quick", "quick", True, "cpu", results_dir=tmp_path)
    after = json.loads((tmp_path / "speed_quick.json").read_text())
    qp = after["quick_preset"]
    assert 0 < qp["wall_s"] < 1e6 and qp["eval_episodes"] == 5 and 0 <= qp["success"] <= 1  # measured now
    for key in ("rows", "seed_s", "fit_perception_speedup", "quality", "table3_new_s"):
        assert after[key] == before[key], key
    assert after["measured"] == {"command": "april bench speed --quick", "date": before["meta"]["date"]}
    assert set(after["remeasured"]) == {"quick"}
    text = (tmp_path / "speed_quick.md").read_text()
    assert "`quick` re-measured on" in text and f"full run of {before['meta']['date']}" in text


def test_every_preset_the_train_help_lists_is_accepted() -> None:
    """Issue 36: `april train --help` and --preset read one registry (april.recipes): each preset the
    help names resolves (`april config --preset X` prints its config), and no other is listed."""
    import json
    import re

    from typer.testing import CliRunner

    from april.cli import app
    from april.recipes import RECIPES

    runner = CliRunner()
    out = runner.invoke(app, ["train", "--help"], terminal_width=400).output
    help_text = " ".join(re.sub(r"[│╭╮╰╯─]", " ", out).split())  # rich's box, wrapped lines joined
    listed = re.findall(r"(?:under the file and --set: |; )(\w+) \(", help_text)
    assert listed and set(listed) == set(RECIPES), help_text
    for name in listed:
        res = runner.invoke(app, ["config", "--preset", name])
        assert res.exit_code == 0, res.output
        assert json.loads(res.output)["name"]  # a whole RunConfig, validated
