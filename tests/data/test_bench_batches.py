"""experiments/bench_batches.py: the table of batch sources, on tiny sizes; bad sizes are refused."""
import json

import pytest

from tests._scripts import load_script


def test_bench_batches_prints_every_source_for_both_stages(tmp_path, capsys):
    bench = load_script("bench_batches")
    out = tmp_path / "rows.json"
    assert bench.main(["--size", "8", "--episodes", "2", "--steps", "12", "--batch", "4", "--repeats", "1",
                       "--history", "2", "--chunk", "2", "--json", str(out)]) == 0
    text = capsys.readouterr().out
    rows = json.loads(out.read_text())["rows"]
    assert [(r["stage"], r["source"]) for r in rows] == [
        (s, src) for s in ("stage 1 (no events)", "stage 3 (events)")
        for src in ("host get", "host get + device_put", "device gather", "device copy (ceiling)")]
    assert all(r["ms"] > 0 and r["mb"] > 0 for r in rows) and "| stage 3 (events) | device gather |" in text
    # the stage-3 batch holds the event history and future-PREI target: more bytes than stage 1's
    assert rows[4]["mb"] > rows[0]["mb"]
    with pytest.raises(SystemExit):
        bench.main(["--batch", "0"])
