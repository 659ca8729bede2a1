"""Report: table layout and numbers, JSON, plot, GIF strip, bad inputs."""
import json
import os

import numpy as np
import pytest
from PIL import Image

from eventvla_jax.eval import report, stats

LEVELS = ["clean", "ll_severe"]
SUITES = ["spatial", "long"]


def _counts():
    return {
        "Ours": {"clean": {"spatial": (48, 50), "long": (45, 50)}, "ll_severe": {"spatial": (40, 50), "long": (30, 50)}},
        "RGB": {"clean": {"spatial": (49, 50), "long": (40, 50)}, "ll_severe": {"spatial": (10, 50), "long": (0, 50)}},
    }


def test_markdown_layout_and_values():
    md = report.markdown_table(_counts(), LEVELS, SUITES)
    lines = md.strip().splitlines()
    assert lines[0] == "| Level | Method | Spatial | Long | Avg. |"
    assert lines[1] == "|---|---|---|---|---|"
    rows = lines[2:6]
    assert [r.split("|")[1].strip() for r in rows] == ["Clean", "Clean", "LL-Severe", "LL-Severe"]
    assert [r.split("|")[2].strip() for r in rows] == ["Ours", "RGB", "Ours", "RGB"]
    lo, hi = stats.wilson(48, 50)
    cell = rows[0].split("|")[3].strip()
    assert cell == f"{96.0:.1f} [{100 * lo:.1f}, {100 * hi:.1f}]"  # Ours clean spatial, not the best
    assert rows[1].split("|")[3].strip().startswith("**98.0 [")  # RGB clean spatial is the best: bold
    lo, hi = stats.wilson(93, 100)  # pooled average of Ours at clean
    assert rows[0].split("|")[5].strip() == f"**93.0 [{100 * lo:.1f}, {100 * hi:.1f}]**"
    assert rows[3].split("|")[4].strip() == f"0.0 [0.0, {100 * stats.wilson(0, 50)[1]:.1f}]"
    assert "Wilson 95 % interval" in md and "trials per cell: 50" in md


def test_json_and_files(tmp_path):
    out = report.write_report(tmp_path / "run", _counts(), LEVELS, SUITES, meta={"seed": 3})
    doc = json.loads(open(out["json"]).read())
    assert doc["methods"] == ["Ours", "RGB"] and doc["levels"] == LEVELS and doc["suites"] == SUITES
    assert doc["meta"] == {"seed": 3}
    r = next(x for x in doc["rows"] if x["method"] == "RGB" and x["level"] == "ll_severe")
    assert r["cells"]["spatial"]["successes"] == 10 and r["cells"]["spatial"]["n"] == 50
    assert r["cells"]["spatial"]["rate"] == pytest.approx(0.2)
    assert r["average"]["successes"] == 10 and r["average"]["n"] == 100
    lo, hi = stats.wilson(10, 100)
    assert (r["average"]["ci_lo"], r["average"]["ci_hi"]) == pytest.approx((float(lo), float(hi)))
    assert open(out["markdown"]).read() == report.markdown_table(_counts(), LEVELS, SUITES)
    img = Image.open(out["plot"])
    assert img.format == "PNG" and img.size[0] > 100


def test_video_strip_and_gif(tmp_path):
    rng = np.random.default_rng(0)
    f = {"rgb": rng.random((3, 8, 8, 3)), "degraded": rng.random((3, 8, 8, 3)) * 0.1,
         "events": rng.random((3, 8, 8, 2)) * 1.5}
    s = report.video_strip(f, scale=2)
    assert s.shape == (3, 16, 48, 3) and s.dtype == np.uint8
    np.testing.assert_array_equal(s[:, ::2, :16:2], np.round(f["rgb"] * 255).astype(np.uint8))
    np.testing.assert_array_equal(s[:, ::2, 32::2, :2], np.round(np.clip(f["events"], 0, 1) * 255).astype(np.uint8))
    assert np.all(s[:, :, 32:, 2] == 0)
    p = report.write_gif(tmp_path / "v.gif", f, fps=5, scale=2)
    g = Image.open(p)
    assert g.format == "GIF" and g.n_frames == 3 and g.size == (48, 16)
    with pytest.raises(ValueError, match="missing 'events'"):
        report.video_strip({"rgb": f["rgb"], "degraded": f["rgb"]})
    with pytest.raises(ValueError, match="expected"):
        report.video_strip({**f, "degraded": f["rgb"][:, :4]})


def test_bad_counts_raise():
    c = _counts()
    with pytest.raises(ValueError, match="unknown low-light level 'll_bright'"):
        report.markdown_table(c, ["clean", "ll_bright"], SUITES)
    with pytest.raises(ValueError, match="no suite 'goal'"):
        report.markdown_table(c, LEVELS, ["spatial", "goal"])
    bad = {"Ours": {"clean": {"spatial": (51, 50)}}}
    with pytest.raises(ValueError, match="successes <= n"):
        report.to_json(bad)
    with pytest.raises(ValueError, match="must hold ints"):
        report.to_json({"Ours": {"clean": {"spatial": (1.0, 5)}}})
    with pytest.raises(ValueError, match="non-empty"):
        report.to_json({})


def test_plot_skipped_without_matplotlib(tmp_path, monkeypatch, capsys):
    import sys

    monkeypatch.setitem(sys.modules, "matplotlib", None)  # import matplotlib -> ImportError
    assert report.plot_levels(tmp_path / "p.png", _counts()) is None
    assert "plot skipped: matplotlib is not installed" in capsys.readouterr().out
    out = report.write_report(tmp_path / "r", _counts())
    assert out["plot"] is None and os.path.exists(out["markdown"]) and not os.path.exists(tmp_path / "p.png")


def test_failure_phase_table_pools_tasks_and_suites():
    from eventvla_jax.sim.env import PHASES

    assert set(report.PHASE_DISPLAY) == set(PHASES)
    phases = {"Ours": {"clean": {"object": {"a": {"success": 7, "not_lifted": 3}, "b": {"success": 5, "not_reached": 5}},
                                 "goal": {"c": {"no_probe": 2}}},
                       "ll_severe": {"object": {"a": {"not_reached": 10}}}},
              "RGB only": {"clean": {}, "ll_severe": {}}}  # evaluated before phases were recorded: left out
    pooled = report.pool_phases(phases)
    assert pooled == {"Ours": {"clean": {"success": 12, "not_lifted": 3, "not_reached": 5, "no_probe": 2},
                               "ll_severe": {"not_reached": 10}}}
    md = report.phase_table(phases, ["clean", "ll_severe"])
    lines = md.splitlines()
    assert lines[0] == ("| Level | Method | episodes | success | never reached the object | reached, never lifted it "
                        "| failed (task without a probe object) |")
    assert lines[2] == "| Clean | Ours | 22 | 12 (55 %) | 5 (23 %) | 3 (14 %) | 2 (9 %) |"
    assert lines[3] == "| LL-Severe | Ours | 10 | 0 (0 %) | 10 (100 %) | 0 (0 %) | 0 (0 %) |"
    assert "2 cm" in md and "RGB only" not in md
    assert report.phase_table(None, ["clean"]) == "" and report.phase_table({"x": {"clean": {}}}, ["clean"]) == ""
    with pytest.raises(ValueError, match="unknown failure phase 'lost'"):
        report.pool_phases({"Ours": {"clean": {"object": {"a": {"lost": 1}}}}})


def test_paired_comparisons_align_episodes_across_methods_and_levels():
    ep = {"Ours": {"clean": {"object": {"t0": "1111", "t1": "1101"}}, "ll_severe": {"object": {"t0": "1011", "t1": "1001"}}},
          "RGB": {"clean": {"object": {"t1": "1100", "t0": "1110"}}, "ll_severe": {"object": {"t0": "0000", "t1": "0001"}}},
          "Old": {"clean": {}, "ll_severe": {}}}  # units evaluated before episodes were recorded
    a = report.paired_outcomes(ep, "Ours", "clean", ["object"])
    assert a[("object", "t1", 2)] is False and sum(a.values()) == 7 and len(a) == 8
    assert report.paired_outcomes(ep, "Old", "clean", ["object"]) is None
    plan = [("Ours", "clean", "Ours", "ll_severe"), ("Ours", "ll_severe", "RGB", "ll_severe"), ("Ours", "clean", "Old", "clean")]
    rows = report.paired_comparisons(ep, plan, ["object"])
    assert len(rows) == 2  # the comparison with "Old" is left out
    drop, vs = rows
    # Ours clean vs dark: t0 trial 1 and t1 trial 1 lost, nothing gained
    assert (drop["only_a"], drop["only_b"], drop["both"], drop["n"]) == (2, 0, 5, 8)
    ref = stats.paired_difference(np.array([1, 1, 1, 1, 1, 1, 0, 1]), np.array([1, 0, 1, 1, 1, 0, 0, 1]))
    assert drop["ci_lo"] == ref["ci_lo"] and drop["ci_hi"] == ref["ci_hi"]
    # keys matched by task name, not by order: RGB's t1 comes first in its dict
    assert (vs["only_a"], vs["only_b"], vs["rate_b"]) == (4, 0, 1 / 8)
    md = report.paired_table(rows)
    assert "| Ours @ Clean | Ours @ LL-Severe | 8 | +25.0 [" in md and "| 4 / 0 |" in md and "McNemar" in md
    assert report.paired_table([]) == ""
    tiny_neg = {**drop, "ci_lo": -1e-17}  # a bound that rounds to zero prints as +0.0, not -0.0
    assert "[+0.0, " in report.paired_table([tiny_neg]) and "-0.0" not in report.paired_table([tiny_neg])
    with pytest.raises(ValueError, match="0/1 string"):
        report.paired_outcomes({"X": {"clean": {"object": {"t0": "1x"}}}}, "X", "clean", ["object"])
