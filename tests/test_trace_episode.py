"""experiments/trace_episode.py: the grasp / release detection and the trace rows against plain loops on random
episodes, and every argument error before anything loads or compiles."""
import numpy as np
import pytest

from tests._scripts import load_script

TE = load_script("trace_episode")
TASK = "bowl_on_stove_to_plate"


def _ref_events(grip, steps, start):
    """Loop reference: the first closing command at or after start, then the first opening one after it."""
    grasp = release = None
    for t in range(start, steps):
        if grasp is None and float(grip[t]) > 0:
            grasp = t
        elif grasp is not None and float(grip[t]) < 0:
            release = t
            break
    return grasp, release


def test_gripper_events_match_the_loop_on_random_episodes():
    rng = np.random.default_rng(0)
    for _ in range(300):
        n = int(rng.integers(1, 40))
        grip = rng.choice([-1.0, -0.3, 0.0, 0.4, 1.0], size=n).astype(np.float32)
        steps, start = int(rng.integers(0, n + 1)), int(rng.integers(0, 5))
        assert TE.gripper_events(grip, steps, start) == _ref_events(grip, steps, start)
    assert TE.gripper_events(np.array([-1, -1, 1, 1, -1.0]), 5, 0) == (2, 4)
    assert TE.gripper_events(np.array([1, 1, -1.0]), 3, 2) == (None, None)  # the close before start is skipped
    assert TE.gripper_events(np.array([1, 1, 1.0]), 3, 0) == (0, None)  # grasped, never released


def test_trace_rows():
    rng = np.random.default_rng(1)
    prop, act = rng.normal(size=(23, 8)), rng.normal(size=(23, 7))
    rows = TE.trace_rows(prop, act, steps=21, every=5)
    assert [r["t"] for r in rows] == [0, 5, 10, 15, 20]
    for r in rows:
        np.testing.assert_allclose(r["tcp"], prop[r["t"], :3], atol=5e-5)
        np.testing.assert_allclose(r["fingers"], prop[r["t"], 6:8], atol=5e-5)
        assert r["grip"] == pytest.approx(act[r["t"], 6], abs=5e-4)


@pytest.mark.parametrize("args, message", [
    (["--suite", "kitchen", "--task", TASK], "--suite 'kitchen'"),
    (["--suite", "spatial", "--task", "nope"], "is not a task of the spatial suite"),
    (["--suite", "spatial", "--task", TASK, "--levels", "clean", "dim"], "unknown level 'dim'"),
    (["--suite", "spatial", "--task", TASK, "--trials", "1", "1"], "--trials must be distinct"),
    (["--suite", "spatial", "--task", TASK, "--trials", "-1"], "--trials must be distinct"),
    (["--suite", "spatial", "--task", TASK, "--every", "0"], "--every must be >= 1"),
])
def test_bad_arguments_are_refused_before_anything_loads(tmp_path, capsys, args, message):
    with pytest.raises(SystemExit) as e:
        TE.parse_args(["--policy", str(tmp_path), *args])
    assert e.value.code == 2 and message in capsys.readouterr().err


def test_a_missing_policy_folder_is_refused(tmp_path, capsys):
    with pytest.raises(SystemExit):
        TE.parse_args(["--policy", str(tmp_path / "gone"), "--suite", "spatial", "--task", TASK])
    assert "no such folder" in capsys.readouterr().err
    a = TE.parse_args(["--policy", str(tmp_path), "--suite", "spatial", "--task", TASK, "--levels", "ll_extreme"])
    assert a.levels == ["ll_extreme"] and a.trials == [0]
