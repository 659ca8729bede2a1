"""A Tonic dataset sample through PREI.

Tonic datasets yield ``(events, target)`` with ``events`` a NumPy structured
array of ``x, y, t, p`` records and a ``sensor_size`` of ``(width, height,
polarities)``; ``EventStream.from_structured`` takes both as they are.  This
script

1. reads an N-MNIST sample the way ``tonic.datasets.NMNIST`` reads each item
   (``tonic.io.read_mnist_file`` with ``NMNIST.dtype``) when Tonic is
   installed (``pip install 'eventvla-jax[bench]'``), else with our reader
   (``load_events``, then ``to_structured``); by default the sample shipped
   with the tests (``tests/data/samples/nmnist.bin``), so nothing is
   downloaded;
2. builds an ``EventStream`` with ``from_structured`` and computes PREI every
   ``--every-ms`` over the sample, vmapped over the end times;
3. with Tonic, checks our per-polarity counts against ``ToFrame`` (frame i of
   Tonic's ``[a, a + W)`` windows is our window ending at ``a + W - 1`` µs);
4. prints a summary and, with ``--out``, writes the PREI maps as one PNG.

    python experiments/tonic_interop.py [--bin PATH] [--every-ms 50] [--out out/tonic_prei.png]
    python experiments/tonic_interop.py --dataset DIR [--index 0]   # a real NMNIST test item

``--dataset`` uses ``tonic.datasets.NMNIST(save_to=DIR, train=False)``, which
downloads the test split into DIR if it is not there yet.
"""
from __future__ import annotations

import argparse
import functools
from pathlib import Path

import jax
import numpy as np

from eventvla_jax.events import CountConfig, EventStream, PREIConfig, event_count, load_events, prei

ROOT = Path(__file__).resolve().parents[1]
SAMPLE = ROOT / "tests" / "data" / "samples" / "nmnist.bin"
NMNIST_SIZE = (34, 34, 2)  # Tonic's order: width, height, polarities


def _tonic():
    try:
        import tonic
        import tonic.io  # noqa: F401
    except ImportError:
        return None
    return tonic


def read_sample(args):
    """(events structured array, sensor_size, what read it)."""
    tonic = _tonic()
    if args.dataset is not None:
        if tonic is None:
            raise SystemExit("--dataset needs Tonic: pip install 'eventvla-jax[bench]'")
        ds = tonic.datasets.NMNIST(save_to=args.dataset, train=False)
        events, target = ds[args.index]
        return events, ds.sensor_size, f"tonic.datasets.NMNIST test item {args.index} (digit {target})"
    if tonic is not None:
        events = tonic.io.read_mnist_file(str(args.bin), dtype=tonic.datasets.NMNIST.dtype)
        return events, tonic.datasets.NMNIST.sensor_size, "tonic.io.read_mnist_file"
    stream = load_events(args.bin, height=NMNIST_SIZE[1], width=NMNIST_SIZE[0])
    return stream.to_structured(), NMNIST_SIZE, "eventvla_jax load_events (Tonic not installed)"


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--bin", type=Path, default=SAMPLE, help="an N-MNIST .bin sample")
    ap.add_argument("--dataset", type=Path, default=None, help="Tonic NMNIST folder (downloads if empty)")
    ap.add_argument("--index", type=int, default=0)
    ap.add_argument("--every-ms", type=float, default=50.0, help="PREI end-time step")
    ap.add_argument("--out", type=Path, default=None, help="PNG of the PREI maps")
    args = ap.parse_args(argv)

    events, sensor_size, source = read_sample(args)
    stream = EventStream.from_structured(events, sensor_size)
    t = np.asarray(events["t"], np.int64)
    span = int(t[-1] - t[0])
    print(f"{len(events)} events over {span / 1e3:.1f} ms on {sensor_size[0]} x {sensor_size[1]} px, read by {source}")

    step = int(args.every_ms * 1000)
    t_ends = np.arange(step, span + 1, step)  # local µs (since the first event), up to the last event
    if len(t_ends) == 0 or t_ends[-1] < span:
        t_ends = np.append(t_ends, span)
    cfg = PREIConfig()
    maps = jax.vmap(functools.partial(prei, cfg=cfg, local=True), in_axes=(None, 0))(stream, t_ends.astype(np.int32))
    maps = np.asarray(maps)  # (n, H, W, 3)
    for k, te in enumerate(t_ends):
        means = ", ".join(f"{name} {maps[k, ..., c].mean():.3f}" for c, name in enumerate(("ins", "sal", "per")))
        print(f"PREI at t = {te / 1e3:6.1f} ms: {means}")

    tonic = _tonic()
    if tonic is not None:
        window = step
        frames = tonic.transforms.ToFrame(sensor_size=sensor_size, time_window=window)(events.copy())
        worst = 0.0
        for i, frame in enumerate(frames):
            ours = np.asarray(event_count(stream, int(t[0]) + (i + 1) * window - 1, CountConfig(window_us=window)))
            worst = max(worst, float(np.abs(ours - frame.transpose(1, 2, 0)).max()))
        print(f"event_count vs tonic ToFrame over {len(frames)} frames of {window / 1e3:g} ms: max |diff| = {worst:g}")
    else:
        print("Tonic is not installed: the ToFrame check is skipped (pip install 'eventvla-jax[bench]')")

    if args.out is not None:
        from PIL import Image

        h, w = maps.shape[1:3]
        tile = np.concatenate([np.concatenate(list(m.transpose(2, 0, 1)), axis=1) for m in maps], axis=0)
        img = Image.fromarray((np.clip(tile, 0, 1) * 255).astype(np.uint8)).resize((3 * w * 4, len(maps) * h * 4),
                                                                                      Image.NEAREST)
        args.out.parent.mkdir(parents=True, exist_ok=True)
        img.save(args.out)
        print(f"wrote {args.out} (rows: end times; columns: ins, sal, per)")
    return maps


if __name__ == "__main__":
    main()
