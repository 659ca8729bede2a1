"""Evaluate the RGB-to-event simulator on held-out trajectories (Table 7 analogue, Fig. analogue).

    python experiments/eval_rgb2event.py --config tiny [--run-dir runs/tiny/rgb2event] [--png out.png] [--json out.json]

Prints MAE, RMSE, PSNR, MS-SSIM and Edge-L1 of the predicted PREI and time surface against
the DVS-emulator targets (mean over every held-out sample) of the video source the run was trained
on (its ``video_source.json``: the synthetic scenes or the env episodes of ``--source env``), and writes a PNG with one row
per example: input RGB | emulator PREI | predicted PREI | emulator TS | predicted TS (PREI
channels shown as RGB = instantaneous, salient, persistent; TS as red = ON, blue = OFF).
"""
from __future__ import annotations

import json
import os

import jax
import numpy as np

from eventvla_jax.rgb2event import (all_samples, build_dataset, evaluate_simulator, load_simulator, ms_ssim_scales,
                                    predict, split_ids)
from eventvla_jax.rgb2event.cli import default_dir, parser, simulator_config
from eventvla_jax.rgb2event.sources import trained_source

COLUMNS = ("input RGB", "emulator PREI", "predicted PREI", "emulator TS", "predicted TS")


def table(res: dict, prefix: str = "") -> str:
    """Markdown table of ``res[prefix + "ts"]`` and ``res[prefix + "prei"]``."""
    head = "| Representation | MAE ↓ | RMSE ↓ | PSNR ↑ | MS-SSIM ↑ | Edge-L1 ↓ |\n|---|---|---|---|---|---|"
    rows = []
    for name, key in (("Time surface", prefix + "ts"), ("PREI", prefix + "prei")):
        r = res[key]
        rows.append(f"| {name} | {r['MAE']:.3f} | {r['RMSE']:.3f} | {r['PSNR']:.3f} | {r['MS-SSIM']:.3f} | "
                    f"{r['Edge-L1']:.3f} |")
    return "\n".join([head] + rows)


def _ts_rgb(ts):
    return np.stack([ts[..., 1], np.zeros_like(ts[..., 0]), ts[..., 0]], -1)


def write_png(path: str, rgb, prei_t, prei_p, ts_t, ts_p, scale: int = 4) -> None:
    """One row per example, the five columns of :data:`COLUMNS`, with a text header."""
    from PIL import Image, ImageDraw

    n, h, w = rgb.shape[:3]
    cols = lambda i: [rgb[i], prei_t[i], prei_p[i], _ts_rgb(ts_t[i]), _ts_rgb(ts_p[i])]
    gap, head = 4, 14
    W = len(COLUMNS) * (w * scale + gap) + gap
    H = head + n * (h * scale + gap) + gap
    canvas = Image.new("RGB", (W, H), (255, 255, 255))
    draw = ImageDraw.Draw(canvas)
    for j, name in enumerate(COLUMNS):
        draw.text((gap + j * (w * scale + gap), 1), name, fill=(0, 0, 0))
    for i in range(n):
        for j, img in enumerate(cols(i)):
            a = (np.clip(np.asarray(img, np.float64), 0, 1) * 255 + 0.5).astype(np.uint8)
            tile = Image.fromarray(a).resize((w * scale, h * scale), Image.NEAREST)
            canvas.paste(tile, (gap + j * (w * scale + gap), head + gap + i * (h * scale + gap)))
    canvas.save(path)


def main(argv=None, source=None, env_factory=None):
    """CLI entry; ``source`` is an optional video source (default: the one the simulator was trained on,
    from the run's ``video_source.json``); ``env_factory`` as in ``train_rgb2event.main``."""
    ap = parser(__doc__.splitlines()[0])
    ap.add_argument("--png", default=None, help="qualitative figure (default: <run-dir>/simulator_viz.png)")
    ap.add_argument("--json", default=None, help="also write the metrics as JSON here")
    ap.add_argument("--examples", type=int, default=4, help="rows of the figure")
    ap.add_argument("--batch", type=int, default=64, help="evaluation batch size")
    a = ap.parse_args(argv)
    run_dir = a.run_dir or default_dir(a.config)
    model, cfg, side = load_simulator(run_dir, simulator_config(a))
    _, held = split_ids(cfg.data)
    if source is None:
        source = trained_source(run_dir, cfg, env_factory)
    data = build_dataset(cfg.data, held, source)
    res = evaluate_simulator(model, data, cfg.data.history, cfg.data.t_min, a.batch)
    m = ms_ssim_scales(cfg.data.height, cfg.data.width)
    print(f"RGB-to-event simulator '{cfg.name}' (checkpoint step {side['step']}), held-out trajectories "
          f"{list(held)}, {int(res['n']['samples'])} samples, {cfg.data.height}x{cfg.data.width}")
    print(table(res))
    print("reference, all-zero prediction (event maps are mostly empty):")
    print(table(res, "zero_"))
    if m < 5:
        print(f"note: MS-SSIM uses {m} of 5 scales at {cfg.data.height}x{cfg.data.width} (the coarsest scale must "
              f"hold the 11x11 window); weights renormalised")
    nd = int(np.sum(np.asarray(data.n_dropped)))
    if nd:
        print(f"warning: the emulator dropped {nd} events (raise DataConfig.dvs.capacity)")
    # qualitative figure: examples spread over the held-out samples
    s = all_samples(data, cfg.data.history, cfg.data.t_min)
    total = int(s["t"].shape[0])
    idx = np.linspace(0, total - 1, max(1, min(a.examples, total))).round().astype(int)
    frames = s["frames"][idx]
    out = jax.device_get(predict(model, frames))
    png = a.png or os.path.join(run_dir, "simulator_viz.png")
    write_png(png, np.asarray(frames[:, -1]), np.asarray(s["prei"][idx]), out["prei"], np.asarray(s["ts"][idx]),
              out["ts"])
    print(f"figure: {png}")
    if a.json:
        with open(a.json, "w") as f:
            json.dump({"config": cfg.name, "step": side["step"], "heldout": list(held), **res}, f, indent=1)
    return res


if __name__ == "__main__":
    main()
