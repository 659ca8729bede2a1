"""experiments/train_rgb2event.py --source env (settings and sources: eventvla_jax.rgb2event.sources): the
switches and their defaults, the checks made before any episode is simulated, and a 2-step run on
env-rendered episodes of a one-cube scene (32 px, random actions)."""
from __future__ import annotations

import json

import pytest

import configs
from eventvla_jax.rgb2event import sources
from eventvla_jax.train.checkpoint import CheckpointError
from tests._scripts import load_script

script = load_script("train_rgb2event")

TINY_ENV = ["--config", "tiny", "--source", "env"]


def _settings(*argv):
    a = script.build_parser().parse_args(list(argv))
    return sources.env_settings(a, configs.get(a.config, "rgb2event"))


def test_env_source_switches_and_defaults():
    tiny = _settings(*TINY_ENV)
    assert tiny == {"source": "env", "suites": ["object"], "tasks": list(sources.TINY_TASKS), "policy": "expert",
                    "seed": 0, "start_steps": [10, 40], "batch": 5, "image_size": 32, "steps": 10,
                    "control_hz": 20.0}
    small = _settings("--config", "small", "--source", "env", "--video-policy", "mixed", "--video-seed", "3")
    assert small["suites"] == ["spatial", "object", "goal", "long"] and small["tasks"] is None
    assert (small["policy"], small["seed"], small["batch"], small["start_steps"]) == ("mixed", 3, 8, [10, 150])
    one = _settings(*TINY_ENV, "--suites", "goal", "--start-steps", "0", "5", "--env-batch", "2")
    assert one["suites"] == ["goal"] and one["tasks"] is None and one["start_steps"] == [0, 5] and one["batch"] == 2
    assert script.build_parser().parse_args([]).source == "synthetic"  # the default source is unchanged
    with pytest.raises(SystemExit):
        script.build_parser().parse_args(["--source", "camera"])


def test_env_source_checks_before_simulating(tmp_path):
    bad = [
        (["--suites", "kitchen"], "unknown suite"),
        (["--tasks", "fly"], r"unknown tasks \['fly'\] for suite 'object'"),
        (["--suites", "object", "goal", "--tasks", "pick_alphabet_soup_place_basket"], "one suite"),
        (["--suites", "goal", "goal"], "duplicates"),
        (["--start-steps", "5", "1"], "LO <= HI"),
        (["--env-batch", "0"], "--env-batch must be >= 1"),
    ]
    for extra, msg in bad:
        with pytest.raises(ValueError, match=msg):
            script.main(TINY_ENV + ["--run-dir", str(tmp_path / "r")] + extra)
    with pytest.raises(ValueError, match=r"\['--suites', '--video-policy'\] apply to --source env only"):
        script.main(["--config", "tiny", "--run-dir", str(tmp_path / "r"), "--suites", "goal", "--video-policy",
                     "random"])
    with pytest.raises(CheckpointError, match="--resume requested but no checkpoint"):
        script.main(TINY_ENV + ["--run-dir", str(tmp_path / "r"), "--resume"])
    assert not (tmp_path / "r").exists()


@pytest.fixture(scope="module")
def cube_factory():
    from eventvla_jax.sim import env as env_lib
    from eventvla_jax.sim import scene
    from eventvla_jax.sim.scene import Placement
    from tests.sim.conftest import CUBE_XY, cube_task

    m, info = scene.build_scene(["cube"], {"cube": Placement(*CUBE_XY)})
    calls = []

    def factory(suite, ecfg):
        calls.append((suite, ecfg))
        cfg = env_lib.EnvConfig(image_size=ecfg.image_size, control_dt=ecfg.control_dt, horizon=40,
                                render_wrist=ecfg.render_wrist, events=ecfg.events, event_fps=ecfg.event_fps)
        return env_lib.Env(m, info, [cube_task(info)], cfg)

    factory.calls = calls
    return factory


def test_env_source_wiring(cube_factory, tiny_cfg):
    """The settings reach the env video source (nothing is simulated here)."""
    from eventvla_jax.rgb2event import EnvVideoSource

    a = script.build_parser().parse_args(TINY_ENV + ["--tasks", "lift_cube", "--video-policy", "random", "--start-steps",
                                                     "1", "3", "--env-batch", "3", "--video-seed", "4"])
    settings = sources.env_settings(a, tiny_cfg, check_registry=False)
    n0 = len(cube_factory.calls)
    src = sources.make_env_source(settings, tiny_cfg, cube_factory)
    assert isinstance(src, EnvVideoSource) and len(cube_factory.calls) == n0 + 1
    assert (list(src.task_ids), src.policy, src.steps, src.seed, tuple(src.start_steps), src.batch) == (
        [0], "random", 10, 4, (1, 3), 3)
    (suite, ecfg) = cube_factory.calls[-1]
    assert suite == "object" and ecfg.image_size == 32 and not ecfg.events and not ecfg.render_wrist
    assert ecfg.control_dt == pytest.approx(1 / tiny_cfg.data.control_hz)
    two = sources.make_env_source({**settings, "suites": ["object", "goal"]}, tiny_cfg, cube_factory)
    assert isinstance(two, sources.MultiSuiteSource) and [s.seed for s in two.sources] == [4, 5]


def test_multi_suite_source_routes_ids():
    class Rec:
        def __init__(self, k):
            self.k, self.fetched = k, []

        def prefetch(self, ids):
            self.fetched.append(list(ids))

        def __call__(self, i, ts):
            return (self.k, i, len(ts))

    a, b, c = Rec("a"), Rec("b"), Rec("c")
    src = sources.MultiSuiteSource([a, b, c])
    assert [src(i, [0.0, 1.0]) for i in range(5)] == [("a", 0, 2), ("b", 0, 2), ("c", 0, 2), ("a", 1, 2),
                                                       ("b", 1, 2)]
    src.prefetch(range(5))
    assert (a.fetched, b.fetched, c.fetched) == ([[0, 1]], [[0, 1]], [[0]])
    with pytest.raises(ValueError, match="at least one source"):
        sources.MultiSuiteSource([])


def test_resume_needs_the_same_source(tmp_path, tiny_cfg, cube_factory):
    from flax import nnx

    from eventvla_jax.rgb2event import new_simulator
    from eventvla_jax.train.checkpoint import Checkpointer

    run = tmp_path / "run"
    ck = Checkpointer(run / "checkpoints")
    ck.save({"params": nnx.state(new_simulator(tiny_cfg), nnx.Param)}, step=1,
            meta={"rgb2event_config": tiny_cfg.to_dict()}, force=True)
    ck.close()
    argv = TINY_ENV + ["--run-dir", str(run), "--tasks", "lift_cube", "--video-policy", "random", "--quiet"]
    a = script.build_parser().parse_args(argv)
    (run / sources.SOURCE_FILE).write_text(json.dumps(sources.env_settings(a, tiny_cfg, check_registry=False)))
    n0 = len(cube_factory.calls)
    with pytest.raises(ValueError, match=r"trained on another video source \(differing: \['seed'\]\)"):
        script.main(argv + ["--resume", "--video-seed", "1"], env_factory=cube_factory)
    with pytest.raises(ValueError, match=r"another video source \(differing: .*'source'"):
        script.main(["--config", "tiny", "--run-dir", str(run), "--resume"])
    with pytest.raises(CheckpointError, match="already holds checkpoints"):
        script.main(argv, env_factory=cube_factory)
    assert len(cube_factory.calls) == n0  # every refusal came before an env was built


@pytest.mark.slow
def test_two_steps_on_env_episodes(tmp_path, cube_factory, tiny_cfg):
    from eventvla_jax.rgb2event import load_simulator

    run = tmp_path / "run"
    argv = TINY_ENV + ["--run-dir", str(run), "--tasks", "lift_cube", "--video-policy", "random", "--start-steps", "1",
                       "3", "--steps", "2", "--quiet"]
    with pytest.raises(ValueError, match=r"unknown tasks \[.lift_cube.\] for suite .object."):
        script.main(argv)  # the real registry has no such task
    res = script.main(argv + ["--suites", "object"], env_factory=cube_factory)
    assert res.end_step == 2 and len(res.history) == 2
    suite, ecfg = cube_factory.calls[-1]
    assert suite == "object" and ecfg.image_size == 32 and not ecfg.events and ecfg.control_dt == pytest.approx(0.05)
    saved = json.loads((run / "video_source.json").read_text())
    assert saved["source"] == "env" and saved["policy"] == "random" and saved["start_steps"] == [1, 3]
    _, cfg, side = load_simulator(run, tiny_cfg)
    assert side["step"] == 2 and side["meta"]["n_dropped_events"] == 0
    # the simulator trained on the env frames: the source's episodes made events
    assert all(r["loss"] > 0 for r in res.history)
    # eval_rgb2event scores it on held-out episodes of the same (rebuilt) env source
    eval_rgb2event = load_script("eval_rgb2event")
    n0 = len(cube_factory.calls)
    eval_rgb2event.main(["--config", "tiny", "--run-dir", str(run), "--png", str(tmp_path / "viz.png"),
                         "--examples", "1"], env_factory=cube_factory)
    assert len(cube_factory.calls) > n0 and cube_factory.calls[-1][0] == "object"


def test_eval_reads_the_trained_video_source(tmp_path, tiny_cfg):
    assert sources.trained_source(str(tmp_path), tiny_cfg) is None  # runs older than video_source.json
    f = tmp_path / "video_source.json"
    f.write_text(json.dumps({"source": "synthetic", "seed": 0}))
    assert sources.trained_source(str(tmp_path), tiny_cfg) is None
    f.write_text(json.dumps({"source": "custom", "type": "MySource"}))
    with pytest.raises(ValueError, match="caller-supplied video source"):
        sources.trained_source(str(tmp_path), tiny_cfg)
    f.write_text("{not json")
    with pytest.raises(ValueError, match="not a readable video-source record"):
        sources.trained_source(str(tmp_path), tiny_cfg)



def test_set_reaches_the_simulator_config():
    from eventvla_jax.rgb2event import cli

    a = cli.parser("x").parse_args(["--set", "data.dvs.capacity=1234", "--set", "train.num_steps=7"])
    cfg = cli.simulator_config(a)
    assert cfg.data.dvs.capacity == 1234 and cfg.train.num_steps == 7 and cfg.model == configs.get("tiny", "rgb2event").model
    with pytest.raises(SystemExit, match=r"--set data.nope: unknown field 'nope'; valid data fields are \["):
        cli.simulator_config(cli.parser("x").parse_args(["--set", "data.nope=1"]))
