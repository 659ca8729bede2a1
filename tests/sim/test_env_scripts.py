"""``--set`` of the env scripts without a sim: experiments/show_tasks.py and bench_env.py (fields of the
``EnvConfig`` they build) and bench_render.py (fields of its ``render.Tiling``): applied after the script's own
flags, and a bad field or value stops with the valid fields listed before any scene is built."""
import argparse
import dataclasses
import re

import pytest

from eventvla_jax.sim import render
from eventvla_jax.sim.env import EnvConfig
from tests._scripts import load_script

ENV_FIELDS = re.escape(str(sorted(f.name for f in dataclasses.fields(EnvConfig))))


class Stop(Exception):
    """Raised by a stand-in where the script would start real work."""


def _stop(calls):
    def fake(*a, **kw):
        calls.append((a, kw))
        raise Stop
    return fake


def test_show_tasks_set_reaches_every_env_config(monkeypatch):
    mod = load_script("show_tasks")
    plain = mod.env_configs(64)
    assert plain == {"grid": EnvConfig(image_size=64, render_wrist=False, events=False),
                     "table": EnvConfig(image_size=16, render_wrist=False, events=False),  # expert.evaluate's default
                     "gif": EnvConfig(image_size=64, render_wrist=False, events=True)}
    cfgs = mod.env_configs(32, ["layout_shift=0.05", "dvs.threshold_on=0.3"])
    for k, c in cfgs.items():
        assert c == dataclasses.replace(plain[k], image_size=c.image_size, layout_shift=0.05,
                                        dvs=dataclasses.replace(c.dvs, threshold_on=0.3)), k
        assert c.dvs.threshold_on == 0.3
    assert cfgs["grid"].image_size == 32 and cfgs["table"].image_size == 16
    assert {c.image_size for c in mod.env_configs(32, ["image_size=48"]).values()} == {48}  # overrides --tile too
    calls = []
    monkeypatch.setattr(mod, "write_grid", _stop(calls))
    with pytest.raises(Stop):
        mod.main(["--suite", "goal", "--grid", "g.png", "--tile", "32", "--set", "shadows=true"])
    assert calls[0][1]["cfg"] == dataclasses.replace(plain["grid"], image_size=32, shadows=True)
    for item, match in [("shadow=true", f"unknown field 'shadow'; valid EnvConfig fields are {ENV_FIELDS}"),
                        ("prei.window=1", r"valid prei fields are \["), ("layout_shift=-1", "layout_shift must be"),
                        ("=1", "expected FIELD=VALUE")]:
        with pytest.raises(ValueError, match=match):
            mod.main(["--suite", "goal", "--grid", "g.png", "--set", item])
    assert len(calls) == 1


def test_bench_env_set_reaches_every_pipeline(monkeypatch):
    mod = load_script("bench_env")
    assert mod.env_configs(128) == {"b": EnvConfig(image_size=128, render_wrist=True, events=False),
                                    "c": EnvConfig(image_size=128, render_wrist=True, events=True),
                                    "e": EnvConfig(image_size=128, render_wrist=True, events=True,
                                                   event_frames="interp")}
    cfgs = mod.env_configs(32, ["dvs.threshold_on=0.3", "events=true", "shadows=true"])
    assert not cfgs["b"].events and cfgs["c"].events  # the pipelines' own event switch wins
    assert all(c.dvs.threshold_on == 0.3 and c.shadows and c.image_size == 32 for c in cfgs.values())
    calls = []
    monkeypatch.setattr(mod, "make_env", _stop(calls))
    with pytest.raises(Stop):
        mod.main(["--envs", "4", "--size", "32", "--set", "history=2"])
    assert calls[0][0][1] == EnvConfig(image_size=32, render_wrist=True, events=False, history=2)
    for item, match in [("histroy=2", f"unknown field 'histroy'; valid EnvConfig fields are {ENV_FIELDS}"),
                        ("dvs.capacity.x=1", "dvs.capacity is not a config section"),
                        ("history=0", "history must be an int >= 1")]:
        with pytest.raises(ValueError, match=match):
            mod.main(["--envs", "4", "--size", "32", "--set", item])
    assert len(calls) == 1


def test_bench_render_set_reaches_the_tiling(monkeypatch):
    mod = load_script("bench_render")
    ns = argparse.Namespace(tile=8, k_first=4, k_more=2, heavy_frac=0.125, sets=["tile=16", "heavy_frac=0.25"])
    assert mod.tiling_config(ns) == render.Tiling(tile=16, k_first=4, k_more=2, heavy_frac=0.25)
    assert mod.tiling_config(argparse.Namespace(tile=8, k_first=4, k_more=4, heavy_frac=0.125, sets=[])) == (
        render.Tiling())
    monkeypatch.setattr(mod, "sample_states", lambda *a, **k: pytest.fail("built a scene despite bad arguments"))
    for item, match in [("tiles=16", r"unknown field 'tiles'; valid Tiling fields are "
                                     r"\['heavy_frac', 'k_first', 'k_more', 'tile'\]"),
                        ("tile=128", "Tiling.tile must be <= 64"), ("tile", "expected FIELD=VALUE")]:
        with pytest.raises(ValueError, match=match):
            mod.main(["--suite", "goal", "--set", item])


def test_bench_env_checks_its_arguments_before_building_a_scene():
    mod = load_script("bench_env")
    a = mod.parse_args(["--suite", "object", "--collisions", "full", "--size", "16"])
    assert a.collisions == "full" and a.cfgs["c"].image_size == 16
    assert mod.parse_args(["--suite", "object"]).collisions is None  # the env config's default (coarse)
    with pytest.raises(ValueError, match="--collisions and --tasks need --suite"):
        mod.parse_args(["--collisions", "coarse"])
    with pytest.raises(SystemExit):
        mod.parse_args(["--suite", "object", "--collisions", "fine"])
    with pytest.raises(ValueError, match="image_size must be an int in"):
        mod.parse_args(["--size", "8"])

