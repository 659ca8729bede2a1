"""experiments/results_table.py: RESULTS.md from committed run reports."""
import json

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
    assert ("| run_a | `run.trials=10`<br>`train.low_light_prob=0.5` | clean | agentview | 0.150 / 0.190 | 60 [39, 78] "
            "| 50 [30, 70]") in text
    assert "No run" in results_table.build([]) and "Stage 3 of every method saw low-light RGB" not in text


def test_stage3_augmentation_and_event_camera_are_read_from_the_experiment(tmp_path):
    """A run whose experiment trained stage 3 on low-light RGB says so (its Ours / RGB only are augmented rows),
    and the event camera's place is shown (older records lack the field: the agentview)."""
    aug = {**DOC, "experiment": {"train": {"low_light_prob": 0.5}, "policy": {"event_camera": "wrist"}}}
    (tmp_path / "aug.json").write_text(json.dumps(aug))
    text = results_table.build([str(tmp_path / "aug.json")])
    assert "| aug | `run.trials=10`<br>`train.low_light_prob=0.5` | low-light p=0.5 | wrist | 0.150" in text
    assert "**Stage 3 of every method saw low-light RGB** (low-light p=0.5" in text and "event camera: wrist." in text


def test_summary_gets_a_column_pair_for_each_control(tmp_path):
    """A run with the blind control adds its columns; a run with one level shows no 'hardest' rate."""
    ctrl = {**DOC, "run_config": {**DOC["run_config"], "levels": ["clean"]},
            "counts": {"RGB only": {"clean": {"object": [4, 20]}}, "Blind (no image)": {"clean": {"object": [2, 20]}}}}
    (tmp_path / "a.json").write_text(json.dumps(DOC))
    (tmp_path / "b.json").write_text(json.dumps(ctrl))
    text = results_table.build([str(tmp_path / "a.json"), str(tmp_path / "b.json")])
    head = next(line for line in text.splitlines() if line.startswith("| run | overrides"))
    assert head.endswith("| RGB only Clean | RGB only hardest | Blind (no image) Clean | Blind (no image) hardest |")
    row_b = next(line for line in text.splitlines() if line.startswith("| b |"))
    assert row_b.endswith("| — | — | — | — | 20 [8, 42] | — | 10 [3, 30] | — |")
    row_a = next(line for line in text.splitlines() if line.startswith("| a |"))
    assert row_a.endswith("| 55 [34, 74] | 15 [5, 36] | — | — |")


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
