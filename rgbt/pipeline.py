"""The prep step as one call: board photos from both cameras → ``RigCalibration`` (what ``rgbt calibrate``
runs; the CLI, the demo and ``scripts/prepare_calibration.py`` all call :func:`prepare_calibration`).

Steps: pair the images (same stem, DJI naming or a CSV manifest), detect the board in every image,
calibrate each camera (or use given ones), undistort and match the two cameras' points per pair, solve
the rig (extrinsics, the paper's homography, the default ``H(d)``) on a held-out split, optionally
measure far check scenes and run the paper's resize sweep, and record versions and an inputs hash.

Example:
    >>> from rgbt.pipeline import PrepOptions, prepare_calibration  # doctest: +SKIP
    >>> res = prepare_calibration(PrepOptions("board.yaml", rgb="flight/rgb", thermal="flight/thermal",
    ...                                       distance_m=30.0, progress=False))  # doctest: +SKIP
    >>> print(res.summary)  # doctest: +SKIP
"""

from __future__ import annotations

import hashlib
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from rgbt import __version__
from rgbt.board import Board, load_board
from rgbt.calibration import CameraModel, RigCalibration
from rgbt.detect import Detections, detect, detect_files
from rgbt.detect.points.labels import consistent_labels
from rgbt.errors import CalibrationError, IntrinsicsError, PairingError, RigError
from rgbt.intrinsics import CameraCalibrationResult, format_brief, load_camera
from rgbt.intrinsics.circle_grid import calibrate_circle_grid, unbiased_detections
from rgbt.intrinsics.quality import Verdict
from rgbt.intrinsics.verdict import rig_verdict
from rgbt.pairing import ImagePair, PairingResult, pair_images
from rgbt.report import report_warnings
from rgbt.rig.calibrate import RigResult, calibrate_rig
from rgbt.rig.correspondences import PairPoints, match_keypoints, pair_points
from rgbt.rig.summary import format_summary
from rgbt.rig.sweep import format_sweep, resize_sweep

__all__ = ["PrepOptions", "PrepResult", "prepare_calibration"]

# a detection, or the read error's message (str) for an unreadable image
_Det = Any
_Say = Callable[[str], None]
_PATH_OPTIONS = ("board", "rgb", "thermal", "manifest", "rgb_camera", "thermal_camera", "check_rgb",
                 "check_thermal", "check_board")


@dataclass
class PrepOptions:
    """The options of ``rgbt calibrate``, same names and defaults (``include_centres`` = not ``--no-centres``,
    ``progress`` = not ``--no-progress``); paths may be ``str`` or ``Path``.

    ``board``: board YAML; ``rgb`` / ``thermal``: image folders (``thermal`` defaults to ``rgb``, for DJI
    names); ``manifest``: CSV ``rgb,thermal[,name]``; ``model_rgb`` / ``model_thermal``: lens models;
    ``rgb_camera`` / ``thermal_camera``: calibration files to use instead of calibrating; ``distance_m``:
    working distance of the default homography (None = infinity); ``extrinsics``: ``auto``, ``stereo`` or
    ``joint``; ``outlier_px``: floor of the pair outlier threshold; ``holdout`` / ``seed``: the held-out
    split; ``check_rgb`` / ``check_thermal`` / ``check_board``: optional far check scenes; ``sweep``: run the
    paper's resize sweep; ``backend``: AprilTag decoder; ``strict``: an unpaired image is an error;
    ``verbose``: log each camera's full report (per-view table) instead of its one-line summary.
    """

    board: str | Path
    rgb: str | Path | None = None
    thermal: str | Path | None = None
    manifest: str | Path | None = None
    model_rgb: str = "pinhole-radtan"
    model_thermal: str = "pinhole-radtan"
    rgb_camera: str | Path | None = None
    thermal_camera: str | Path | None = None
    distance_m: float | None = None
    extrinsics: str = "auto"
    outlier_px: float = 1.0
    include_centres: bool = True
    holdout: float = 0.25
    seed: int = 0
    check_rgb: str | Path | None = None
    check_thermal: str | Path | None = None
    check_board: str | Path | None = None
    sweep: bool = False
    backend: str = "opencv"
    strict: bool = False
    progress: bool = True
    verbose: bool = False

    def __post_init__(self) -> None:
        for name in _PATH_OPTIONS:
            value = getattr(self, name)
            if value is not None and not isinstance(value, Path):
                setattr(self, name, Path(value))


@dataclass
class PrepResult:
    """What :func:`prepare_calibration` produced.

    ``calibration``: the file's content (not yet written: ``rgbt.calibration.save_calibration``);
    ``rig``: fit/held-out split, extrinsics evidence, the paper's fit; ``pairing``; ``rgb_result`` /
    ``thermal_result``: each camera's calibration (None for a given camera); ``points``: the pairs' common
    keypoints; ``checks``: the check scenes' pairs; ``inputs``: every file in the inputs hash; ``notices``:
    run-time warnings (unpaired and unreadable images); ``warnings``: plain-words warnings about what
    makes the calibration weak (``rgbt.report.report_warnings``); ``verdict``: the quality verdict of the
    whole calibration (``rgbt.intrinsics.verdict.rig_verdict``: the worst of the cameras' and the rig's own
    evidence), also in ``calibration.extra["quality"]``. Nothing is refused here: ``rgbt calibrate``
    refuses to write a failed calibration unless ``--force``.
    """

    calibration: RigCalibration
    rig: RigResult
    pairing: PairingResult
    rgb_result: CameraCalibrationResult | None
    thermal_result: CameraCalibrationResult | None
    points: list[PairPoints]
    checks: list[PairPoints]
    inputs: list[Path]
    notices: list[str] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)
    verdict: Verdict | None = None
    unreadable: list[str] = field(default_factory=list)  # why each skipped image could not be read

    @property
    def summary(self) -> str:
        """The error table printed at the end of ``rgbt calibrate``."""
        return format_summary(self.calibration)

    @property
    def sweep(self) -> list[dict[str, Any]] | None:
        """The resize sweep's rows (``PrepOptions.sweep``), else None."""
        return (self.calibration.errors or {}).get("sweep")

    @property
    def sweep_table(self) -> str:
        """The resize sweep as a table ("" without a sweep)."""
        return format_sweep(self.sweep) if self.sweep is not None else ""


class _Voice:
    """The run's two voices: ``log`` for progress lines, ``warn`` for warnings (also kept in ``notices``)."""

    def __init__(self, log: _Say | None, warn: _Say | None) -> None:
        self._log, self._warn = log, warn
        self.notices: list[str] = []

    def log(self, msg: str) -> None:
        if self._log is not None:
            self._log(msg)

    def warn(self, msg: str) -> None:
        self.notices.append(msg)
        if self._warn is not None:
            self._warn(msg)


# ------------------------------------------------------------------------------------------------ steps
def _detect(paths: Sequence[Path], board: Board, camera: str, opts: PrepOptions) -> dict[Path, _Det]:
    """Path -> Detections, or the read error's message (str) for an unreadable image."""
    dets, failures = detect_files(list(paths), board, camera=camera, backend=opts.backend, progress=opts.progress)
    by_path = {str(d.path): d for d in dets}
    bad = dict(failures)
    return {p: by_path.get(str(p), bad.get(str(p), f"{p}: not detected")) for p in paths}


def _ok(d: Any) -> bool:
    return d is not None and not isinstance(d, (str, BaseException))


def _check_sizes(dets: dict[Path, _Det], label: str) -> tuple[int, int] | None:
    """All readable images of one camera must have one size; otherwise name the odd ones."""
    by_size: dict[tuple[int, int], list[Path]] = {}
    for p, d in dets.items():
        if _ok(d):
            by_size.setdefault(tuple(int(v) for v in d.image_size), []).append(p)
    if len(by_size) > 1:
        groups = sorted(by_size.items(), key=lambda kv: -len(kv[1]))
        parts = [f"{w}x{h}: {len(ps)} file(s), e.g. {', '.join(str(q) for q in ps[:3])}" for (w, h), ps in groups]
        raise IntrinsicsError(f"the {label} images do not all have the same size (one camera, one size):\n  "
                              + "\n  ".join(parts))
    return next(iter(by_size)) if by_size else None


def _camera(dets: dict[Path, _Det], board: Board, model: str, given: CameraModel | None, given_path: Path | None,
            label: str, size: tuple[int, int] | None, include_centres: bool
            ) -> tuple[CameraModel, CameraCalibrationResult | None]:
    """The given camera (its image size checked), else one calibrated from this camera's detections."""
    if given is not None:
        if size is not None and tuple(given.image_size) != tuple(size):
            raise CalibrationError(f"{given_path}: this {label} calibration is for {given.image_size[0]}x"
                                   f"{given.image_size[1]} images, but the {label} images are {size[0]}x{size[1]}")
        return given, None
    res = calibrate_circle_grid([d for d in dets.values() if _ok(d)], board, model=model, name=f"{label} camera",
                                include_centres=include_centres)  # = calibrate_camera for boards other than circles
    return res.camera, res


def _unbias(dets: dict[Path, _Det], res: CameraCalibrationResult | None, board: Board) -> None:
    """Replace each circle's measured centroid by the image of its centre under the camera's fitted model."""
    if res is None:  # a given camera: no poses to correct with; the centroids stay
        return
    ok = [p for p, d in dets.items() if _ok(d)]
    dets.update(zip(ok, unbiased_detections([dets[p] for p in ok], res, board), strict=True))


def _rejected_keys(res: CameraCalibrationResult | None) -> dict[str, set[int]]:
    """Image path -> keys the camera's calibration rejected as outlier corners (none for a given camera)."""
    out: dict[str, set[int]] = {}
    for rc in getattr(res, "rejected_corners", None) or []:
        if rc.path:
            out.setdefault(str(rc.path), set()).add(int(rc.key))
    return out


def _keypoints(det: Detections, path: Path, rejected: dict[str, set[int]], include_centres: bool
               ) -> tuple[np.ndarray, np.ndarray]:
    """One detection's (keys (K,), px (K, 2)) without the corners its camera's calibration rejected."""
    k, uv = det.keypoints(include_centres=include_centres)
    drop = rejected.get(str(path))
    if drop:
        keep = ~np.isin(k, np.fromiter(drop, dtype=np.int64))
        k, uv = k[keep], uv[keep]
    return k, uv


def _inputs_hash(files: Sequence[Path]) -> str:
    h = hashlib.sha256()
    for f in sorted({Path(f).resolve() for f in files}):
        h.update(str(f.name).encode())
        with open(f, "rb") as fh:
            for chunk in iter(lambda: fh.read(1 << 20), b""):
                h.update(chunk)
    return h.hexdigest()[:16]


def _versions() -> dict[str, str]:
    return {"rgbt": __version__, "opencv": cv2.__version__, "numpy": np.__version__,
            "python": sys.version.split()[0]}


def _describe_no_common(pairs: Sequence[ImagePair], dets_r: dict[Path, _Det], dets_t: dict[Path, _Det]) -> str:
    lines = []
    for pr in pairs[:12]:
        dr, dt = dets_r.get(pr.rgb), dets_t.get(pr.thermal)
        nr = len(dr) if _ok(dr) else 0
        nt = len(dt) if _ok(dt) else 0
        why = []
        if _ok(dr) and getattr(dr, "reason", ""):
            why.append(f"RGB: {dr.reason}")
        if _ok(dt) and getattr(dt, "reason", ""):
            why.append(f"thermal: {dt.reason}")
        lines.append(f"  {pr.rgb.name} ({nr} tags) + {pr.thermal.name} ({nt} tags)" + (f": {'; '.join(why)}"
                                                                                        if why else ""))
    if len(pairs) > 12:
        lines.append(f"  ... and {len(pairs) - 12} more pairs")
    return "\n".join(lines)


def _check_pairs(opts: PrepOptions, board: Board, rgb: CameraModel, thermal: CameraModel) -> list[PairPoints]:
    """The far check scenes' common keypoints (``check_rgb`` / ``check_thermal``; none without them)."""
    if opts.check_rgb is None:
        return []
    cboard = load_board(opts.check_board) if opts.check_board else board
    res = pair_images(opts.check_rgb, opts.check_thermal)
    if not res.pairs:
        raise PairingError(f"{opts.check_rgb}: no check scene pairs found\n{res.describe_unpaired()}")
    dr = _detect([p.rgb for p in res.pairs], cboard, "rgb", opts)
    dt = _detect([p.thermal for p in res.pairs], cboard, "thermal", opts)
    out = []
    for pr in res.pairs:
        if _ok(dr[pr.rgb]) and _ok(dt[pr.thermal]):
            pp = pair_points(dr[pr.rgb], dt[pr.thermal], rgb, thermal, name=pr.name,
                             include_centres=opts.include_centres)
            if len(pp):
                out.append(pp)
    if not out:
        raise RigError(f"no check scene has tags seen by both cameras (checked {len(res.pairs)} pairs in "
                       f"{opts.check_rgb} and {opts.check_thermal or opts.check_rgb})")
    return out


def _pairing(opts: PrepOptions, say: _Voice) -> PairingResult:
    """The board image pairs; unpaired images are listed (an error with ``strict``)."""
    pairing = pair_images(opts.rgb, opts.thermal, opts.manifest)
    say.log(f"pairing ({pairing.method}): {len(pairing.pairs)} pairs")
    if pairing.unpaired:
        msg = pairing.describe_unpaired()
        if opts.strict:
            raise PairingError(f"--strict: some images have no partner\n{msg}")
        say.warn(f"{msg}\n  (unpaired images still calibrate their own camera)")
    if not pairing.pairs:
        where = f"{opts.manifest}" if opts.manifest else f"{opts.rgb} and {opts.thermal or opts.rgb}"
        raise PairingError(f"no RGB/thermal image pairs found in {where}")
    return pairing


def _correspondences(pairing: PairingResult, dets_r: dict[Path, _Det], dets_t: dict[Path, _Det],
                     rgb: CameraModel, thermal: CameraModel, rej_r: dict[str, set[int]],
                     rej_t: dict[str, set[int]], include_centres: bool) -> list[PairPoints]:
    """S_RGB ∩ S_Th per pair (4 or more points), without the corners each camera's calibration rejected."""
    pts = []
    for pr in pairing.pairs:
        dr, dt = dets_r[pr.rgb], dets_t[pr.thermal]
        if not (_ok(dr) and _ok(dt)):
            continue
        pp = match_keypoints(*_keypoints(dr, pr.rgb, rej_r, include_centres),
                             *_keypoints(dt, pr.thermal, rej_t, include_centres), rgb, thermal, name=pr.name,
                             rgb_path=str(pr.rgb.resolve()), thermal_path=str(pr.thermal.resolve()))
        if len(pp) >= 4:
            pts.append(pp)
    if not pts:
        raise RigError("no image pair has tags seen by both cameras, so the two cameras cannot be related. "
                       f"Pairs checked:\n{_describe_no_common(pairing.pairs, dets_r, dets_t)}")
    return pts


def _views(dets: dict[Path, _Det], rejected: dict[str, set[int]], include_centres: bool
           ) -> list[tuple[str, np.ndarray, np.ndarray]]:
    """Every view of one camera ``(name, keys, px)``, paired or not, for the report's per-view evidence."""
    return [(p.stem, *_keypoints(d, p, rejected, include_centres)) for p, d in dets.items() if _ok(d) and len(d)]


def _sweep(opts: PrepOptions, board: Board, pairing: PairingResult, pts: Sequence[PairPoints], rgb: CameraModel,
           thermal: CameraModel, heldout: Sequence[str]) -> list[dict[str, Any]]:
    """The paper's RGB resize sweep over the pairs with common points (``rgbt.rig.resize_sweep``)."""
    thermal_points = {pp.name: pp.thermal_all for pp in pts if pp.thermal_all is not None}
    by_name = {pr.name: pr for pr in pairing.pairs}

    def detect_rgb(img: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        # No further reduction of its own: the decoder works on the resized image, as in the paper's
        # experiment (tiny images are still enlarged for decoding, the detector's rule).
        det = detect(img, board, camera="rgb", backend=opts.backend, max_detect_px=max(img.shape[:2]))
        return det.keypoints(include_centres=opts.include_centres)

    return resize_sweep([by_name[pp.name] for pp in pts], rgb, thermal, thermal_points, detect_rgb,
                        heldout=heldout, progress=opts.progress)


# ------------------------------------------------------------------------------------------- the step
def prepare_calibration(options: PrepOptions | None = None, *, log: _Say | None = None, warn: _Say | None = None,
                        **kwargs: Any) -> PrepResult:
    """Board photo pairs from both cameras → calibration (cameras, rig pose, homographies, evidence).

    Args:
        options: the settings (:class:`PrepOptions`); or give its fields as keyword arguments instead.
        log: called with each progress line (pairing, each camera's summary line or, with ``verbose``, its
            per-view report, common pairs); None = quiet.
        warn: called with each run-time warning (unpaired and unreadable images), which are also kept in
            ``PrepResult.notices``; None = quiet.

    Returns:
        PrepResult; ``.calibration`` is the ``RigCalibration`` to save.

    Raises:
        PairingError, IntrinsicsError, CalibrationError, RigError, BoardError, ...: one line naming the
        input and what is wrong (every one an ``RgbtError``).
    """
    if options is None:
        options = PrepOptions(**kwargs)
    elif kwargs:
        known = {f.name for f in fields(PrepOptions)}
        options = PrepOptions(**{**{k: getattr(options, k) for k in known}, **kwargs})
    opts = options
    say = _Voice(log, warn)
    if opts.rgb is None and opts.manifest is None:
        raise PairingError("give the images with --rgb DIR [--thermal DIR] or with --manifest CSV")
    board = load_board(opts.board)
    # Given cameras are read first, so a bad file stops the run before the slow detection.
    given_rgb = load_camera(opts.rgb_camera, "rgb") if opts.rgb_camera else None
    given_th = load_camera(opts.thermal_camera, "thermal") if opts.thermal_camera else None
    pairing = _pairing(opts, say)

    # Detection: every image of each camera (unpaired ones help that camera's intrinsics).
    rgb_files = sorted({*[p.rgb for p in pairing.pairs], *pairing.unpaired_rgb})
    th_files = sorted({*[p.thermal for p in pairing.pairs], *pairing.unpaired_thermal})
    dets_r = _detect(rgb_files, board, "rgb", opts)
    dets_t = _detect(th_files, board, "thermal", opts)
    unreadable = [str(d) for d in [*dets_r.values(), *dets_t.values()] if not _ok(d)]
    for e in unreadable:
        say.warn(f"skipped unreadable image: {e}")
    size_r = _check_sizes(dets_r, "RGB")
    size_t = _check_sizes(dets_t, "thermal")
    if board.type == "circles":  # one labelling for both cameras' views (a symmetric grid's 180° ambiguity)
        both = consistent_labels([*dets_r.values(), *dets_t.values()], board)
        n = len(dets_r)
        dets_r = dict(zip(dets_r, both[:n], strict=True))
        dets_t = dict(zip(dets_t, both[n:], strict=True))

    ic = opts.include_centres
    rgb, res_r = _camera(dets_r, board, opts.model_rgb, given_rgb, opts.rgb_camera, "RGB", size_r, ic)
    thermal, res_t = _camera(dets_t, board, opts.model_thermal, given_th, opts.thermal_camera, "thermal", size_t, ic)
    if board.type == "circles":  # the rig's correspondences from unbiased circle centres too
        _unbias(dets_r, res_r, board)
        _unbias(dets_t, res_t, board)
    for res in (res_r, res_t):
        if res is not None:
            say.log(res.summary() if opts.verbose else format_brief(res))

    rej_r, rej_t = _rejected_keys(res_r), _rejected_keys(res_t)
    pts = _correspondences(pairing, dets_r, dets_t, rgb, thermal, rej_r, rej_t, ic)
    say.log(f"{len(pts)} of {len(pairing.pairs)} pairs share tags between the cameras")

    checks = _check_pairs(opts, board, rgb, thermal)
    result = calibrate_rig(pts, rgb, thermal, board, distance_m=opts.distance_m, holdout=opts.holdout,
                           seed=opts.seed, method=opts.extrinsics, outlier_px=opts.outlier_px,
                           rgb_views=_views(dets_r, rej_r, ic), thermal_views=_views(dets_t, rej_t, ic),
                           checks=checks, progress=opts.progress)
    calib = result.calibration
    if opts.sweep:
        calib.errors["sweep"] = _sweep(opts, board, pairing, pts, rgb, thermal, result.heldout_pairs)
    calib.versions = _versions()
    inputs = [opts.board, *rgb_files, *th_files, *([opts.manifest] if opts.manifest else [])]
    calib.inputs_hash = _inputs_hash(inputs)
    calib.extra["inputs"] = {"board": str(opts.board), "rgb": str(opts.rgb) if opts.rgb else None,
                             "thermal": str(opts.thermal or opts.rgb) if opts.rgb else None,
                             "manifest": str(opts.manifest) if opts.manifest else None,
                             "check_rgb": str(opts.check_rgb) if opts.check_rgb else None,
                             "check_thermal": str(opts.check_thermal or opts.check_rgb) if opts.check_rgb else None,
                             "check_board": str(opts.check_board) if opts.check_board else None,
                             "pairs": len(pairing.pairs), "unpaired": [str(p) for p in pairing.unpaired]}
    verdict = _verdict(calib, res_r, res_t, pts, board)
    return PrepResult(calib, result, pairing, res_r, res_t, pts, checks, [Path(f) for f in inputs],
                      notices=say.notices, warnings=report_warnings(calib), verdict=verdict, unreadable=unreadable)


def _verdict(calib: RigCalibration, res_r: CameraCalibrationResult | None, res_t: CameraCalibrationResult | None,
             pts: list[PairPoints], board: Board) -> Verdict:
    """The rig's quality verdict (stored in ``calib.extra["quality"]``): each camera's own verdict (a given
    camera's from its file, when it has one) and the rig's evidence."""
    cams = {name: res.verdict if res is not None else cam.extra.get("quality")
            for name, res, cam in (("rgb", res_r, calib.rgb), ("thermal", res_t, calib.thermal))}
    verdict = rig_verdict(calib, cams, pts, board)
    calib.extra["quality"] = verdict.to_dict()
    return verdict
