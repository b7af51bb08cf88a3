"""The numbers of issue 12 on synthetic ground truth: per-sample planes, per-pixel depth, the registration score.

Errors are measured with the exact truth of ``rgbt.synthetic_ground`` (``warp_errors``: where each tag corner's
RGB content lands in the output against where its thermal content is, in output pixels), on a 640x512 thermal
camera. Planes from metadata go through DJI XMP precision (two decimals), as a real file would give them.

Usage::

    python scripts/geometry_truth.py [--json out.json] [--quick]
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import Any

import numpy as np
import torch

try:
    import rgbt  # noqa: F401
except ImportError:  # run from a checkout without installing the package
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from rgbt.calibration import Homography, RigCalibration  # noqa: E402
from rgbt.io.xmp import DroneMetadata, read_drone_metadata  # noqa: E402
from rgbt.planes import Plane, plane_from_metadata  # noqa: E402
from rgbt.score import registration_score  # noqa: E402
from rgbt.synthetic import make_rig  # noqa: E402
from rgbt.synthetic_ground import ground_scene, two_plane_scene, warp_errors  # noqa: E402
from rgbt.warp import RGBTWarp  # noqa: E402


def _errors(rig, scene, warp, **geo) -> tuple[np.ndarray, np.ndarray]:
    m, ok = warp.rgb_sample_points(**geo)
    err, idx = warp_errors(rig, scene, m.double().numpy(), ok.numpy())
    rows = rig.thermal.undistort_points(scene.thermal_uv[idx])[:, 1]
    return np.linalg.norm(err, axis=1), rows


def _rms(e: np.ndarray) -> float:
    return float(np.sqrt((e**2).mean())) if len(e) else math.nan


ALTITUDES_M = (8.0, 10.0, 12.0, 15.0, 25.0, 40.0)
PITCHES_DEG = (-30.0, -45.0, -60.0, -75.0, -90.0)


def ground(rig, label: str, altitudes: tuple[float, ...] = ALTITUDES_M,
           pitches: tuple[float, ...] = PITCHES_DEG) -> list[dict[str, Any]]:
    warp = RGBTWarp(rig.calibration(30.0), distance_m=30.0)
    h = rig.thermal.image_size[1]
    rows_out = []
    print(f"\nground scenes, {label}: fixed 30 m vs geometry='metadata' (output px)")
    print(f"  {'alt':>5} {'pitch':>6} {'roll':>5} {'tags':>5} | fixed: {'near max':>8} {'near med':>8} {'rms':>6} | "
          f"metadata: {'rms':>7} {'max':>7}")
    for alt in altitudes:
        for pitch in pitches:
            roll = 4.0 if pitch > -90 else 0.0
            scene = ground_scene(rig, alt, pitch, roll, 37.0, seed=int(alt * 10 - pitch), render=False)
            md = DroneMetadata(relative_altitude_m=round(alt, 2), gimbal_pitch_deg=round(pitch, 2),
                               gimbal_roll_deg=round(roll, 2), sources=["xmp"])
            plane, _ = plane_from_metadata(md)
            e_fix, rows = _errors(rig, scene, warp)
            e_md, _ = _errors(rig, scene, warp, plane=plane)
            near = rows > 2 * h / 3
            r = {"altitude_m": alt, "pitch_deg": pitch, "roll_deg": roll, "points": len(e_fix),
                 "fixed_near_max": float(e_fix[near].max()) if near.any() else math.nan,
                 "fixed_near_median": float(np.median(e_fix[near])) if near.any() else math.nan,
                 "fixed_rms": _rms(e_fix), "metadata_rms": _rms(e_md), "metadata_max": float(e_md.max())}
            rows_out.append(r)
            print(f"  {alt:5.0f} {pitch:6.0f} {roll:5.0f} {r['points']:5d} | {r['fixed_near_max']:16.3f} "
                  f"{r['fixed_near_median']:8.3f} {r['fixed_rms']:6.3f} | {r['metadata_rms']:16.4f} "
                  f"{r['metadata_max']:7.4f}")
    return rows_out


def two_planes(rig, n: int = 3) -> dict[str, Any]:
    warp = RGBTWarp(rig.calibration(30.0), distance_m=30.0)
    warp_t = RGBTWarp(rig.calibration(30.0), distance_m=30.0, depth_camera="thermal")
    out: dict[str, Any] = {"scenes": []}
    print("\ntwo-plane scenes (wall + nearer panel), output px RMS over all visible tag corners:")
    for near, far, seed in ((2.5, 15.0, 0), (3.0, 20.0, 1), (1.5, 8.0, 2))[:n]:
        scene = two_plane_scene(rig, near, far, seed=seed, render=False)
        single = [(f"true plane {k}", Plane(tuple(p.normal), p.distance_m)) for k, p in enumerate(scene.planes)]
        best = min((_rms(_errors(rig, scene, warp, plane=Plane((0, 0, 1), d))[0]), d)
                   for d in np.geomspace(near * 0.8, far * 1.5, 40))
        res = {"near_m": near, "far_m": far,
               "single_planes": {k: _rms(_errors(rig, scene, warp, plane=p)[0]) for k, p in single},
               "best_fronto_parallel": {"rms": best[0], "distance_m": float(best[1])}}
        e_rgb, _ = _errors(rig, scene, warp, depth=scene.depth_mm)
        e_th, _ = _errors(rig, scene, warp_t, depth=scene.thermal_depth_mm)
        res.update(depth_rgb_rms=_rms(e_rgb), depth_rgb_points=len(e_rgb), depth_thermal_rms=_rms(e_th),
                   points=len(scene.rgb_uv))
        out["scenes"].append(res)
        print(f"  {near:.1f} m + {far:.0f} m: single planes "
              + ", ".join(f"{k} {v:.2f}" for k, v in res["single_planes"].items())
              + f", best fronto-parallel {best[0]:.2f} (at {best[1]:.1f} m) | depth (RGB-registered) "
              f"{res['depth_rgb_rms']:.4f} over {len(e_rgb)}/{len(scene.rgb_uv)} points, (thermal-registered) "
              f"{res['depth_thermal_rms']:.4f}")
    return out


def scores(rig, n: int = 3) -> dict[str, Any]:
    cal = rig.calibration(30.0)
    warp = RGBTWarp(cal, distance_m=30.0)
    out: dict[str, Any] = {"scenes": []}
    print("\nregistration score (rendered ground scenes; shift = where the RGB content sits, output px):")
    for alt, pitch, seed in ((9.0, -45.0, 1), (12.0, -60.0, 2), (15.0, -35.0, 3))[:n]:
        scene = ground_scene(rig, alt, pitch, 2.0, 20.0, seed=seed)
        plane = Plane(tuple(scene.planes[0].normal), scene.planes[0].distance_m)
        rgb = torch.from_numpy(scene.rgb).permute(2, 0, 1)[None].float() / 255
        th = torch.from_numpy(scene.thermal)[None, None].float() / 255

        def score(w: RGBTWarp, rgb: torch.Tensor = rgb, th: torch.Tensor = th, **geo: Any) -> Any:
            img, v = w(rgb, th, return_valid=True, **geo)
            return registration_score(img[0], v[0])

        res: dict[str, Any] = {"altitude_m": alt, "pitch_deg": pitch, "right_plane": score(warp, plane=plane).score,
                               "fixed_30m": score(warp).score,
                               "half_distance": score(warp, plane=Plane(plane.normal, plane.distance_m / 2)).score,
                               "shifts": []}
        for dx, dy in ((2.0, 0.0), (0.0, 2.0), (-1.4, 1.4), (0.6, -0.3)):
            H = np.array([[1, 0, dx], [0, 1, dy], [0, 0, 1.0]]) @ warp.homography_for_plane(plane)
            shifted = RGBTWarp(RigCalibration(rgb=cal.rgb, thermal=cal.thermal, homography=Homography(H)))
            r = score(shifted)
            res["shifts"].append({"true": [dx, dy], "score": r.score, "estimated": list(r.shift_px),
                                  "error_px": math.hypot(r.shift_px[0] - dx, r.shift_px[1] - dy)})
        out["scenes"].append(res)
        print(f"  {alt:.0f} m, pitch {pitch:.0f}: right plane {res['right_plane']:.3f}, fixed 30 m "
              f"{res['fixed_30m']:.3f}, half the distance {res['half_distance']:.3f}; shifted: "
              + ", ".join(f"{s['true']} -> {s['score']:.3f}, found ({s['estimated'][0]:+.2f}, "
                          f"{s['estimated'][1]:+.2f}) err {s['error_px']:.2f}" for s in res["shifts"]))
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--json", type=Path, default=None)
    ap.add_argument("--realdata", type=Path, default=Path(__file__).resolve().parents[2] / "shared" / "realdata")
    ap.add_argument("--quick", action="store_true",
                    help="a few cases of each table only (one baseline, 4 ground scenes, one two-plane and one score "
                         "scene): a check that it runs, not the issue's numbers")
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    results: dict[str, Any] = {}
    grid = {"altitudes": (10.0, 25.0), "pitches": (-45.0, -90.0)} if args.quick else {}
    for cm in (6.0,) if args.quick else (6.0, 2.5):
        rig = make_rig(0, rgb_size=(2400, 1800), baseline_m=cm / 100)
        results[f"ground_baseline_{cm:g}cm"] = ground(rig, f"baseline {cm:g} cm, thermal 640x512 "
                                                           f"(f = {rig.thermal.K[0, 0]:.0f} px)", **grid)
    n = 1 if args.quick else 3
    results["two_planes"] = two_planes(make_rig(1, rgb_size=(1280, 960), baseline_m=0.05), n)
    results["score"] = scores(make_rig(0, rgb_size=(1280, 960), baseline_m=0.06), n)
    m2ea = args.realdata / "m2ea_dji_irmapper" / "M2EA_IR.JPG"
    if m2ea.is_file():
        md = read_drone_metadata(m2ea)
        plane, _ = plane_from_metadata(md)
        results["m2ea"] = {"relative_altitude_m": md.relative_altitude_m, "gimbal_pitch_deg": md.gimbal_pitch_deg,
                           "plane": plane.to_meta() if plane else None}
        print(f"\nM2EA_IR.JPG: RelativeAltitude {md.relative_altitude_m:+.2f} m, GimbalPitchDegree "
              f"{md.gimbal_pitch_deg:+.2f}; plane normal {np.round(plane.normal, 4).tolist()}, "
              f"{plane.distance_m:.2f} m ({plane.axis_distance_m:.2f} m along the axis)")
    if args.json:
        args.json.write_text(json.dumps(results, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
