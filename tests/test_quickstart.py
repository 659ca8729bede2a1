"""The README's main job runs end to end (tiny size) and writes its panel."""
import importlib.util
from pathlib import Path

import pytest
from PIL import Image


@pytest.mark.slow  # a whole script run (~10 s on 2 CPU cores)
def test_quickstart_runs(tmp_path, capsys):
    path = Path(__file__).resolve().parents[1] / "experiments" / "quickstart.py"
    spec = importlib.util.spec_from_file_location("quickstart", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    out = tmp_path / "panel.png"
    mod.main(["--size", "24", "32", "--duration-ms", "60", "--out", str(out)])
    text = capsys.readouterr().out
    assert "| LL-Severe | 4.78 EV / -14.4 dB | -11.9 dB | 3 px | 0.19 |" in text
    assert "DVS emulator:" in text and "0 dropped" in text
    img = Image.open(out)
    assert img.size == (7 * 32 * 2, 24 * 2 + 14)
