"""experiments/tonic_interop.py: a Tonic-style sample through PREI, with and without Tonic installed."""
from pathlib import Path

import numpy as np
import pytest

from eventvla_jax.events import PREIConfig, load_events, prei
from tests._scripts import load_script

ROOT = Path(__file__).resolve().parents[1]


def _module():
    return load_script("tonic_interop")


def _expected(every_ms):
    s = load_events(ROOT / "tests" / "data" / "samples" / "nmnist.bin", height=34, width=34)
    ends = list(range(s.t0_us + every_ms * 1000, s.t0_us + 310_521 + 1, every_ms * 1000)) + [s.t0_us + 310_521]
    return np.stack([np.asarray(prei(s, te, PREIConfig())) for te in ends])


def test_without_tonic_reads_with_our_loader(monkeypatch, capsys, tmp_path):
    mod = _module()
    monkeypatch.setattr(mod, "_tonic", lambda: None)
    maps = mod.main(["--every-ms", "100", "--out", str(tmp_path / "p.png")])
    out = capsys.readouterr().out
    assert "4325 events over 310.5 ms on 34 x 34 px, read by eventvla_jax load_events" in out
    assert "ToFrame check is skipped" in out
    np.testing.assert_allclose(maps, _expected(100), atol=1e-6)
    assert (tmp_path / "p.png").stat().st_size > 0


def test_with_tonic_reads_with_tonic_and_agrees_with_to_frame(capsys):
    pytest.importorskip("tonic")
    maps = _module().main(["--every-ms", "100"])
    out = capsys.readouterr().out
    assert "read by tonic.io.read_mnist_file" in out
    assert "event_count vs tonic ToFrame over 3 frames of 100 ms: max |diff| = 0" in out
    np.testing.assert_allclose(maps, _expected(100), atol=1e-6)
