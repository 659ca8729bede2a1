"""experiments/check_event_interp.py: interpolated vs rendered DVS sub-frames (the comparison, on arrays)."""
import numpy as np
import pytest

from tests._scripts import load_script

m = load_script("check_event_interp")


def _run(prei, success, agentview):
    return {"prei": prei, "success": success, "agentview": agentview}


def test_compare_counts_only_the_steps_up_to_success_and_matches_reference():
    rng = np.random.default_rng(0)
    b, t = 2, 5
    av = rng.integers(0, 255, (b, t, 4, 4, 3), dtype=np.uint8)
    pr = (rng.random((b, t, 4, 4, 3)) * (rng.random((b, t, 4, 4, 1)) < 0.3)).astype(np.float16)
    pi = np.clip(pr.astype(np.float64) + rng.normal(0, 0.05, pr.shape), 0, 1).astype(np.float16)
    succ = np.zeros((b, t), bool)
    succ[0, 2:] = True  # episode 0 succeeds at step 2: steps 0..2 count; episode 1 never: all 5
    res = m.compare(_run(pr, succ, av), _run(pi, succ, av), active=0.05)["episodes"]
    assert [r["steps"] for r in res] == [3, 5] and res[0]["success"] and not res[1]["success"]
    r0, i0 = pr[0, :3].astype(np.float64), pi[0, :3].astype(np.float64)
    assert res[0]["mae"] == pytest.approx(np.abs(i0 - r0).mean())
    assert res[0]["rel_l1"] == pytest.approx(np.abs(i0 - r0).sum() / r0.sum())
    ar, ai = r0.max(-1) > 0.05, i0.max(-1) > 0.05
    assert res[0]["iou"] == pytest.approx((ar & ai).sum() / (ar | ai).sum())
    assert res[0]["active_render"] == pytest.approx(ar.mean())
    p = m.pool(res)
    assert p["steps"] == 8 and p["mae"] == pytest.approx((3 * res[0]["mae"] + 5 * res[1]["mae"]) / 8)
    same = m.compare(_run(pr, succ, av), _run(pr, succ, av))["episodes"]
    assert all(r["mae"] == 0 and r["iou"] == 1.0 for r in same)


def test_compare_refuses_different_physics_and_the_cli_checks_its_arguments():
    av = np.zeros((1, 2, 4, 4, 3), np.uint8)
    pr = np.zeros((1, 2, 4, 4, 3), np.float16)
    succ = np.zeros((1, 2), bool)
    with pytest.raises(ValueError, match="physics is not the same"):
        m.compare(_run(pr, succ, av), _run(pr, succ, av + 1))
    with pytest.raises(SystemExit, match="--seeds"):
        m.main(["--seeds", "0"])
    with pytest.raises(SystemExit, match="not tasks of suite"):
        m.main(["--suite", "object", "--tasks", "nope"])
    with pytest.raises(SystemExit, match="event_camera"):
        m.main(["--camera", "ceiling"])


def test_arguments_are_checked_before_any_rollout():
    a = m.parse_args(["--suite", "object", "--tasks", "0,1", "--seeds", "2", "--image-size", "16"])
    assert a.ids == [0, 1] and a.base.image_size == 16 and a.base.events and len(a.names) == 10
    for argv, match in ((["--seeds", "0"], "--seeds must be >= 1"), (["--active", "1.5"], "--active must be in"),
                        (["--suite", "nope"], "nope"), (["--tasks", "lift"], "are not tasks of suite 'object'"),
                        (["--camera", "top"], "event_camera must be one of")):
        with pytest.raises(SystemExit, match=match):
            m.parse_args(argv)

