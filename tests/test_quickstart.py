"""The README's main job runs end to end (tiny size) and writes its panel; its ``--set`` reaches the DVS config."""
import dataclasses
import re

import numpy as np
import pytest
from PIL import Image

from eventvla_jax.events import DVSConfig
from tests._scripts import load_script


@pytest.mark.slow  # a whole script run (~10 s on 2 CPU cores)
def test_quickstart_runs(tmp_path, capsys):
    mod = load_script("quickstart")
    out = tmp_path / "panel.png"
    mod.main(["--size", "24", "32", "--duration-ms", "60", "--out", str(out)])
    text = capsys.readouterr().out
    assert "| LL-Severe | 4.78 EV / -14.4 dB | -11.9 dB | 3 px | 0.19 |" in text
    assert "DVS emulator:" in text and "0 dropped" in text
    img = Image.open(out)
    assert img.size == (7 * 32 * 2, 24 * 2 + 14)


def test_quickstart_set_reaches_the_dvs_config(monkeypatch, capsys):
    mod = load_script("quickstart")
    assert mod.dvs_config() == DVSConfig(capacity=200_000)
    assert mod.dvs_config(["threshold_on=0.3", "noise=false", "luma_weights=[0.2, 0.7, 0.1]"]) == DVSConfig(
        capacity=200_000, threshold_on=0.3, noise=False, luma_weights=(0.2, 0.7, 0.1))
    used = []

    class Stop(Exception):
        pass

    def fake_dvs(frames, ts, cfg, key):
        used.append(cfg)
        raise Stop

    monkeypatch.setattr(mod, "dvs", fake_dvs)
    monkeypatch.setattr(mod, "render_video", lambda t, h, w: np.zeros((len(t), h, w, 3), np.float32))  # no compile
    with pytest.raises(Stop):
        mod.main(["--size", "16", "16", "--duration-ms", "4", "--set", "capacity=4096"])
    assert used == [DVSConfig(capacity=4096)]
    monkeypatch.setattr(mod, "render_video", lambda *a, **k: pytest.fail("rendered despite a bad --set"))
    valid = re.escape(str(sorted(f.name for f in dataclasses.fields(DVSConfig))))
    for item, match in [("threshold=0.3", f"unknown field 'threshold'; valid DVSConfig fields are {valid}"),
                        ("capacity.x=1", "capacity is not a config section"), ("noise", "expected FIELD=VALUE")]:
        with pytest.raises(SystemExit):
            mod.main(["--set", item])
        assert re.search(match, capsys.readouterr().err), item
