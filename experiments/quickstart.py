"""Quickstart: the event layer and LIBERO-Cross on a synthetic moving scene.

1. renders a moving textured disc and a sliding bar over a striped table at
   1 kHz (``eventvla_jax.synthetic``),
2. runs the v2e-style DVS emulator on those frames (``events.dvs``),
3. computes PREI, the time surface and per-polarity counts at the last frame,
4. degrades the last RGB frame with the three LIBERO-Cross levels,
5. prints the Table-5 summary of the levels and event statistics, and writes
   one PNG panel: RGB | LL-Mild | LL-Dark | LL-Severe | PREI ins | sal | per.

    python experiments/quickstart.py [--size 96 128] [--duration-ms 200] [--out out/quickstart.png]
    python experiments/quickstart.py --set threshold_on=0.3 --set noise=false   # another DVS emulator config

``--set FIELD=VALUE`` (repeatable, VALUE read as JSON or else a string) overrides a field of the DVS
emulator's config (``events.DVSConfig``, capacity 200,000 here).  Runs on a 2-core CPU in well under 2 minutes.
"""
from __future__ import annotations

import argparse
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from eventvla_jax import degrade
from eventvla_jax.events import DVSConfig, dvs, event_count, prei, time_surface
from eventvla_jax.pipeline.overrides import add_set_argument, apply_sets
from eventvla_jax.synthetic import render_video


def dvs_config(sets=()) -> DVSConfig:
    """The emulator's config: capacity 200,000, then the ``--set`` items ``sets`` (ValueError for a bad value or
    an unknown field, listing the valid ones)."""
    return apply_sets(DVSConfig(capacity=200_000), sets)


def panel(tiles, labels, scale=2):
    """Concatenate (H, W, 3) float tiles side by side with a label strip; uint8."""
    from PIL import Image, ImageDraw

    h, w = tiles[0].shape[:2]
    strip = 14
    canvas = Image.new("RGB", (len(tiles) * w * scale, h * scale + strip), (255, 255, 255))
    draw = ImageDraw.Draw(canvas)
    for i, (tile, label) in enumerate(zip(tiles, labels)):
        img = Image.fromarray((np.clip(np.asarray(tile), 0, 1) * 255).astype(np.uint8))
        canvas.paste(img.resize((w * scale, h * scale), Image.NEAREST), (i * w * scale, strip))
        draw.text((i * w * scale + 3, 1), label, fill=(0, 0, 0))
    return canvas


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--size", type=int, nargs=2, default=(96, 128), metavar=("H", "W"))
    ap.add_argument("--duration-ms", type=int, default=200)
    ap.add_argument("--rate-hz", type=int, default=1000, help="frame rate fed to the DVS emulator")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path, default=Path("out/quickstart.png"))
    add_set_argument(ap, help="override a field of the DVS emulator config (DVSConfig): FIELD=VALUE, VALUE read as "
                              "JSON or else a string; repeatable")
    a = ap.parse_args(argv)
    try:
        cfg = dvs_config(a.sets)
    except ValueError as e:
        ap.error(str(e))
    t_start = time.perf_counter()
    h, w = a.size
    n = a.duration_ms * a.rate_hz // 1000 + 1
    ts_us = (np.arange(n) * (1_000_000 // a.rate_hz)).astype(np.int32)
    frames = render_video(ts_us / 1e6, h, w)
    key_dvs, key_deg = jax.random.split(jax.random.PRNGKey(a.seed))

    stream, n_dropped, _ = dvs(frames, jnp.asarray(ts_us), cfg, key=key_dvs)
    t_end = int(ts_us[-1])
    e_prei = np.asarray(prei(stream, t_end))
    e_ts = np.asarray(time_surface(stream, t_end))
    e_cnt = np.asarray(event_count(stream, t_end))
    n_valid = int(stream.num_valid())
    n_on = int(jnp.sum(stream.valid & (stream.p > 0)))

    rgb = frames[-1]
    degraded = np.asarray(degrade.apply_levels(rgb, key_deg, ("ll_mild", "ll_dark", "ll_severe")))

    print("LIBERO-Cross low-light levels (App. B, Table 5), from eventvla_jax.degrade.summary:\n")
    print(degrade.summary_table())
    print(f"\nScene: {h}x{w}, {n} frames at {a.rate_hz} Hz ({a.duration_ms} ms)")
    print(f"DVS emulator: {n_valid} events ({n_on} ON / {n_valid - n_on} OFF), {int(n_dropped)} dropped for capacity")
    print(f"Event rate: {n_valid / (a.duration_ms / 1000) / 1e6:.2f} Mev/s; "
          f"window events (40 ms): {int(e_cnt.sum())}")
    print("PREI channel means  ins {:.4f}  sal {:.4f}  per {:.4f};  active pixels {:.1%}".format(
        *e_prei.reshape(-1, 3).mean(0), float((e_prei.sum(-1) > 0).mean())))
    print("Time surface mean  OFF {:.4f}  ON {:.4f}".format(*e_ts.reshape(-1, 2).mean(0)))
    for name, img in zip(("ll_mild", "ll_dark", "ll_severe"), degraded):
        print(f"  {name:9s} mean {img.mean():.3f}  (clean {float(rgb.mean()):.3f})  "
              f"PSNR vs clean {10 * np.log10(1 / np.mean((img - np.asarray(rgb)) ** 2)):.1f} dB")

    tiles = [np.asarray(rgb), *degraded] + [np.repeat(e_prei[..., c : c + 1], 3, -1) for c in range(3)]
    labels = ["RGB", "LL-Mild", "LL-Dark", "LL-Severe", "PREI ins", "PREI sal", "PREI per"]
    a.out.parent.mkdir(parents=True, exist_ok=True)
    panel(tiles, labels).save(a.out)
    print(f"\nwrote {a.out}  ({time.perf_counter() - t_start:.1f} s in all)")


if __name__ == "__main__":
    main()
