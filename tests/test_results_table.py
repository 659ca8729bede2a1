"""experiments/results_table.py: RESULTS.md from committed run reports."""
import json
import os

import pytest

from tests._scripts import load_script

results_table = load_script("results_table")

DOC = {
    "run_config": {"name": "tiny", "suites": ["object"], "tasks": {"object": ["a", "b"]}, "demos_per_task": 10,
                   "trials": 10, "levels": ["clean", "ll_severe"], "max_steps": None},
    "overrides": ["run.trials=10", "train.low_light_prob=0.5"], "command": "experiments/run_all.py --config tiny",
    "git": {"commit": "0123456789abcdef", "dirty": False}, "device": "cpu", "platform": "cpu",
    "finished": "2026-12-17 11:00:00 UTC",
    "training": {"train_eventvla": {"steps": 100, "loss": 0.3, "l_act": 0.15},
                 "train_rgb_only": {"steps": 100, "loss": 0.2, "l_act": 0.19}},
    "counts": {"Ours": {"clean": {"object": [12, 20]}, "ll_severe": {"object": [10, 20]}},
               "Ours w/o event": {"clean": {"object": [9, 20]}, "ll_severe": {"object": [0, 20]}},
               "RGB only": {"clean": {"object": [11, 20]}, "ll_severe": {"object": [3, 20]}}},
    "table3": [],
}


def test_results_page_holds_every_run_with_intervals(tmp_path):
    (tmp_path / "run_a.json").write_text(json.dumps(DOC))
    text = results_table.build([str(tmp_path / "run_a.json")])
    assert "## run_a" in text and "commit 0123456789" in text and "episodes run to the suite horizon" in text
    assert "60.0 [38.7, 78.1]" in text  # 12/20 with its Wilson interval, in the Table 1/2 layout
    assert "| run_a | LL-Severe | 60 [39, 78] | 50 [30, 70] | 45 [26, 66] | 0 [0, 16] | 55 [34, 74] | 15 [5, 36] |" in text
    # an old record without its experiment config: the knobs it lacks are '—', the losses come from `training`
    assert "| run_a | 10 | — | — | agentview | 0 | — | — | clean | — | all | full | Ours 0.150<br>RGB only 0.190 | cpu |" in text
    assert "No run" in results_table.build([]) and "Stage 3 of every method saw low-light RGB" not in text
    assert "Paired comparisons" not in text  # a report from before the per-episode outcomes has none
    row = {"a": "Ours", "level_a": "ll_severe", "b": "RGB only", "level_b": "ll_severe", "n": 20, "diff": 0.35,
           "ci_lo": 0.1, "ci_hi": 0.55, "only_a": 8, "only_b": 1, "p_mcnemar": 0.0391}
    (tmp_path / "run_p.json").write_text(json.dumps({**DOC, "paired": [row]}))
    text = results_table.build([str(tmp_path / "run_p.json")])
    assert "| Ours @ LL-Severe | RGB only @ LL-Severe | 20 | +35.0 [+10.0, +55.0] | 8 / 1 | 0.0391 |" in text


def test_stage3_augmentation_and_event_camera_are_read_from_the_experiment(tmp_path):
    """A run whose experiment trained stage 3 on low-light RGB says so (its Ours / RGB only are augmented rows),
    and the event camera's place is shown (older records lack the field: the agentview)."""
    aug = {**DOC, "experiment": {"train": {"low_light_prob": 0.5}, "policy": {"event_camera": "wrist"}}}
    (tmp_path / "aug.json").write_text(json.dumps(aug))
    text = results_table.build([str(tmp_path / "aug.json")])
    assert "| aug | 10 | — | — | wrist | 0 | — | — | low-light p=0.5 | 0 | all | full |" in text
    assert "**Stage 3 of every method saw low-light RGB** (low-light p=0.5" in text and "event camera: wrist." in text
    interp = {**aug, "run_config": {**DOC["run_config"], "event_frames": "interp"}}
    (tmp_path / "interp.json").write_text(json.dumps(interp))
    text = results_table.build([str(tmp_path / "interp.json")])
    assert "| interp | 10 | — | — | wrist, interpolated sub-frames | 0 |" in text
    assert "event camera: wrist, interpolated sub-frames." in text


def test_summary_gets_a_column_pair_for_each_control(tmp_path):
    """A run with the blind control adds its columns; a run with one level shows no 'hardest' rate."""
    ctrl = {**DOC, "run_config": {**DOC["run_config"], "levels": ["clean"]},
            "counts": {"RGB only": {"clean": {"object": [4, 20]}}, "Blind (no image)": {"clean": {"object": [2, 20]}}}}
    (tmp_path / "a.json").write_text(json.dumps(DOC))
    (tmp_path / "b.json").write_text(json.dumps(ctrl))
    text = results_table.build([str(tmp_path / "a.json"), str(tmp_path / "b.json")])
    text = text.split("## Targets")[0]  # the recipe and summary tables (the targets table follows them)
    head = next(line for line in text.splitlines() if line.startswith("| run | hardest level | Ours Clean"))
    assert head.endswith("| RGB only Clean | RGB only hardest | Blind (no image) Clean | Blind (no image) hardest |")
    row_b = [line for line in text.splitlines() if line.startswith("| b |")][-1]  # the rates (after the recipe)
    assert row_b.startswith("| b | — |") and row_b.endswith("| — | — | — | — | 20 [8, 42] | — | 10 [3, 30] | — |")
    row_a = [line for line in text.splitlines() if line.startswith("| a |")][-1]
    assert row_a.startswith("| a | LL-Severe |") and row_a.endswith("| 55 [34, 74] | 15 [5, 36] | — | — |")
    # a run without Clean (stress levels only) shows no Clean rate, and names its hardest level
    dark = {**DOC, "run_config": {**DOC["run_config"], "levels": ["ll_severe", "ll_extreme"]},
            "counts": {"RGB only": {"ll_severe": {"object": [3, 20]}, "ll_extreme": {"object": [2, 20]}}}}
    (tmp_path / "c.json").write_text(json.dumps(dark))
    text = results_table.build([str(tmp_path / "c.json")], plots=False).split("## Targets")[0]
    row_c = [line for line in text.splitlines() if line.startswith("| c |")][-1]
    assert row_c.startswith("| c | LL-Extreme |") and row_c.endswith("| — | 10 [3, 30] |")
    assert results_table.hardest_level(["clean"]) is None and results_table.hardest_level(["ll_dark", "clean"]) == "ll_dark"


def test_what_was_tried_reads_each_knob_from_the_run_and_experiment_configs(tmp_path):
    """The recipe table: demos, image size, cameras, layout shift, stage-1/3 steps, stage-3 RGB, event-path
    dropout, the chunk steps run (run.replan of the chunk length) and the collision model (absent: full), and every
    stage-3 method's final L_act."""
    doc = {**DOC, "run_config": {**DOC["run_config"], "demos_per_task": 25, "layout_shift": 0.05, "replan": 4,
                                 "collisions": "coarse"},
           "experiment": {"policy": {"image_size": 32, "use_wrist": True, "event_camera": "wrist", "chunk_len": 8},
                          "pretrain": {"num_steps": 4000},
                          "train": {"num_steps": 1500, "low_light_prob": 0.5, "event_path_dropout": 0.3}},
           "training": {"train_eventvla": {"steps": 1500, "loss": 0.3, "l_act": 0.1104},
                        "train_events_only": {"steps": 1500, "loss": 0.3, "l_act": 0.1175},
                        "pretrain_rgb": {"steps": 4000, "loss": 0.09, "l_act": 0.09}}}
    (tmp_path / "r.json").write_text(json.dumps(doc))
    text = results_table.build([str(tmp_path / "r.json")], plots=False)
    assert ("| r | 25 | 32 | yes | wrist | ±5 | 4,000 | 1,500 | low-light p=0.5 | 0.3 | 4 of 8 | coarse "
            "| Ours 0.110<br>Events only 0.117 | cpu |") in text
    assert text.index("## What was tried") < text.index("## Summary of the runs") < text.index("## r\n")


def test_event_path_dropout_reads_n_a_for_runs_without_a_routed_event_pathway():
    """RGB only and the blind controls have no event pathway to drop: the column says n/a, not the setting."""
    exp = {"train": {"num_steps": 1500, "event_path_dropout": 0.3}}
    docs = {"rgbonly": {"train_rgb_only": {"steps": 1, "loss": 0.1, "l_act": 0.1},
                        "train_blind": {"steps": 1, "loss": 0.1, "l_act": 0.1}},
            "mixed": {"train_rgb_only": {"steps": 1, "loss": 0.1, "l_act": 0.1},
                      "train_eventvla": {"steps": 1, "loss": 0.1, "l_act": 0.1}}}
    assert results_table.path_dropout({**DOC, "experiment": exp, "training": docs["rgbonly"]}) == "n/a"
    assert results_table.path_dropout({**DOC, "experiment": exp, "training": docs["mixed"]}) == "0.3"
    assert results_table.path_dropout({**DOC, "training": docs["mixed"]}) == "—"  # older record: no config
    assert not results_table.has_event_pathway("events_only") and results_table.has_event_pathway("unified")


def test_card_names_the_latency_machine_when_it_is_not_the_evaluations():
    gpu = {**DOC, "device": "NVIDIA H200", "platform": "gpu", "latency_device": "cpu"}
    assert "Card: NVIDIA H200 (gpu), latency timed on cpu; finished" in "\n".join(results_table.section("g", gpu))
    same = {**gpu, "latency_device": "NVIDIA H200"}
    assert "Card: NVIDIA H200 (gpu); finished" in "\n".join(results_table.section("g", same))


def test_results_page_refuses_a_file_that_is_no_report(tmp_path):
    (tmp_path / "x.json").write_text("{}")
    with pytest.raises(ValueError, match="not a run_all report.json"):
        results_table.build([str(tmp_path / "x.json")])


def test_section_says_when_stages_ran_at_other_commits(tmp_path):
    one = {"commit": "0123456789abcdef", "dirty": False}
    same = {**DOC, "stage_code": {"demos": one, "eval": one}}
    (tmp_path / "s.json").write_text(json.dumps(same))
    assert "more than one commit" not in results_table.build([str(tmp_path / "s.json")])
    mixed = {**DOC, "stage_code": {"demos": {"commit": "fedcba9876543210", "dirty": False}, "eval": one}}
    (tmp_path / "m.json").write_text(json.dumps(mixed))
    text = results_table.build([str(tmp_path / "m.json")])
    assert "**Numbers from more than one commit:** demos at fedcba9876; eval at 0123456789" in text


# ------------------------------------------------------------------------------------------ loss curves

CURVES = {"train_eventvla": {"step": [0.0, 50.0, 99.0], "loss": [1.0, 0.5, 0.3], "l_act": [0.8, None, 0.15]},
          "pretrain_rgb": {"step": [0.0], "loss": [2.0]}}


def _section(text: str, name: str) -> list[str]:
    lines = text.splitlines()
    i = lines.index(f"## {name}")
    j = next((k for k in range(i + 1, len(lines)) if lines[k].startswith("## ")), len(lines))
    return lines[i:j]


def test_loss_curves_are_plotted_and_linked_after_the_final_loss_table(tmp_path):
    """A report with curves gets <run>_loss.png beside it and its image line right after the final-loss table,
    linked from the page's folder; a report without curves gets neither."""
    reports = tmp_path / "results" / "learning"
    reports.mkdir(parents=True)
    (reports / "with.json").write_text(json.dumps({**DOC, "curves": CURVES}))
    (reports / "without.json").write_text(json.dumps(DOC))
    assert results_table.main(["--reports", str(reports), "--out", str(tmp_path / "RESULTS.md")]) == 0
    text = (tmp_path / "RESULTS.md").read_text()
    sec = _section(text, "with")
    assert (reports / "with_loss.png").stat().st_size > 1000 and not (reports / "without_loss.png").exists()
    i = sec.index("| train_rgb_only | 100 | 0.2000 | 0.1900 |")  # the table's last row
    assert sec[i + 1:i + 4] == ["", "![loss curves](results/learning/with_loss.png)", ""]
    assert not any("loss curves" in x for x in _section(text, "without"))
    # the same curves give the same bytes; --no-plots keeps (and still links) the PNG it finds
    png = (reports / "with_loss.png").read_bytes()
    (reports / "with_loss.png").unlink()
    results_table.plot_loss_curves(str(reports / "with_loss.png"), "with", CURVES)
    assert (reports / "with_loss.png").read_bytes() == png
    assert "![loss curves](with_loss.png)" in results_table.build([str(reports / "with.json")], out_dir=str(reports),
                                                                 plots=False)
    (reports / "with_loss.png").unlink()
    text = results_table.build([str(reports / "with.json")], out_dir=str(tmp_path), plots=False)
    assert "loss curves" not in text and not (reports / "with_loss.png").exists()


def test_loss_curves_without_matplotlib_leave_the_line_out(tmp_path, monkeypatch, capsys):
    import sys

    monkeypatch.setitem(sys.modules, "matplotlib", None)  # import matplotlib -> ImportError
    (tmp_path / "c.json").write_text(json.dumps({**DOC, "curves": CURVES}))
    text = results_table.build([str(tmp_path / "c.json")], out_dir=str(tmp_path))
    assert "## c" in text and "loss curves" not in text and not (tmp_path / "c_loss.png").exists()
    assert "loss plot skipped: matplotlib is not installed" in capsys.readouterr().out


def _run_dir(tmp_path, steps: dict, final: float = None) -> str:
    """A run folder whose stages log ``steps[stage]`` training rows (and a few eval rows) in metrics.jsonl,
    the last 5 % at DOC's final loss of the stage (``final`` instead if given)."""
    run = tmp_path / "run"
    for st, n in steps.items():
        (run / st).mkdir(parents=True)
        end = DOC["training"].get(st, {}).get("loss", 0.1) if final is None else final
        tail = n - max(1, n // 20)
        rows = [{"kind": "train", "step": s, "loss": 1.0 / (s + 1) if s < tail else end, "l_act": 0.5 / (s + 1),
                 "lr": 1e-3} for s in range(n)] + [{"kind": "eval", "step": n - 1, "loss": 7.0}]
        (run / st / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    return str(run)


def test_add_curves_backfills_a_committed_report_in_its_own_layout(tmp_path, capsys):
    from eventvla_jax.train.curves import binned_curves
    from eventvla_jax.train.loop import read_metrics

    run = _run_dir(tmp_path, {"train_eventvla": 100, "train_rgb_only": 100, "train_blind": 3})
    p = tmp_path / "r.json"
    p.write_text(json.dumps(DOC, indent=1, sort_keys=True))  # as run_all writes report.json
    assert results_table.main(["--add-curves", run, str(p)]) == 0
    assert "curves of train_eventvla, train_rgb_only" in capsys.readouterr().out
    new = json.loads(p.read_text())
    assert p.read_text() == json.dumps(new, indent=1, sort_keys=True)
    assert {k: v for k, v in new.items() if k not in ("curves", "curves_from")} == DOC and new["curves_from"] == run
    assert set(new["curves"]) == {"train_eventvla", "train_rgb_only"}  # the report's training stages only
    assert new["curves"]["train_eventvla"] == binned_curves(read_metrics(f"{run}/train_eventvla"))
    assert len(new["curves"]["train_eventvla"]["step"]) == 100 and new["curves"]["train_eventvla"]["loss"][0] == 1.0
    # a hand-edited report (keys not sorted) keeps its order; the new keys come last
    hand = {"note": "by hand", **DOC}
    q = tmp_path / "hand.json"
    q.write_text(json.dumps(hand, indent=1))
    results_table.add_curves(run, str(q))
    text = q.read_text()
    assert list(json.loads(text)) == [*hand, "curves", "curves_from"] and text == json.dumps(json.loads(text), indent=1)
    assert sorted(os.listdir(tmp_path)) == ["hand.json", "r.json", "run"]  # no temporary file left


def test_add_curves_refuses_a_step_mismatch_and_existing_curves(tmp_path, capsys):
    run = _run_dir(tmp_path, {"train_eventvla": 100, "train_rgb_only": 99})
    p = tmp_path / "r.json"
    p.write_text(json.dumps(DOC, indent=1, sort_keys=True))
    before = p.read_bytes()
    assert results_table.main(["--add-curves", run, str(p)]) == 1
    err = capsys.readouterr().err
    assert "nothing written" in err and "train_rgb_only: " in err and "has 99 training rows, the report says 100" in err
    assert "train_eventvla" not in err and p.read_bytes() == before
    with pytest.raises(ValueError, match=r"train_rgb_only: no .*train_rgb_only/metrics.jsonl"):
        results_table.add_curves(_run_dir(tmp_path / "b", {"train_eventvla": 100}), str(p))
    assert p.read_bytes() == before
    # same step counts, other losses: another run's folder
    with pytest.raises(ValueError, match=r"train_eventvla: .* ends at loss 0.25, the report says 0.3"):
        results_table.add_curves(_run_dir(tmp_path / "c", {"train_eventvla": 100, "train_rgb_only": 100}, 0.25), str(p))
    assert p.read_bytes() == before
    # existing curves: kept unless --force
    run = _run_dir(tmp_path / "ok", {"train_eventvla": 100, "train_rgb_only": 100})
    p.write_text(json.dumps({**DOC, "curves": CURVES, "curves_from": "elsewhere"}, indent=1, sort_keys=True))
    before = p.read_bytes()
    assert results_table.main(["--add-curves", run, str(p)]) == 1
    assert "already has curves (curves_from: elsewhere); --force replaces them" in capsys.readouterr().err
    assert p.read_bytes() == before
    assert results_table.main(["--add-curves", run, str(p), "--force"]) == 0
    new = json.loads(p.read_text())
    assert set(new["curves"]) == {"train_eventvla", "train_rgb_only"} and new["curves_from"] == run
    with pytest.raises(SystemExit):
        results_table.main(["--force", "--reports", str(tmp_path), "--out", str(tmp_path / "x.md")])  # no --add-curves


def test_success_plot_beside_the_report_is_linked_from_the_pages_folder(tmp_path):
    """<name>.png beside a report is linked relative to where the page is written (not to the repo root);
    a report without one gets no image line."""
    reports = tmp_path / "results" / "learning"
    reports.mkdir(parents=True)
    (reports / "a.json").write_text(json.dumps(DOC))
    (reports / "a.png").write_bytes(b"\x89PNG")
    (reports / "b.json").write_text(json.dumps(DOC))
    (tmp_path / "docs").mkdir()
    assert results_table.main(["--reports", str(reports), "--out", str(tmp_path / "docs" / "R.md"), "--no-plots"]) == 0
    text = (tmp_path / "docs" / "R.md").read_text()
    assert "![success vs level](../results/learning/a.png)" in _section(text, "a")
    assert not any("success vs level" in x for x in _section(text, "b"))


def test_held_out_errors_get_their_column_and_plot_points(tmp_path):
    """A report whose stages validated on held-out episodes shows the three open-loop errors (— where a stage
    has no such error); the curves' held-out points are drawn."""
    tr = {"pretrain_rgb": {"steps": 100, "loss": 0.3, "l_act": 0.3,
                           "held_out": {"step": 100, "val_l_act": 0.41, "val_l_act_ll_severe": 0.9}},
          "train_eventvla": {"steps": 100, "loss": 0.3, "l_act": 0.15,
                             "held_out": {"step": 100, "val_l_act": 0.2, "val_l_act_ll_severe": 0.25,
                                          "val_l_act_no_events": 0.5}}}
    (tmp_path / "h.json").write_text(json.dumps({**DOC, "training": tr}))
    text = results_table.build([str(tmp_path / "h.json")], plots=False)
    assert "| pretrain_rgb | 100 | 0.3000 | 0.3000 | 0.4100 / 0.9000 / — |" in text
    assert "| train_eventvla | 100 | 0.3000 | 0.1500 | 0.2000 / 0.2500 / 0.5000 |" in text
    assert "held-out L_act" not in results_table.build([str(_write(tmp_path, "plain", DOC))], plots=False)
    curves = {"pretrain_rgb": {"step": [0.0, 99.0], "loss": [1.0, 0.3], "l_act": [1.0, 0.3],
                               "val_step": [50.0, 100.0], "val_l_act": [0.6, 0.41], "val_l_act_ll_severe": [1.2, 0.9]}}
    path = results_table.plot_loss_curves(str(tmp_path / "h_loss.png"), "h", curves)
    assert path and os.path.getsize(path) > 1000


def _write(tmp_path, name, doc):
    p = tmp_path / f"{name}.json"
    p.write_text(json.dumps(doc))
    return p


def test_targets_table_judges_each_fused_policy_on_its_figures(tmp_path):
    """Issue 17's targets per run: met / missed with the figure each is judged on; rows a run lacks read '—'; a run
    without LL-Severe gets no row."""
    doc = {**DOC, "experiment": {"train": {"low_light_prob": 0.0}}, "counts": {
        "Ours": {"clean": {"object": [17, 20]}, "ll_severe": {"object": [15, 20]}},
        "Ours w/o event": {"clean": {"object": [16, 20]}, "ll_severe": {"object": [2, 20]}},
        "RGB only": {"clean": {"object": [16, 20]}, "ll_severe": {"object": [1, 20]}},
        "Ours + low-light aug.": {"clean": {"object": [12, 20]}, "ll_severe": {"object": [10, 20]}}}}
    (tmp_path / "run_t.json").write_text(json.dumps(doc))
    clean_only = {**DOC, "run_config": {**DOC["run_config"], "levels": ["clean"]}}
    (tmp_path / "run_c.json").write_text(json.dumps(clean_only))
    text = results_table.build([str(tmp_path / "run_t.json"), str(tmp_path / "run_c.json")], plots=False)
    assert "## Targets (issue 17)" in text
    # Ours 85 % (>= 80), w/o event -5 (within 5), RGB only -75 (>= 25 lost), +70 over RGB only, -10 (within 10)
    assert "| run_t | Ours | yes 85.0 | yes -5.0 | yes -75.0 | yes +70.0 | yes -10.0 | — |" in text
    # Ours + aug.: 60 %, no events-off row, the same RGB only, +45 over it, -10 of its own Clean rate
    assert "| run_t | Ours + low-light aug. | no 60.0 | — | yes -75.0 | yes +45.0 | yes -10.0 | — |" in text
    aug = {**doc, "counts": {**doc["counts"], "RGB only + low-light aug.": {"clean": {"object": [14, 20]}, "ll_severe": {"object": [8, 20]}}}}
    (tmp_path / "run_a.json").write_text(json.dumps(aug))
    text = results_table.build([str(tmp_path / "run_a.json")], plots=False)
    assert "| run_a | Ours + low-light aug. | no 60.0 | — | yes -75.0 | yes +45.0 | yes -10.0 | +10.0 |" in text
    assert "| run_c |" not in text.split("## Targets (issue 17)")[1].split("## ")[0]
    no_targets = results_table.build([str(tmp_path / "run_c.json")], plots=False)
    assert "## Targets" not in no_targets
    dark = {**doc, "experiment": {"train": {"low_light_prob": 0.5}}}  # every method's stage 3 on low-light RGB
    (tmp_path / "run_d.json").write_text(json.dumps(dark))
    assert "## Targets" not in results_table.build([str(tmp_path / "run_d.json")], plots=False)
