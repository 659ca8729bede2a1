"""experiments/bench_train_loop.py: the train loop against the bare step (arguments; a slow CPU smoke run)."""
import pytest

from tests._scripts import load_script

bench = load_script("bench_train_loop")


@pytest.mark.parametrize("argv, match", [(["--steps", "1"], "--steps must be >= 2"),
                                         (["--batch", "0"], "--batch must be >= 1"),
                                         (["--warmup", "0"], "--warmup must be >= 1"),
                                         (["--config", "huge"], "huge"),
                                         (["--set", "policy.widht=3"], "widht")])
def test_bad_arguments_stop_before_anything_compiles(argv, match):
    with pytest.raises(SystemExit, match=match):
        bench.parse_args(argv)


def test_arguments_reach_the_experiment_config():
    a = bench.parse_args(["--set", "policy.image_size=64", "--batch", "4"])
    assert a.exp.policy.image_size == 64 and a.batch == 4


@pytest.mark.slow
def test_tiny_cpu_smoke(tmp_path, capsys):
    res = bench.main(["--batch", "2", "--steps", "3", "--warmup", "1", "--json", str(tmp_path / "r.json")])
    assert [r["variant"] for r in res["rows"]] == list(bench.VARIANTS)
    assert all(r["ms_per_step"] > 0 for r in res["rows"]) and res["roofline_ms"] > 0
    text = capsys.readouterr().out
    assert "| library loop |" in text and "| roofline (" in text and (tmp_path / "r.json").exists()
