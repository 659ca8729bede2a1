"""eventvla_jax.train.curves: binned loss curves against a slow float64 NumPy reference, and the edge cases."""
import json
import math

import numpy as np
import pytest

from eventvla_jax.train.curves import LOSS_KEYS, binned_curves


def reference(rows, m, keys=LOSS_KEYS):
    """Bin b holds the training rows with b * span <= (step - lo) * m < (b + 1) * span (the last bin also its right
    edge), tested row by row in integers; each point the float64 mean step and the mean of the finite values."""
    tr = [r for r in rows if r.get("kind", "train") == "train"]
    steps = np.array([r["step"] for r in tr], np.int64)
    present = [k for k in keys if any(k in r for r in tr)]
    out = {"step": [], **{k: [] for k in present}}
    lo, span = steps.min(), steps.max() - steps.min()
    for b in range(m):
        x = (steps - lo) * m
        idx = np.flatnonzero((x >= b * span) & ((x < (b + 1) * span) | (b == m - 1)))
        if idx.size == 0:
            continue
        out["step"].append(float(np.mean(steps[idx].astype(np.float64))))
        for k in present:
            v = np.array([tr[i].get(k, np.nan) for i in idx], np.float64)
            v = v[np.isfinite(v)]
            out[k].append(float(np.mean(v)) if v.size else None)
    return out


def random_rows(rng, n: int):
    """n training rows (shuffled, a few repeated steps, NaN / inf values, rows without l_evt or l_deriv) and
    eval rows with huge losses that must not count."""
    steps = np.sort(rng.choice(5000, size=n, replace=False))
    steps[5:8] = steps[4]  # a resumed stage can log one step twice
    rows = []
    for s in steps:
        r = {"kind": "train", "step": int(s), "time": 1.0, "lr": 1e-4,
             **{k: float(rng.lognormal(-1.0, 0.5)) for k in ("loss", "l_act")}}
        if rng.random() < 0.7:
            r["l_evt"] = float(rng.lognormal(-2.0, 0.3))
        if rng.random() < 0.05:
            r["loss"] = float(rng.choice([np.nan, np.inf, -np.inf]))
        rows.append(r)
    rows += [{"kind": "eval", "step": int(s), "loss": 1e9} for s in steps[::50]]
    rng.shuffle(rows)
    return rows


def assert_close(got, want):
    assert list(got) == list(want)
    for k in want:
        assert [v is None for v in got[k]] == [v is None for v in want[k]], k
        g = np.array([np.nan if v is None else v for v in got[k]])
        w = np.array([np.nan if v is None else v for v in want[k]])
        np.testing.assert_allclose(g, w, rtol=1e-12, atol=0, equal_nan=True, err_msg=k)


@pytest.mark.parametrize("m", [1, 2, 7, 100, 999])
def test_matches_the_float64_reference(m):
    rng = np.random.default_rng(m)
    rows = random_rows(rng, 1000)
    got = binned_curves(rows, m)
    assert_close(got, reference(rows, m))
    assert 1 <= len(got["step"]) <= m and "l_deriv" not in got  # no row has it
    assert got["step"] == sorted(got["step"])
    json.dumps(got, allow_nan=False)  # plain JSON: None, never NaN


def test_a_bin_whose_values_are_all_non_finite_gives_none():
    rows = [{"kind": "train", "step": s, "loss": math.nan if s < 10 else 1.0, "l_act": 2.0} for s in range(20)]
    got = binned_curves(rows, 2)
    assert got == {"step": [4.5, 14.5], "loss": [None, 1.0], "l_act": [2.0, 2.0]}


def test_fewer_rows_than_points_give_one_point_per_row_in_step_order():
    rows = [{"kind": "train", "step": s, "loss": v} for s, v in ((4, 0.1), (0, 0.5), (1, math.nan), (100, 0.05))]
    got = binned_curves(rows, 100)
    assert got == {"step": [0.0, 1.0, 4.0, 100.0], "loss": [0.5, None, 0.1, 0.05]}
    assert binned_curves(rows, 4) == got  # as many rows as points: still one each
    assert len(binned_curves(rows, 3)["step"]) == 2  # bins of 33.3 steps: 0, 1, 4 share the first


def test_missing_keys_other_kinds_one_step_and_no_rows():
    rows = [{"kind": "train", "step": 3, "loss": 1.0}, {"kind": "train", "step": 3, "loss": 3.0},
            {"kind": "train", "step": 3, "loss": 2.0}, {"kind": "eval", "step": 3, "loss": 9.0, "l_act": 9.0}]
    assert binned_curves(rows, 2) == {"step": [3.0], "loss": [2.0]}  # one step: one bin; l_act only in eval
    assert binned_curves(rows, 2, keys=("l_act", "loss", "w_evt")) == {"step": [3.0], "loss": [2.0]}
    assert binned_curves([{"step": 0, "loss": 1.0}], 5) == {"step": [0.0], "loss": [1.0]}  # no kind: training
    assert binned_curves([], 10) == {"step": []}
    assert binned_curves(rows[3:], 10) == {"step": []}


@pytest.mark.parametrize("bad", [0, -3, 2.5, "10", None, True, 1.0])
def test_bad_max_points_is_refused(bad):
    with pytest.raises(ValueError, match="max_points must be an int >= 1"):
        binned_curves([{"kind": "train", "step": 0, "loss": 1.0}], bad)


def test_a_training_row_without_a_step_is_refused():
    with pytest.raises(ValueError, match="training row 1 has no finite 'step'"):
        binned_curves([{"kind": "train", "step": 0, "loss": 1.0}, {"kind": "train", "loss": 1.0}])
    assert binned_curves([{"kind": "train", "step": np.int64(2), "loss": np.float32(0.5)}]) == {"step": [2.0],
                                                                                               "loss": [0.5]}


def test_final_losses_are_the_mean_of_the_last_5_percent():
    from eventvla_jax.train.curves import final_losses

    rng = np.random.default_rng(3)
    for n in (1, 7, 19, 20, 41, 1000):
        rows = [{"step": s, "loss": float(rng.normal()), "l_act": float(rng.normal())} for s in range(n)]
        k = max(1, n // 20)
        want = {key: float(np.mean(np.array([r[key] for r in rows[-k:]], np.float64))) for key in ("loss", "l_act")}
        got = final_losses(rows)
        assert set(got) == {"loss", "l_act"}
        np.testing.assert_allclose([got["loss"], got["l_act"]], [want["loss"], want["l_act"]], rtol=1e-12)
