"""Per-sample cost of per-sample geometry (issue 12) over the fixed-geometry path, on one thread.

Inputs as in ``scripts/benchmark.py``: a synthetic photo-like 8000x6000 JPEG and a 640x512 thermal PNG with the
synthetic rig's cameras at those sizes. The metadata case uses copies of the JPEG that differ only in their DJI
XMP (altitude and gimbal pitch), cycled so that no sample finds its plane's grid in the warp's cache: every
sample pays for its own H(n, d) grid. Timings are interleaved round-robin (median of ``--repeats``).

Cases:

- ``fixed``: ``RGBTDataset(..., distance_m=30)`` (as before).
- ``metadata``: ``geometry="metadata"``: XMP read, plane, the RGB grid of ``H(n, d)`` built per sample.
- ``fixed + score``: ``score=True`` (the registration score and the shift search), for reference.
- ``depth``: ``depth_dir`` with a 1280x960 uint16 depth image per sample (RealSense-like), for reference.

Usage::

    python scripts/benchmark_geometry.py [--repeats 7] [--json out.json] [--rgb-size 800x600 --thermal-size 160x128]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
try:
    import rgbt  # noqa: F401
except ImportError:  # run from a checkout without installing the package
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmark import _size, make_inputs, time_interleaved  # noqa: E402

from rgbt.dataset import RGBTDataset, RGBTPair  # noqa: E402
from rgbt.io.xmp import dji_xmp_packet, jpeg_with_xmp  # noqa: E402


def _xmp_copies(rgb: Path, n: int) -> list[Path]:
    data = rgb.read_bytes()
    out = []
    for i in range(n):
        p = rgb.with_name(f"DJI_{i:04d}_W.JPG")
        packet = dji_xmp_packet({"RelativeAltitude": 8.0 + 1.5 * i, "GimbalPitchDegree": -35.0 - 5.0 * i,
                                 "GimbalRollDegree": 0.5 * i, "GimbalYawDegree": 10.0 * i})
        p.write_bytes(jpeg_with_xmp(data, packet))
        out.append(p)
    return out


class _Cycle:
    """Call ``ds[i]`` for i = 0, 1, 2, ... cyclically."""

    def __init__(self, ds: RGBTDataset) -> None:
        self.ds, self.i = ds, 0

    def __call__(self) -> Any:
        s = self.ds[self.i % len(self.ds)]
        self.i += 1
        return s


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--copies", type=int, default=6, help="XMP variants cycled (more than the warp's 4 cached planes)")
    ap.add_argument("--rgb-size", type=_size, default=(8000, 6000), metavar="WxH", help="RGB JPEG size (default "
                    "8000x6000; smaller for a quick check)")
    ap.add_argument("--thermal-size", type=_size, default=(640, 512), metavar="WxH", help="thermal PNG size")
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    cv2.setNumThreads(1)
    results: dict[str, Any] = {"threads": 1, "cpu_count": os.cpu_count(), "loadavg_start": os.getloadavg()[0]}
    with tempfile.TemporaryDirectory(prefix="rgbt-bench-geom-") as tmp:
        root = Path(tmp)
        t0 = time.perf_counter()
        rgb, th, cal, _ = make_inputs(root, args.rgb_size, args.thermal_size)
        copies = _xmp_copies(rgb, args.copies)
        depth_dir = root / "depth"
        depth_dir.mkdir()
        rng = np.random.default_rng(0)
        for p in copies:
            d = (5000 + 3000 * rng.uniform(0, 1, (960 // 8, 1280 // 8))).astype(np.float32)
            cv2.imwrite(str(depth_dir / f"{p.stem}.png"), cv2.resize(d, (1280, 960)).astype(np.uint16))
        print(f"inputs generated in {time.perf_counter() - t0:.1f} s")
        pairs = [RGBTPair(p, th) for p in copies]
        cases = {
            "fixed": RGBTDataset(pairs, cal, distance_m=30.0),
            "metadata": RGBTDataset(pairs, cal, distance_m=30.0, geometry="metadata"),
            "fixed + score": RGBTDataset(pairs, cal, distance_m=30.0, score=True),
            "depth": RGBTDataset(pairs, cal, distance_m=30.0, depth_dir=depth_dir),
        }
        for ds in cases.values():  # grids, rays and caches built once, as in a worker after its first sample
            for i in range(len(ds)):
                ds[i]
        timing, last = time_interleaved({k: _Cycle(ds) for k, ds in cases.items()}, args.repeats * len(copies))
        assert last["metadata"]["meta"]["plane"]["source"] == "metadata:ground"
    results["timing"] = timing
    base = timing["fixed"]
    (rw, rh), (tw, th_) = args.rgb_size, args.thermal_size
    print(f"per sample, one thread, median of {args.repeats * len(copies)} ({rw}x{rh} JPEG + {tw}x{th_} PNG):")
    for k, t in timing.items():
        extra = (f"  {100 * (t['wall_s'] / base['wall_s'] - 1):+.1f}% wall, "
                 f"{100 * (t['cpu_s'] / base['cpu_s'] - 1):+.1f}% CPU over fixed") if k != "fixed" else ""
        print(f"  {k:<15}{t['wall_s'] * 1e3:8.1f} ms wall {t['cpu_s'] * 1e3:8.1f} ms CPU{extra}")
        results[f"overhead_{k}"] = {"wall": t["wall_s"] / base["wall_s"] - 1, "cpu": t["cpu_s"] / base["cpu_s"] - 1}
    results["loadavg_end"] = os.getloadavg()[0]
    print(f"(load average {results['loadavg_start']:.2f} -> {results['loadavg_end']:.2f} on {os.cpu_count()} cores)")
    if args.json:
        args.json.write_text(json.dumps(results, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
