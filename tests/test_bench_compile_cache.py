"""experiments/bench_compile_cache.py: argument checks before any process starts (the bench itself takes
minutes: BENCHMARKS.md)."""
import pytest

from tests._scripts import load_script


def test_bad_arguments_exit_before_running():
    m = load_script("bench_compile_cache")
    for argv in (["--trials", "0"], ["--batch", "0"], ["--max-steps", "0"]):
        with pytest.raises(SystemExit, match="must be >= 1"):
            m.main(argv)


def test_folder_bytes(tmp_path):
    m = load_script("bench_compile_cache")
    assert m._folder_bytes(str(tmp_path / "none")) == 0
    (tmp_path / "a").mkdir()
    (tmp_path / "a" / "x").write_bytes(b"123")
    (tmp_path / "y").write_bytes(b"45")
    assert m._folder_bytes(str(tmp_path)) == 5
