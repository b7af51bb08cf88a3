#!/usr/bin/env python
"""Does a multi-worker DataLoader over an RGBT dataset keep its memory flat?

Each worker reports its own resident set size (RSS, from ``/proc``) with every sample it makes; the
main process records its own per batch. After a warm-up (grids built, allocator pools filled) the RSS
should stop growing: a per-sample leak shows as a slope (KB per sample) and as growth between the
end of the warm-up and the end of the run.

Measured for 640x512 outputs (1200x900 JPEGs), fork, 2 workers, batch 8: each worker's RSS rises from
~300 to ~630 MB over its first ~260 samples and is then flat to the end. That rise is glibc's
dynamic mmap threshold (freed multi-MB buffers go back to the heap instead of the OS and the heap
settles at a high-water mark), not a leak: with ``MALLOC_MMAP_THRESHOLD_=131072`` in the
environment the workers stay at ~240 MB from the first sample. Hence the default warm-up of half the run.

    python scripts/memcheck.py --synthetic --samples 1000 --workers 2
    python scripts/memcheck.py --rgb DIR --thermal DIR --calibration FILE --distance-m 30 --samples 1000

Prints a JSON report; exit code 1 when any process grew by more than ``--max-growth-mb``.
``measure_loader_rss(dataset, ...)`` is the same measurement for other scripts (the benchmark).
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

import numpy as np
import torch

_PAGE = os.sysconf("SC_PAGE_SIZE") if hasattr(os, "sysconf") else 4096


def rss_bytes(pid: int | str = "self") -> int:
    """Resident set size of a process (Linux ``/proc/PID/statm``)."""
    with open(f"/proc/{pid}/statm") as f:
        return int(f.read().split()[1]) * _PAGE


class _RSSProbe(torch.utils.data.Dataset):
    """``dataset[i % len]`` plus the RSS of the process that made it."""

    def __init__(self, dataset: Any, n: int) -> None:
        self.dataset = dataset
        self.n = n

    def __len__(self) -> int:
        return self.n

    def __getitem__(self, i: int) -> dict[str, Any]:
        sample = self.dataset[i % len(self.dataset)]
        info = torch.utils.data.get_worker_info()
        return {"image": sample["image"], "valid": sample["valid"], "_worker": info.id if info else -1,
                "_rss": rss_bytes()}


def _trend(counts: list[int], rss: list[int], warmup: float) -> dict[str, Any]:
    c, r = np.asarray(counts, dtype=float), np.asarray(rss, dtype=float) / 2**20
    if c.size == 0:
        return {}
    keep = c >= c.max() * warmup
    cw, rw = (c[keep], r[keep]) if keep.sum() >= 2 else (c, r)
    slope = float(np.polyfit(cw, rw, 1)[0]) * 1024 if cw.size >= 2 and np.ptp(cw) > 0 else 0.0
    marks = np.linspace(0, c.size - 1, min(c.size, 11)).round().astype(int)
    return {"after_warmup_mb": round(float(rw[0]), 1), "end_mb": round(float(r[-1]), 1),
            "peak_mb": round(float(r.max()), 1), "growth_mb": round(float(rw[-1] - rw[0]), 2),
            "slope_kb_per_sample": round(slope, 3),
            "checkpoints_mb": [[int(c[i]), round(float(r[i]), 1)] for i in marks]}


def measure_loader_rss(dataset: Any, *, num_samples: int = 1000, num_workers: int = 2, batch_size: int = 8,
                       warmup: float = 0.5, multiprocessing_context: str | None = None) -> dict[str, Any]:
    """Run a DataLoader over ``num_samples`` samples (cycling through ``dataset``) and report RSS trends.

    Returns a dict with ``samples``, ``seconds``, ``samples_per_s``, and per process (``"main"`` and
    ``"worker0"``, ...) ``after_warmup_mb``, ``end_mb``, ``peak_mb``, ``growth_mb`` (end minus the first
    reading after the ``warmup`` fraction of the run), ``slope_kb_per_sample`` (least squares over the
    same part) and ``checkpoints_mb`` ([samples seen, RSS] at 11 points of the run).
    ``multiprocessing_context`` goes to the DataLoader (None: its default, fork on Linux).
    """
    loader = torch.utils.data.DataLoader(_RSSProbe(dataset, num_samples), batch_size=batch_size,
                                         num_workers=num_workers, shuffle=False,
                                         multiprocessing_context=multiprocessing_context if num_workers else None)
    per: dict[str, tuple[list[int], list[int]]] = {"main": ([], [])}
    seen = 0
    t0 = time.perf_counter()
    for batch in loader:
        for w, r in zip(batch["_worker"].tolist(), batch["_rss"].tolist(), strict=True):
            counts, values = per.setdefault(f"worker{w}" if w >= 0 else "main-loader", ([], []))
            counts.append(seen)
            values.append(r)
            seen += 1
        per["main"][0].append(seen)
        per["main"][1].append(rss_bytes())
        del batch
    seconds = time.perf_counter() - t0
    report: dict[str, Any] = {"samples": seen, "workers": num_workers, "batch_size": batch_size,
                              "seconds": round(seconds, 2), "samples_per_s": round(seen / seconds, 1)}
    for name, (counts, values) in sorted(per.items()):
        report[name] = _trend(counts, values, warmup)
    return report


def _render(folder: Path) -> None:
    from rgbt.calibration import save_calibration
    from rgbt.synthetic import generate_dataset, make_rig

    kw = {"rgb_size": (1200, 900), "thermal_size": (640, 512)}
    generate_dataset(folder, n_board=0, n_facade=4, seed=0, progress=False, **kw)
    save_calibration(make_rig(seed=0, **kw).calibration(distance_m=30.0), folder / "calibration.json")


def _synthetic(folder: Path) -> tuple[Path, Path, Path]:
    import multiprocessing

    # Render in a separate process: this one must not have run OpenCV's thread pool before the
    # DataLoader forks its workers (a forked worker can then hang in OpenCV; see rgbt.export).
    proc = multiprocessing.get_context("spawn").Process(target=_render, args=(folder,))
    proc.start()
    proc.join()
    if proc.exitcode != 0:
        raise RuntimeError(f"rendering the synthetic flight failed (exit code {proc.exitcode})")
    return folder / "facade/rgb", folder / "facade/thermal", folder / "calibration.json"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--rgb", type=Path)
    p.add_argument("--thermal", type=Path)
    p.add_argument("--calibration", type=Path)
    p.add_argument("--distance-m", type=float, default=None)
    p.add_argument("--synthetic", action="store_true", help="render a small synthetic flight (640x512 output)")
    p.add_argument("--samples", type=int, default=1000)
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--batch-size", type=int, default=8)
    p.add_argument("--max-growth-mb", type=float, default=50.0)
    p.add_argument("--warmup", type=float, default=0.5, help="fraction of the run before growth is measured")
    p.add_argument("--start-method", choices=("fork", "spawn", "forkserver"), default=None,
                   help="DataLoader worker start method (default: the platform's)")
    args = p.parse_args(argv)
    from rgbt.dataset import RGBTDataset

    with tempfile.TemporaryDirectory() as tmp:
        if args.synthetic:
            rgb, thermal, cal = _synthetic(Path(tmp))
            dist = args.distance_m if args.distance_m is not None else 30.0
        elif args.rgb and args.thermal and args.calibration:
            rgb, thermal, cal, dist = args.rgb, args.thermal, args.calibration, args.distance_m
        else:
            p.error("give --synthetic, or --rgb, --thermal and --calibration")
        ds = RGBTDataset.from_folders(rgb, thermal, calibration=cal, distance_m=dist)
        report = measure_loader_rss(ds, num_samples=args.samples, num_workers=args.workers,
                                    batch_size=args.batch_size, multiprocessing_context=args.start_method,
                                    warmup=args.warmup)
    print(json.dumps(report, indent=1))
    worst = max(v.get("growth_mb", 0.0) for v in report.values() if isinstance(v, dict))
    return 1 if worst > args.max_growth_mb else 0


if __name__ == "__main__":
    sys.exit(main())
