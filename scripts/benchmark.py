"""Per-sample cost of a registered RGBT sample, on one thread, as a DataLoader worker runs it.

Three ways to turn an 8000x6000 RGB JPEG + a 640x512 thermal PNG into a (4, 512, 640) tensor in the
thermal camera's undistorted frame, timed in one run and printed as ratios:

- ``RGBTDataset``: reduced DCT decode + one fused ``grid_sample`` per camera (rgbt).
- OpenCV, hand-written: full decode, ``cv2.undistort`` on both images, ``cv2.warpPerspective``.
- kornia, two-step: full decode, ``undistort_image`` on both, ``warp_perspective``.

Then DataLoader throughput with ``--workers`` workers over ``--samples`` samples, with the workers'
resident memory after warm-up and at the end (it must stay flat). The inputs are synthetic and
generated into a temporary folder (nothing is downloaded): a textured 48 MP JPEG and the synthetic
rig's cameras (``rgbt.synthetic.make_rig``) at those sizes.

With ``--export``: the export and read side instead (``export_benchmark``): export throughput of the
local engine with 1 and 2 workers and of the Ray engine with 2 CPUs over the same shard plan (Ray's
overhead per sample), the shard read rate per core from the page cache (``iter_shards`` and
``shard_pipeline``, one thread), and bytes per sample of every format and dtype.

Usage::

    python scripts/benchmark.py            # full run (about 3-5 minutes on one core)
    python scripts/benchmark.py --quick    # one repeat each, 40 DataLoader samples
    python scripts/benchmark.py --json results.json
    python scripts/benchmark.py --export --samples 96 --rgb-size 4000x3000   # the export/read side
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import shutil
import statistics
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import torch
from kornia.geometry.calibration import undistort_image
from kornia.geometry.transform import warp_perspective
from torch.utils.data import DataLoader

try:
    import rgbt  # noqa: F401
except ImportError:  # run from a checkout without installing the package
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from rgbt.calibration import RigCalibration, save_calibration  # noqa: E402
from rgbt.dataset import RGBTDataset, RGBTPair, read_rgb  # noqa: E402
from rgbt.export import export_dataset, export_layout, iter_shards, shard_pipeline  # noqa: E402
from rgbt.synthetic import make_rig  # noqa: E402


# ---------------------------------------------------------------------------------------------- inputs
def synthetic_jpeg(path: Path, size: tuple[int, int], seed: int = 0, quality: int = 92, noise: float = 6.0) -> Path:
    """A photo-like JPEG: smooth colour variation, block structure, sharp edges and sensor noise.

    Entropy-coded size (and so decode time) is in the range of a real 48 MP photo (~14 MB at q92 with
    ``noise=6``); less noise gives a smaller file, whose reduced decode saves more over a full one.
    """
    w, h = size
    rng = np.random.default_rng(seed)
    coarse = rng.uniform(0, 255, (h // 64 + 2, w // 64 + 2, 3)).astype(np.float32)
    img = cv2.resize(coarse, (w, h), interpolation=cv2.INTER_CUBIC)
    for _ in range(400):
        x, y = int(rng.integers(0, w)), int(rng.integers(0, h))
        s = int(rng.integers(w // 200, w // 20))
        cv2.rectangle(img, (x, y), (x + s, y + s // 2), tuple(float(v) for v in rng.uniform(0, 255, 3)), -1)
    img += rng.normal(0, noise, img.shape).astype(np.float32)
    img = np.clip(img, 0, 255).astype(np.uint8)
    if not cv2.imwrite(str(path), img, [cv2.IMWRITE_JPEG_QUALITY, quality]):
        raise OSError(f"{path}: cannot write the synthetic JPEG")
    return path


def make_inputs(root: Path, rgb_size: tuple[int, int], thermal_size: tuple[int, int],
                seed: int = 0, noise: float = 6.0) -> tuple[Path, Path, Path, RigCalibration]:
    rig = make_rig(seed=seed, rgb_size=rgb_size, thermal_size=thermal_size)
    calib = rig.calibration(distance_m=30.0)
    cal_path = save_calibration(calib, root / "calibration.json")
    rgb_path = synthetic_jpeg(root / "rgb.jpg", rgb_size, seed, noise=noise)
    w, h = thermal_size
    rng = np.random.default_rng(seed + 1)
    th = cv2.resize(rng.uniform(0, 255, (h // 16 + 2, w // 16 + 2)).astype(np.float32), (w, h),
                    interpolation=cv2.INTER_CUBIC)
    th_path = root / "thermal.png"
    cv2.imwrite(str(th_path), np.clip(th + rng.normal(0, 3, th.shape), 0, 255).astype(np.uint8))
    return rgb_path, th_path, cal_path, calib


# ---------------------------------------------------------------------------------------------- the baselines
def opencv_pipeline(rgb_path: Path, th_path: Path, calib: RigCalibration, H: np.ndarray) -> torch.Tensor:
    """Full decode, cv2.undistort on both images, cv2.warpPerspective: the usual hand-written pipeline."""
    w, h = calib.thermal.image_size
    rgb = cv2.imread(str(rgb_path), cv2.IMREAD_COLOR | cv2.IMREAD_IGNORE_ORIENTATION)
    th = cv2.imread(str(th_path), cv2.IMREAD_UNCHANGED)
    rgb_u = cv2.undistort(rgb, calib.rgb.K, calib.rgb.dist_coeffs)
    th_u = cv2.undistort(th, calib.thermal.K, calib.thermal.dist_coeffs)
    rgb_t = cv2.warpPerspective(rgb_u, H, (w, h), flags=cv2.INTER_LINEAR)
    rgb_t = cv2.cvtColor(rgb_t, cv2.COLOR_BGR2RGB)
    out = np.concatenate([rgb_t, th_u[..., None]], axis=2).astype(np.float32) / 255.0
    return torch.from_numpy(out).permute(2, 0, 1)


def kornia_two_step(rgb_path: Path, th_path: Path, calib: RigCalibration, H: np.ndarray) -> torch.Tensor:
    """Full decode, kornia's undistort_image on both, warp_perspective (OpenCV pixel convention)."""
    w, h = calib.thermal.image_size
    rgb = cv2.cvtColor(cv2.imread(str(rgb_path), cv2.IMREAD_COLOR | cv2.IMREAD_IGNORE_ORIENTATION), cv2.COLOR_BGR2RGB)
    th = cv2.imread(str(th_path), cv2.IMREAD_UNCHANGED)
    rgb_t = torch.from_numpy(rgb).permute(2, 0, 1)[None].float() / 255.0
    th_t = torch.from_numpy(th)[None, None].float() / 255.0
    K_rgb = torch.as_tensor(calib.rgb.K, dtype=torch.float32)[None]
    K_t = torch.as_tensor(calib.thermal.K, dtype=torch.float32)[None]
    rgb_u = undistort_image(rgb_t, K_rgb, torch.as_tensor(calib.rgb.dist_coeffs, dtype=torch.float32)[None])
    del rgb_t
    th_u = undistort_image(th_t, K_t, torch.as_tensor(calib.thermal.dist_coeffs, dtype=torch.float32)[None])
    out = warp_perspective(rgb_u, torch.as_tensor(H, dtype=torch.float32)[None], (h, w), align_corners=True)
    return torch.cat([out, th_u], dim=1)[0]


# ---------------------------------------------------------------------------------------------- measuring
def time_interleaved(fns: dict[str, Callable[[], Any]], repeats: int) -> tuple[dict[str, dict[str, float]], dict]:
    """Median wall and CPU time per call of each function, calls interleaved round-robin.

    Interleaving spreads load from other processes over all methods alike; CPU time (this process,
    one thread) is the less load-sensitive of the two. One untimed warm-up call each; returns the
    timings and each function's last result.
    """
    last = {k: f() for k, f in fns.items()}
    wall: dict[str, list[float]] = {k: [] for k in fns}
    cpu: dict[str, list[float]] = {k: [] for k in fns}
    for _ in range(repeats):
        for k, f in fns.items():
            c0, t0 = time.process_time(), time.perf_counter()
            last[k] = f()
            wall[k].append(time.perf_counter() - t0)
            cpu[k].append(time.process_time() - c0)
    return {k: {"wall_s": statistics.median(wall[k]), "cpu_s": statistics.median(cpu[k])} for k in fns}, last


def opencv_stages(rgb_path: Path, th_path: Path, calib: RigCalibration, H: np.ndarray) -> dict[str, float]:
    """Wall time of each stage of the OpenCV pipeline, once."""
    w, h = calib.thermal.image_size
    out: dict[str, float] = {}
    t0 = time.perf_counter()
    rgb = cv2.imread(str(rgb_path), cv2.IMREAD_COLOR | cv2.IMREAD_IGNORE_ORIENTATION)
    out["full_decode_s"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    rgb_u = cv2.undistort(rgb, calib.rgb.K, calib.rgb.dist_coeffs)
    out["undistort_rgb_s"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    cv2.undistort(cv2.imread(str(th_path), cv2.IMREAD_UNCHANGED), calib.thermal.K, calib.thermal.dist_coeffs)
    out["thermal_read_undistort_s"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    cv2.warpPerspective(rgb_u, H, (w, h), flags=cv2.INTER_LINEAR)
    out["warp_perspective_s"] = time.perf_counter() - t0
    return out


def _children_rss_mb() -> float:
    total = 0.0
    for task in Path(f"/proc/{os.getpid()}/task").iterdir():
        for pid in (task / "children").read_text().split():
            try:
                total += int(Path(f"/proc/{pid}/statm").read_text().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20
            except (FileNotFoundError, ProcessLookupError):
                pass
    return total


def loader_throughput(ds: RGBTDataset, workers: int, warmup: int, start_method: str | None = None) -> dict[str, float]:
    """Samples/s of a DataLoader after ``warmup`` samples, and the workers' RSS along the run.

    glibc keeps freed multi-MB buffers on the heap for a while (its mmap threshold adapts), so RSS
    first climbs to a plateau; flat means no growth over the second half of the run. ``start_method``: how the
    workers start (None: the platform's default, fork on Linux).
    """
    loader = DataLoader(ds, batch_size=1, num_workers=workers, persistent_workers=workers > 0, timeout=600,
                        multiprocessing_context=start_method if workers > 0 else None)
    it = iter(loader)
    for _ in range(warmup):
        next(it)
    total = len(ds) - warmup
    rss_warm = _children_rss_mb()
    rss_half = rss_warm
    peak = rss_warm
    t0 = time.perf_counter()
    n = 0
    for _ in it:
        n += 1
        if n % 20 == 0 or n == total // 2:
            r = _children_rss_mb()
            peak = max(peak, r)
            if n == total // 2:
                rss_half = r
    dt = time.perf_counter() - t0
    rss_end = _children_rss_mb()
    del it, loader
    return {"samples": n, "seconds": dt, "samples_per_s": n / dt, "rss_warm_mb": rss_warm,
            "rss_half_mb": rss_half, "rss_end_mb": rss_end, "rss_peak_mb": max(peak, rss_end),
            "growth_second_half_mb": rss_end - rss_half}


def _size(text: str) -> tuple[int, int]:
    w, h = text.lower().split("x")
    return int(w), int(h)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="one timed repeat each and a short DataLoader run")
    ap.add_argument("--repeats", type=int, default=None, help="timed calls per method (default 5; quick 1)")
    ap.add_argument("--kornia-repeats", type=int, default=None,
                    help="timed calls for kornia's two-step, which is slow at 48 MP (default 2; quick 1)")
    ap.add_argument("--samples", type=int, default=None, help="DataLoader samples (default 1000; quick 40)")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--start-method", choices=("fork", "spawn", "forkserver"), default=None,
                    help="DataLoader worker start method (default: the platform's; spawn where OpenCV already ran "
                         "in this process, as in a test)")
    ap.add_argument("--rgb-size", type=_size, default=(8000, 6000), help="WxH of the RGB JPEG")
    ap.add_argument("--thermal-size", type=_size, default=(640, 512), help="WxH of the thermal image")
    ap.add_argument("--noise", type=float, default=6.0, help="sensor noise of the synthetic JPEG (grey levels)")
    ap.add_argument("--no-kornia", action="store_true", help="skip kornia's two-step (needs ~3.5 GB at 48 MP)")
    ap.add_argument("--json", type=Path, default=None, help="also write the numbers to this JSON file")
    ap.add_argument("--export", action="store_true", help="benchmark the export and shard reading instead")
    ap.add_argument("--no-ray", action="store_true", help="with --export: skip the Ray engine")
    ap.add_argument("--rounds", type=int, default=3, help="with --export: runs of each engine, the best kept")
    args = ap.parse_args(argv)
    if args.export:
        return export_benchmark(args)
    repeats = args.repeats or (1 if args.quick else 5)
    k_repeats = args.kornia_repeats or (1 if args.quick else 2)
    samples = args.samples or (40 if args.quick else 1000)

    torch.set_num_threads(1)
    cv2.setNumThreads(1)
    results: dict[str, Any] = {"rgb_size": list(args.rgb_size), "thermal_size": list(args.thermal_size),
                               "jpeg_noise": args.noise,
                               "threads": 1, "torch": torch.__version__, "opencv": cv2.__version__,
                               "cpu_count": os.cpu_count(), "loadavg_start": os.getloadavg()[0]}
    with tempfile.TemporaryDirectory(prefix="rgbt-bench-") as tmp:
        root = Path(tmp)
        t0 = time.perf_counter()
        rgb_path, th_path, cal_path, calib = make_inputs(root, args.rgb_size, args.thermal_size, noise=args.noise)
        results["jpeg_mb"] = rgb_path.stat().st_size / 1e6
        print(f"inputs: {args.rgb_size[0]}x{args.rgb_size[1]} JPEG ({results['jpeg_mb']:.1f} MB) + "
              f"{args.thermal_size[0]}x{args.thermal_size[1]} PNG, generated in {time.perf_counter() - t0:.1f} s")
        H = calib.homography_for(30.0)

        ds = RGBTDataset([RGBTPair(rgb_path, th_path)], cal_path, distance_m=30.0)
        t0 = time.perf_counter()
        red = ds[0]["meta"]["rgb_reduction"]
        results["rgbt_first_sample_s"] = time.perf_counter() - t0  # includes building the grids
        results["rgbt_rgb_reduction"] = red
        fns: dict[str, Callable[[], Any]] = {
            "rgbt": lambda: ds[0],
            "opencv": lambda: opencv_pipeline(rgb_path, th_path, calib, H),
            "reduced_decode_only": lambda: read_rgb(rgb_path, red),
        }
        timing, last = time_interleaved(fns, repeats)
        if not args.no_kornia:
            k_timing, k_last = time_interleaved(
                {"kornia": lambda: kornia_two_step(rgb_path, th_path, calib, H)}, k_repeats)
            timing.update(k_timing)
            last.update(k_last)
        results["timing"] = timing
        results["opencv_stages"] = opencv_stages(rgb_path, th_path, calib, H)
        sample = last["rgbt"]
        valid = sample["valid"][0]
        for name in ("opencv", "kornia"):
            if name in last:
                results[f"mad_vs_{name}"] = float((sample["image"] - last[name])[:, valid].abs().mean())
        del last

        def line(label: str, key: str, note: str = "") -> None:
            t = timing[key]
            print(f"{label:<22}{t['wall_s'] * 1e3:9.1f} ms wall {t['cpu_s'] * 1e3:9.1f} ms CPU  {note}")

        print(f"\nper sample, one thread, median of {repeats} (kornia {k_repeats}), methods interleaved:")
        line("RGBTDataset", "rgbt", f"(JPEG decoded at 1/{red}; first sample with grid build "
                                    f"{results['rgbt_first_sample_s'] * 1e3:.0f} ms)")
        line("  reduced decode alone", "reduced_decode_only")
        st = results["opencv_stages"]
        line("OpenCV pipeline", "opencv", f"(|diff| to RGBTDataset {results['mad_vs_opencv'] * 255:.2f}/255; stages: "
             f"decode {st['full_decode_s'] * 1e3:.0f}, undistort RGB {st['undistort_rgb_s'] * 1e3:.0f}, thermal "
             f"{st['thermal_read_undistort_s'] * 1e3:.0f}, warp {st['warp_perspective_s'] * 1e3:.0f} ms)")
        if "kornia" in timing:
            line("kornia two-step", "kornia", f"(|diff| to RGBTDataset {results['mad_vs_kornia'] * 255:.2f}/255)")
        print()
        for base in ("opencv", "kornia"):
            if base not in timing:
                continue
            rw = timing["rgbt"]["wall_s"] / timing[base]["wall_s"]
            rc = timing["rgbt"]["cpu_s"] / timing[base]["cpu_s"]
            results[f"ratio_vs_{base}"] = {"wall": rw, "cpu": rc}
            goal = "  (target <= 0.25x, aim 0.1x)" if base == "opencv" else ""
            print(f"RGBTDataset / {base + (' pipeline' if base == 'opencv' else ' two-step'):<18} = {rw:.3f}x wall, "
                  f"{rc:.3f}x CPU{goal}")

        pairs = [RGBTPair(rgb_path, th_path)] * samples
        warmup = min(10, max(1, samples // 10))
        big = RGBTDataset(pairs + [RGBTPair(rgb_path, th_path)] * warmup, cal_path, distance_m=30.0)
        lt = loader_throughput(big, args.workers, warmup, args.start_method)
        results["dataloader"] = {"workers": args.workers, **lt}
        print(f"\nDataLoader, {args.workers} workers: {lt['samples_per_s']:.2f} samples/s over {lt['samples']} "
              f"samples ({lt['seconds']:.1f} s)\n  workers' RSS (all together): {lt['rss_warm_mb']:.0f} MB after "
              f"warm-up, {lt['rss_half_mb']:.0f} MB half-way, {lt['rss_end_mb']:.0f} MB at the end "
              f"(second half {lt['growth_second_half_mb']:+.1f} MB; peak {lt['rss_peak_mb']:.0f} MB)")
    results["loadavg_end"] = os.getloadavg()[0]
    print(f"(load average {results['loadavg_start']:.2f} -> {results['loadavg_end']:.2f} on "
          f"{os.cpu_count()} cores: other processes on the machine slow every method alike)")
    if args.json:
        args.json.write_text(json.dumps(results, indent=2) + "\n")
    return 0


# ---------------------------------------------------------------------------------------------- export and reading
def _tree_cpu_s() -> float:
    """CPU seconds of this process, its finished children and every live descendant (DataLoader workers, a local
    Ray's raylet and workers): what an export costs, whichever processes do the work."""
    import resource

    ticks = os.sysconf("SC_CLK_TCK")
    parent: dict[int, int] = {}
    cpu: dict[int, float] = {}
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                stat = (d / "stat").read_text()
            except OSError:
                continue
            fields = stat[stat.rfind(")") + 2:].split()
            parent[int(d.name)] = int(fields[1])
            cpu[int(d.name)] = (int(fields[11]) + int(fields[12])) / ticks
    me, total = os.getpid(), 0.0
    for pid in cpu:
        p = pid
        while p > 1 and p != me:
            p = parent.get(p, 0)
        if p == me and pid != me:
            total += cpu[pid]
    own = resource.getrusage(resource.RUSAGE_SELF)
    done = resource.getrusage(resource.RUSAGE_CHILDREN)
    return total + own.ru_utime + own.ru_stime + done.ru_utime + done.ru_stime


def _timed_export(ds: RGBTDataset, out: Path, **kw: Any) -> tuple[float, float]:
    """(wall seconds, CPU seconds of every process involved) of one export."""
    t0, c0 = time.perf_counter(), _tree_cpu_s()
    res = export_dataset(ds, out, progress=False, **kw)
    assert res.samples_written == len(ds), res.skipped
    return time.perf_counter() - t0, _tree_cpu_s() - c0


def _read_rate(out: Path, reader: str, repeats: int = 3) -> dict[str, float]:
    """Samples/s of one process on one thread reading every shard of ``out`` (a warm-up pass first: page cache).

    ``samples_per_cpu_s`` (samples per second of this process's CPU time) is the rate per core, which other
    processes on a shared machine do not change; ``samples_per_s`` is the best wall-clock pass.
    """
    def run() -> tuple[int, float, float]:
        t0, c0 = time.perf_counter(), time.process_time()
        if reader == "iter_shards":
            n = sum(1 for _ in iter_shards(out))
        else:
            n = sum(1 for _ in shard_pipeline(out, shuffle=0))
        return n, time.perf_counter() - t0, time.process_time() - c0

    run()
    passes = [run() for _ in range(repeats)]
    n = passes[0][0]
    wall, cpu = min(p[1] for p in passes), min(p[2] for p in passes)
    return {"samples": n, "seconds": wall, "samples_per_s": n / wall, "samples_per_cpu_s": n / cpu}


def _folder_bytes(out: Path) -> int:
    return sum(f.stat().st_size for f in out.rglob("*") if f.is_file())


def _export_inputs(root: Path, args: argparse.Namespace) -> tuple[RGBTDataset, RGBTDataset]:
    """640x512 16-bit and 8-bit thermal with the RGB JPEG, ``--samples`` pairs each (the same files repeated)."""
    rgb_path, th_path, cal_path, _ = make_inputs(root, args.rgb_size, args.thermal_size, noise=args.noise)
    th8 = cv2.imread(str(th_path), cv2.IMREAD_UNCHANGED)
    th16 = root / "thermal16.png"
    cv2.imwrite(str(th16), (th8.astype(np.uint16) * 257 + np.random.default_rng(0).integers(0, 257, th8.shape))
                .astype(np.uint16))
    n = args.samples or 48
    ds16 = RGBTDataset([RGBTPair(rgb_path, th16)] * n, cal_path, distance_m=30.0)
    ds8 = RGBTDataset([RGBTPair(rgb_path, th_path)] * n, cal_path, distance_m=30.0)
    return ds16, ds8


def export_benchmark(args: argparse.Namespace) -> int:
    """Export throughput (local 1 / 2 workers, Ray 2 CPUs), read rate per core, bytes per sample (``--export``)."""
    torch.set_num_threads(1)
    cv2.setNumThreads(1)
    res: dict[str, Any] = {"rgb_size": list(args.rgb_size), "thermal_size": list(args.thermal_size),
                           "cpu_count": os.cpu_count(), "loadavg_start": os.getloadavg()[0]}
    with tempfile.TemporaryDirectory(prefix="rgbt-bench-export-") as tmp:
        root = Path(tmp)
        ds16, ds8 = _export_inputs(root, args)
        n, per = len(ds16), max(1, len(ds16) // 8)
        res["samples"], res["samples_per_shard"] = n, per
        small = RGBTDataset(ds16.samples[: 2 * per], ds16.calibration, distance_m=30.0)
        runs = {"local_1": {"samples_per_shard": per}, "local_2": {"samples_per_shard": per, "workers": 2}}
        if not args.no_ray:
            import ray

            t0 = time.perf_counter()
            ray.init(address="local", num_cpus=2, include_dashboard=False, configure_logging=False,
                     runtime_env={"env_vars": {"PYTHONPATH": str(Path(__file__).resolve().parents[1])}})
            _timed_export(RGBTDataset(ds16.samples[:2], ds16.calibration, distance_m=30.0), root / "warm",
                          samples_per_shard=1, engine="ray")  # start the 2 workers (imports torch, rgbt)
            res["ray_start_s"] = time.perf_counter() - t0
            runs["ray_2"] = {"samples_per_shard": per, "engine": "ray"}
        # every engine --rounds times, interleaved, the best run each (the machine is shared: the minimum is
        # the run least slowed by others); the cost per sample beyond a small export's (worker start, plan,
        # manifest) is the steady-state rate a long export runs at
        best: dict[str, tuple[float, float]] = {}
        best_small: dict[str, tuple[float, float]] = {}
        for r in range(args.rounds):
            for name, kw in runs.items():
                big_t, small_t = _timed_export(ds16, root / f"{name}_{r}", **kw), _timed_export(
                    small, root / f"{name}_small_{r}", **kw)
                best[name] = tuple(min(a, b) for a, b in zip(best.get(name, big_t), big_t, strict=True))
                best_small[name] = tuple(min(a, b) for a, b in zip(best_small.get(name, small_t), small_t,
                                                                     strict=True))
        times = {k: v[0] for k, v in best.items()}
        marginal = {k: (best[k][0] - best_small[k][0]) / (n - len(small)) for k in best}
        cpu_marginal = {k: (best[k][1] - best_small[k][1]) / (n - len(small)) for k in best}
        res["export_cpu_s"] = {k: v[1] for k, v in best.items()}
        res["cpu_s_per_sample_marginal"] = cpu_marginal
        for r in range(1, args.rounds):
            for name in runs:
                for f in (root / f"{name}_{r}", root / f"{name}_small_{r}"):
                    shutil.rmtree(f, ignore_errors=True)
        for name in runs:
            (root / f"{name}_0").rename(root / name)
        if not args.no_ray:
            ray.shutdown()
            res["ray_same_bytes"] = shard_shas_of(root / "ray_2") == shard_shas_of(root / "local_1")
        res["marginal_s_per_sample"] = marginal
        res["export_s"] = times
        res["export_samples_per_s"] = {k: n / v for k, v in times.items()}
        if "ray_2" in times:
            res["ray_overhead_per_sample"] = marginal["ray_2"] / marginal["local_2"] - 1.0
            res["ray_cpu_overhead_per_sample"] = cpu_marginal["ray_2"] / cpu_marginal["local_2"] - 1.0
            res["ray_overhead_whole_export"] = times["ray_2"] / times["local_2"] - 1.0
        sizes: dict[str, float] = {}
        for label, ds, dtype in (("compact, 16-bit thermal", ds16, "compact"), ("compact, 8-bit thermal", ds8,
                                 "compact"), ("float16", ds16, "float16"), ("float32", ds16, "float32")):
            out = root / label.replace(" ", "_").replace(",", "")
            if dtype == "compact" and ds is ds16:
                out = root / "local_1"
            else:
                _timed_export(ds, out, samples_per_shard=per, dtype=dtype)
            sizes[f"webdataset {label}"] = sum(f.stat().st_size for f in out.glob("shard-*.tar")) / n
            if label in ("compact, 16-bit thermal", "float32"):
                res.setdefault("read", {})[label] = {r: _read_rate(out, r) for r in ("iter_shards", "shard_pipeline")}
        for fmt in ("mfnet", "cmx"):
            small = RGBTDataset(ds16.samples[:8], ds16.calibration, distance_m=30.0)
            export_layout(small, root / fmt, format=fmt, progress=False)
            sizes[fmt] = _folder_bytes(root / fmt) / len(small)
        res["bytes_per_sample"] = sizes
    res["loadavg_end"] = os.getloadavg()[0]
    _print_export(res)
    if args.json:
        args.json.write_text(json.dumps(res, indent=2) + "\n")
    return 0


def shard_shas_of(out: Path) -> dict[str, str]:
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(out.glob("shard-*.tar"))}


def _print_export(res: dict[str, Any]) -> None:
    w, h = res["thermal_size"]
    print(f"export of {res['samples']} samples ({res['rgb_size'][0]}x{res['rgb_size'][1]} JPEG + {w}x{h} 16-bit "
          f"thermal -> {w}x{h}), {res['samples_per_shard']} per shard, on {res['cpu_count']} cores:")
    for k, v in res["export_samples_per_s"].items():
        small = 2 * res["samples_per_shard"]
        print(f"  {k:<8} {v:7.2f} samples/s ({res['export_s'][k]:.1f} s wall, {res['export_cpu_s'][k]:.1f} "
              f"CPU-s); beyond a {small}-sample export: {res['marginal_s_per_sample'][k] * 1e3:.0f} ms wall, "
              f"{res['cpu_s_per_sample_marginal'][k] * 1e3:.0f} ms CPU per sample")
    if "ray_overhead_per_sample" in res:
        print(f"  Ray vs local, 2 workers, per sample: CPU {res['ray_cpu_overhead_per_sample'] * 100:+.1f}%, wall "
              f"{res['ray_overhead_per_sample'] * 100:+.1f}% (target <= 10%); "
              f"whole export {res['ray_overhead_whole_export'] * 100:+.1f}%; Ray start + worker warm-up "
              f"{res['ray_start_s']:.1f} s (not counted); same bytes: "
              f"{res['ray_same_bytes']}")
    print("shard read rate, one process, one thread, from the page cache (target >= 300 samples/s per core):")
    for label, readers in res["read"].items():
        print("  " + label + ": " + ", ".join(f"{r} {v['samples_per_cpu_s']:.0f} per CPU-s ({v['samples_per_s']:.0f}/s "
                                              "wall)" for r, v in readers.items()))
    print("bytes per sample:")
    for k, v in res["bytes_per_sample"].items():
        print(f"  {k:<32} {v / 1e6:6.3f} MB")
    print(f"(load average {res['loadavg_start']:.2f} -> {res['loadavg_end']:.2f})")


if __name__ == "__main__":
    sys.exit(main())
