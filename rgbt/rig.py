"""Rig calibration: pair the two cameras' images, match their keypoints, solve the rig pose, fit the
paper's homography and the depth-aware one, and measure both on pairs the fit never saw.

The stages, in the order data flows through them (and through this file):

1. **Pairing** (:func:`pair_images`): RGB and thermal files taken at the same moment, by file stem,
   by DJI naming (``DJI_<timestamp>_<index>_T.JPG`` beside ``_W``/``_V``/``_Z.JPG``) or from a CSV
   manifest. Files without a partner are listed, never dropped silently.
2. **Correspondences** (:func:`pair_points`): both cameras' detections undistorted with their own
   models and intersected by keypoint key (the paper's S_RGB ∩ S_Th, eq. 4).
3. **The paper's homography** (:func:`homography_paper`): section 4.2, eqs 7–18, as written.
4. **Rig extrinsics** (:func:`solve_extrinsics`): ``X_thermal = R X_rgb + t`` from board poses seen by
   both cameras, outlier pairs rejected robustly, then ``cv2.stereoCalibrate`` (intrinsics fixed) or
   a joint refinement of R, t and every board pose, whichever predicts the held-out pairs better.
   The default homography is ``H(d) = K_t (R + t nᵀ/d) K_rgb⁻¹`` (``homography_from_extrinsics``).
5. **Evaluation** (:func:`registration_errors`): detected RGB pixel → undistort → H → distort →
   compare with the detected thermal pixel, in thermal pixels, x and y apart.
6. :func:`calibrate_rig` runs 3–5 on a held-out split and returns a ``RigCalibration``.

All pixel coordinates follow OpenCV's convention (centre of the top-left pixel at (0, 0)); homographies
map undistorted full-resolution RGB pixels to undistorted thermal pixels (DESIGN.md).
"""

from __future__ import annotations

import csv
import math
import re
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from rgbt.board import Board
from rgbt.calibration import (
    CameraModel,
    Extrinsics,
    Homography,
    RigCalibration,
    homography_from_extrinsics,
)
from rgbt.io import IMAGE_SUFFIXES

__all__ = [
    "PAPER_SWEEP_SCALES",
    "PairingError",
    "ImagePair",
    "PairingResult",
    "pair_images",
    "read_manifest",
    "PairPoints",
    "match_keypoints",
    "pair_points",
    "hartley_normalization",
    "dlt_rows",
    "PaperHomography",
    "homography_paper",
    "board_pose",
    "ExtrinsicsResult",
    "solve_extrinsics",
    "registration_errors",
    "error_stats",
    "evaluate_homography",
    "holdout_split",
    "view_rms",
    "coverage",
    "RigResult",
    "camera_evidence",
    "calibrate_rig",
    "resize_sweep",
    "format_sweep",
    "format_summary",
]

# The paper's RGB resize sweep (Figure 7): 90 % down to 10 % in 5 % steps.
PAPER_SWEEP_SCALES = tuple(round(0.90 - 0.05 * i, 2) for i in range(17))


class PairingError(ValueError):
    """The two cameras' images cannot be paired (bad manifest, missing folder). Names the file."""


# =============================================================================================
# 1. Pairing
# =============================================================================================
_DJI = re.compile(r"^(DJI_\d+_\d+)_([TWVZ])$", re.IGNORECASE)
# Trailing camera tokens people add to otherwise equal names: "0001_rgb.jpg" / "0001_ir.png".
_RGB_TOKENS = ("rgb", "vis", "visible", "color", "colour", "wide", "w", "v")
_THERMAL_TOKENS = ("thermal", "ir", "lwir", "tir", "t")
_TOKEN = re.compile(r"^(?P<key>.+?)[_\-.](?P<token>[a-z]+)$", re.IGNORECASE)


@dataclass(frozen=True)
class ImagePair:
    """One RGB image and the thermal image taken at the same moment."""

    name: str  # the capture's name: shared stem, DJI capture id, or the manifest's name column
    rgb: Path
    thermal: Path


@dataclass
class PairingResult:
    """Pairs found, and every file that found no partner (with the reason in ``notes``)."""

    pairs: list[ImagePair]
    unpaired_rgb: list[Path] = field(default_factory=list)
    unpaired_thermal: list[Path] = field(default_factory=list)
    method: str = "stem"  # "stem", "dji", "manifest" or "stem+dji"
    notes: dict[Path, str] = field(default_factory=dict)
    unknown: list[Path] = field(default_factory=list)  # one shared folder: the camera is not in the name

    def __len__(self) -> int:
        return len(self.pairs)

    @property
    def unpaired(self) -> list[Path]:
        return [*self.unpaired_rgb, *self.unpaired_thermal, *self.unknown]

    def describe_unpaired(self, limit: int = 10) -> str:
        """Plain-words list of the files that were not paired (empty string when all were)."""
        lines = []
        for label, files in (("RGB", self.unpaired_rgb), ("thermal", self.unpaired_thermal),
                             ("unknown-camera", self.unknown)):
            if not files:
                continue
            lines.append(f"{len(files)} {label} file(s) without a partner:")
            for p in files[:limit]:
                why = self.notes.get(p)
                lines.append(f"  {p}" + (f" ({why})" if why else ""))
            if len(files) > limit:
                lines.append(f"  ... and {len(files) - limit} more")
        return "\n".join(lines)


def _list_images(folder: Path) -> list[Path]:
    if not folder.is_dir():
        raise PairingError(f"{folder}: no such folder")
    return sorted(p for p in folder.iterdir()
                  if p.is_file() and not p.name.startswith(".") and p.suffix.lower() in IMAGE_SUFFIXES)


def _capture_key(path: Path) -> tuple[str, str | None, str | None]:
    """(capture key, camera hint "rgb"/"thermal"/None, DJI camera letter or None) from a file name."""
    stem = path.stem
    m = _DJI.match(stem)
    if m:
        letter = m.group(2).upper()
        return m.group(1).upper(), ("thermal" if letter == "T" else "rgb"), letter
    m = _TOKEN.match(stem)
    if m:
        tok = m.group("token").lower()
        if tok in _THERMAL_TOKENS:
            return m.group("key").casefold(), "thermal", None
        if tok in _RGB_TOKENS:
            return m.group("key").casefold(), "rgb", None
    return stem.casefold(), None, None


def _group(files: list[Path], camera: str, rgb_suffixes: Sequence[str], notes: dict[Path, str],
           unpaired: list[Path], names: dict[str, str]) -> dict[str, Path]:
    """Capture key -> file for one camera; duplicates resolved by DJI preference or listed as unpaired."""
    other = "thermal" if camera == "rgb" else "rgb"
    by_key: dict[str, list[tuple[Path, str | None]]] = {}
    for p in files:
        key, hint, letter = _capture_key(p)
        if hint == other and letter is not None:
            unpaired.append(p)
            notes[p] = f"a {other} image by its DJI name (_{letter}) in the {camera} folder"
            continue
        by_key.setdefault(key, []).append((p, letter))
        names.setdefault(key, p.stem if letter is None else _DJI.match(p.stem).group(1))  # type: ignore[union-attr]
    out: dict[str, Path] = {}
    prefer = [s.upper() for s in rgb_suffixes]
    for key, items in by_key.items():
        if len(items) == 1:
            out[key] = items[0][0]
            continue
        letters = [it[1] for it in items]
        if camera == "rgb" and all(lt is not None for lt in letters):
            ranked = sorted(items, key=lambda it: prefer.index(it[1]) if it[1] in prefer else len(prefer))
            if ranked[0][1] in prefer:
                out[key] = ranked[0][0]
                for p, lt in ranked[1:]:
                    unpaired.append(p)
                    notes[p] = f"another camera (_{lt}) of capture {names[key]}; using _{ranked[0][1]}"
                continue
        for p, _ in items:
            unpaired.append(p)
            notes[p] = f"{len(items)} {camera} files share the capture name {names[key]!r}: " + ", ".join(
                q.name for q, _ in items)
    return out


def read_manifest(path: str | Path, rgb_dir: str | Path | None = None,
                  thermal_dir: str | Path | None = None) -> list[ImagePair]:
    """Read a pairing manifest: CSV with columns ``rgb,thermal[,name]`` (header optional).

    Relative paths are looked up in ``rgb_dir`` / ``thermal_dir`` first, then next to the manifest.
    Blank lines and lines starting with ``#`` are skipped.

    Raises:
        PairingError: naming the manifest and line for a missing file, a short row or a file used twice.
    """
    mpath = Path(path)
    try:
        text = mpath.read_text()
    except OSError as e:
        raise PairingError(f"{mpath}: cannot read manifest ({e.strerror or e})") from None
    rows = [(i + 1, r) for i, r in enumerate(csv.reader(text.splitlines()))
            if r and any(c.strip() for c in r) and not r[0].lstrip().startswith("#")]
    if not rows:
        raise PairingError(f"{mpath}: manifest has no rows")
    cols = {"rgb": 0, "thermal": 1, "name": 2}
    head = [c.strip().lower() for c in rows[0][1]]
    if "rgb" in head and "thermal" in head:
        cols = {k: head.index(k) for k in ("rgb", "thermal", "name") if k in head}
        rows = rows[1:]

    def resolve(cell: str, base: str | Path | None, line: int, what: str) -> Path:
        p = Path(cell.strip()).expanduser()
        candidates = [p] if p.is_absolute() else [*([Path(base) / p] if base is not None else []), mpath.parent / p]
        for c in candidates:
            if c.is_file():
                return c
        raise PairingError(f"{mpath}:{line}: {what} image {cell.strip()!r} not found "
                           f"(looked in {', '.join(str(c.parent) for c in candidates)})")

    pairs: list[ImagePair] = []
    seen: dict[Path, int] = {}
    for line, r in rows:
        if len(r) <= max(cols["rgb"], cols["thermal"]):
            raise PairingError(f"{mpath}:{line}: expected columns rgb,thermal[,name], got {r}")
        rgb = resolve(r[cols["rgb"]], rgb_dir, line, "RGB")
        th = resolve(r[cols["thermal"]], thermal_dir, line, "thermal")
        for p in (rgb, th):
            rp = p.resolve()
            if rp in seen:
                raise PairingError(f"{mpath}:{line}: {p} is already paired on line {seen[rp]}")
            seen[rp] = line
        name = r[cols["name"]].strip() if "name" in cols and len(r) > cols["name"] and r[cols["name"]].strip() \
            else rgb.stem
        pairs.append(ImagePair(name, rgb, th))
    return pairs


def pair_images(rgb_dir: str | Path | None, thermal_dir: str | Path | None = None,
                manifest: str | Path | None = None, *,
                rgb_suffixes: Sequence[str] = ("W", "V", "Z")) -> PairingResult:
    """Pair RGB and thermal images taken at the same moment.

    Args:
        rgb_dir: folder of RGB images (``None`` with a manifest that lists absolute paths).
        thermal_dir: folder of thermal images; ``None`` or the same folder as ``rgb_dir`` when both
            cameras write into one folder (DJI), in which case the camera comes from the name
            (``_T`` = thermal; ``_W``/``_V``/``_Z``, or a ``_rgb``/``_thermal``-style suffix).
        manifest: CSV ``rgb,thermal[,name]``: explicit pairs; files in the folders it does not
            mention are listed as unpaired.
        rgb_suffixes: DJI visible cameras in order of preference when one capture has several
            (``_W`` wide before ``_Z`` zoom); the others are listed as unpaired with the reason.

    Pairing by name: a DJI file pairs by its capture id ``DJI_<timestamp>_<index>``; any other file by
    its stem (case-insensitive), ignoring a trailing camera word such as ``_rgb``/``_thermal``/``_ir``.

    Returns:
        ``PairingResult(pairs, unpaired_rgb, unpaired_thermal)`` with pairs sorted by name.

    Example:
        >>> res = pair_images("flight/rgb", "flight/thermal")  # doctest: +SKIP
        >>> print(res.describe_unpaired())  # doctest: +SKIP
    """
    rgb_dir = Path(rgb_dir) if rgb_dir is not None else None
    thermal_dir = Path(thermal_dir) if thermal_dir is not None else None
    notes: dict[Path, str] = {}
    if manifest is not None:
        pairs = read_manifest(manifest, rgb_dir, thermal_dir)
        used = {p.resolve() for pr in pairs for p in (pr.rgb, pr.thermal)}
        un_rgb = [p for p in (_list_images(rgb_dir) if rgb_dir else []) if p.resolve() not in used]
        un_th = [] if thermal_dir is None or (rgb_dir and thermal_dir.resolve() == rgb_dir.resolve()) else \
            [p for p in _list_images(thermal_dir) if p.resolve() not in used]
        for p in (*un_rgb, *un_th):
            notes[p] = f"not in the manifest {manifest}"
        return PairingResult(pairs, un_rgb, un_th, "manifest", notes)
    if rgb_dir is None:
        raise PairingError("pair_images needs rgb_dir (or a manifest)")

    unknown: list[Path] = []
    if thermal_dir is None or thermal_dir.resolve() == rgb_dir.resolve():
        rgb_files, th_files = [], []
        for p in _list_images(rgb_dir):
            hint = _capture_key(p)[1]
            if hint == "rgb":
                rgb_files.append(p)
            elif hint == "thermal":
                th_files.append(p)
            else:
                unknown.append(p)
                notes[p] = "one folder holds both cameras, and the name does not say which camera took it"
    else:
        rgb_files, th_files = _list_images(rgb_dir), _list_images(thermal_dir)
    un_rgb: list[Path] = []
    un_th: list[Path] = []
    names: dict[str, str] = {}
    by_rgb = _group(rgb_files, "rgb", rgb_suffixes, notes, un_rgb, names)
    by_th = _group(th_files, "thermal", rgb_suffixes, notes, un_th, names)
    pairs = [ImagePair(names[k], by_rgb[k], by_th[k]) for k in sorted(set(by_rgb) & set(by_th))]
    for k in sorted(set(by_rgb) - set(by_th)):
        un_rgb.append(by_rgb[k])
        notes[by_rgb[k]] = "no thermal image with the same capture name"
    for k in sorted(set(by_th) - set(by_rgb)):
        un_th.append(by_th[k])
        notes[by_th[k]] = "no RGB image with the same capture name"
    dji = sum(1 for pr in pairs if _DJI.match(pr.rgb.stem))
    method = "dji" if pairs and dji == len(pairs) else ("stem+dji" if dji else "stem")
    pairs.sort(key=lambda pr: pr.name)
    return PairingResult(pairs, sorted(un_rgb), sorted(un_th), method, notes, unknown)


# =============================================================================================
# 2. Correspondences
# =============================================================================================
@dataclass
class PairPoints:
    """One image pair's common keypoints (S_RGB ∩ S_Th) in both cameras.

    ``rgb_px`` / ``thermal_px`` are the detected (distorted) pixels, ``rgb_und`` / ``thermal_und`` the same
    points undistorted with each camera's own model (same camera matrix). ``rgb_all`` /
    ``thermal_all`` keep every keypoint each camera saw in this pair, ``(keys (K,), px (K, 2))``: the
    pose solver uses all of them, the homographies only the common ones.
    """

    name: str
    keys: np.ndarray  # (M,)
    rgb_px: np.ndarray  # (M, 2)
    thermal_px: np.ndarray  # (M, 2)
    rgb_und: np.ndarray  # (M, 2)
    thermal_und: np.ndarray  # (M, 2)
    rgb_all: tuple[np.ndarray, np.ndarray] | None = None
    thermal_all: tuple[np.ndarray, np.ndarray] | None = None
    rgb_path: str | None = None
    thermal_path: str | None = None

    def __len__(self) -> int:
        return int(len(self.keys))


def match_keypoints(keys_rgb: np.ndarray, uv_rgb: np.ndarray, keys_thermal: np.ndarray, uv_thermal: np.ndarray,
                    rgb: CameraModel, thermal: CameraModel, name: str = "",
                    rgb_path: str | None = None, thermal_path: str | None = None) -> PairPoints:
    """Intersect two cameras' keypoints by key and undistort each side with its own model.

    Args:
        keys_rgb: (K1,) int keys; uv_rgb: (K1, 2) detected RGB pixels. Same for thermal (K2,).
        rgb, thermal: the cameras' models (``CameraModel.undistort_points``).

    Returns:
        PairPoints with the M common keys in ascending order.
    """
    kr = np.asarray(keys_rgb, dtype=np.int64).reshape(-1)
    kt = np.asarray(keys_thermal, dtype=np.int64).reshape(-1)
    ur = np.asarray(uv_rgb, dtype=np.float64).reshape(-1, 2)
    ut = np.asarray(uv_thermal, dtype=np.float64).reshape(-1, 2)
    if len(kr) != len(ur) or len(kt) != len(ut):
        raise ValueError(f"{name or 'pair'}: keys and pixels differ in length")
    common, ir, it = np.intersect1d(kr, kt, assume_unique=False, return_indices=True)
    pr, pt = ur[ir], ut[it]
    return PairPoints(name, common, pr, pt, rgb.undistort_points(pr), thermal.undistort_points(pt),
                      (kr, ur), (kt, ut), rgb_path, thermal_path)


def pair_points(det_rgb: Any, det_thermal: Any, rgb: CameraModel, thermal: CameraModel, name: str | None = None,
                include_centres: bool = True) -> PairPoints:
    """Common keypoints of two ``rgbt.detect.Detections`` (one per camera) of the same moment."""
    kr, ur = det_rgb.keypoints(include_centres=include_centres)
    kt, ut = det_thermal.keypoints(include_centres=include_centres)
    rp, tp = getattr(det_rgb, "path", None), getattr(det_thermal, "path", None)
    if name is None:
        name = Path(rp).stem if rp else ""
    return match_keypoints(kr, ur, kt, ut, rgb, thermal, name, rp and str(rp), tp and str(tp))


# =============================================================================================
# 3. The paper's homography (section 4.2, eqs 7-18)
# =============================================================================================
def hartley_normalization(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Centring ``T`` and scaling ``S`` of eqs 7–8 for points (N, 2): ``S @ T`` maps them to zero mean
    and mean distance 1 from the origin.

    The paper says "reduce the average distance from the origin of all centralized points to 1", so
    the scale is ``1 / mean distance`` (Hartley's textbook variant uses √2); isotropic, so
    ``S = diag(s, s, 1)``.
    """
    p = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    if len(p) < 2:
        raise ValueError("normalization needs at least two points")
    c = p.mean(axis=0)
    d = float(np.mean(np.linalg.norm(p - c, axis=1)))
    if d <= 0:
        raise ValueError("normalization needs points that are not all equal")
    T = np.array([[1.0, 0.0, -c[0]], [0.0, 1.0, -c[1]], [0.0, 0.0, 1.0]])
    S = np.diag([1.0 / d, 1.0 / d, 1.0])
    return T, S


def _apply(M: np.ndarray, p: np.ndarray) -> np.ndarray:
    """Apply a 3×3 projective matrix to points (N, 2)."""
    q = np.asarray(p, dtype=np.float64).reshape(-1, 2) @ M[:, :2].T + M[:, 2]
    return q[:, :2] / q[:, 2:3]


def dlt_rows(src: np.ndarray, dst: np.ndarray) -> np.ndarray:
    """The two rows of A (eq. 9) per correspondence ``src -> dst``, (2N, 9), for ``A h = 0``."""
    x, y = src[:, 0], src[:, 1]
    u, v = dst[:, 0], dst[:, 1]
    z, o = np.zeros_like(x), np.ones_like(x)
    r1 = np.stack([-x, -y, -o, z, z, z, u * x, u * y, u], axis=1)
    r2 = np.stack([z, z, z, -x, -y, -o, v * x, v * y, v], axis=1)
    return np.concatenate([r1, r2], axis=0)


def _image_corners(size: tuple[int, int]) -> np.ndarray:
    # Eq. 13 lists (0, 0), (0, H), (W, 0), (W, H): the corners of the image area in the pixel-edge
    # convention of AprilTag libraries (first pixel's centre at (0.5, 0.5)), which the paper used.
    # In OpenCV's convention (first pixel's centre at (0, 0)) the same corners sit half a pixel out.
    w, h = size
    return np.array([[0, 0], [0, h], [w, 0], [w, h]], dtype=np.float64) - 0.5


@dataclass
class PaperHomography:
    """The paper's fit: the normalized homography H̃ shared by all pairs and the general H_G (eq. 18).

    Per pair ``i`` (in ``names`` order): ``T_rgb[i]``, ``S_rgb[i]``, ``T_thermal[i]``, ``S_thermal[i]``
    (eqs 7–8), the pair's own homography ``pair_H[i]`` (eq. 12, used for the paper's "baseline" error of
    eq. 11) and the Hadamard quotient ``S_HMD[i]`` (eq. 14). General matrices: ``T_G_rgb``, ``T_G_thermal``,
    ``S_G_thermal`` (from the image corners, eq. 13), ``S_G_HMD`` (eq. 16) and ``S_G_rgb`` (eq. 17).
    """

    H_G: np.ndarray
    H_tilde: np.ndarray
    names: list[str]
    n_points: int
    pair_H: list[np.ndarray]
    T_rgb: list[np.ndarray]
    S_rgb: list[np.ndarray]
    T_thermal: list[np.ndarray]
    S_thermal: list[np.ndarray]
    S_HMD: list[np.ndarray]
    S_G_HMD: np.ndarray
    T_G_rgb: np.ndarray
    S_G_rgb: np.ndarray
    T_G_thermal: np.ndarray
    S_G_thermal: np.ndarray
    singular_values: np.ndarray

    def homography(self, **extra: Any) -> Homography:
        """H_G as the calibration file's ``homography_paper`` (distance ``None``: it has none)."""
        return Homography(self.H_G, None, extra={
            "method": "paper eq. 18 (Hartley-normalized DLT over all pairs, image-size normalization)",
            "H_tilde": self.H_tilde, "S_G_HMD": self.S_G_HMD, "T_G_rgb": self.T_G_rgb, "S_G_rgb": self.S_G_rgb,
            "T_G_thermal": self.T_G_thermal, "S_G_thermal": self.S_G_thermal,
            "pairs": len(self.names), "points": self.n_points, **extra})


def homography_paper(pairs: Sequence[PairPoints], rgb_size: tuple[int, int],
                     thermal_size: tuple[int, int]) -> PaperHomography:
    """The paper's general RGB→thermal homography H_G, eqs 7–18 of section 4.2, as written.

    Steps and the reading taken where the text leaves room:

    1. Per pair ``i``: ``T_i``, ``S_i`` (eqs 7–8) for the RGB and the thermal points separately
       (:func:`hartley_normalization`: centroid to the origin, mean distance 1).
    2. One A (eq. 9): the DLT rows of every pair's *normalized* points, each pair with its own
       normalization, stacked. ``A = UΣVᵀ`` (eq. 10); the right singular vector of the smallest
       singular value ("the rightmost column of V") reshaped row-major is H̃.
    3. The pair's own homography (eq. 12) ``H_i = T_i^Th⁻¹ S_i^Th⁻¹ H̃ S_i^RGB T_i^RGB`` is kept for the
       paper's baseline error (eq. 11).
    4. General normalization (eq. 13): ``T_G^Th``, ``S_G^Th`` normalize the four thermal image corners;
       ``T_G^RGB`` centres the four RGB image corners ("T_G^RGB can be directly calculated from the size of
       the RGB image"). Corners are the image-area corners: see ``_image_corners`` for the half pixel.
    5. Hadamard quotient (eq. 14) ``S_i^HMD = S_i^RGB ⊘ S_i^Th``. The element-wise quotient of two
       ``diag(s, s, 1)`` matrices has 0/0 off the diagonal; we read those entries as 0 (only the
       diagonal carries scale), so ``S_i^HMD = diag(s_i^RGB / s_i^Th, s_i^RGB / s_i^Th, 1)``.
    6. ``S_G^HMD`` = mean of ``S_i^HMD`` over pairs (eq. 16, unweighted: each pair counts once however
       many points it has), ``S_G^RGB = S_G^HMD ⊙ S_G^Th`` (eq. 17, element-wise product).
    7. ``H_G = T_G^Th⁻¹ S_G^Th⁻¹ H̃ S_G^RGB T_G^RGB`` (eq. 18), scaled so ``H_G[2, 2] = 1``.

    Inputs are undistorted pixels (``PairPoints.rgb_und`` / ``thermal_und``), as in the paper ("images
    were first undistorted"). Because each pair is centred on its own points, H̃ carries no
    translation: H_G maps the RGB image centre to the thermal image centre, and the board's parallax
    (baseline / distance) never enters it.

    Args:
        pairs: image pairs with at least 4 common points each (others are skipped).
        rgb_size, thermal_size: (width, height) of the full-resolution images.

    Returns:
        PaperHomography (``.H_G`` is what the calibration file stores as ``homography_paper``).

    Raises:
        ValueError: fewer than 4 common points overall.
    """
    used = [p for p in pairs if len(p) >= 4]
    if not used:
        raise ValueError("the paper's homography needs at least one pair with 4 or more common points")
    rows, Ts_r, Ss_r, Ts_t, Ss_t, hmd = [], [], [], [], [], []
    for p in used:
        T_r, S_r = hartley_normalization(p.rgb_und)
        T_t, S_t = hartley_normalization(p.thermal_und)
        rows.append(dlt_rows(_apply(S_r @ T_r, p.rgb_und), _apply(S_t @ T_t, p.thermal_und)))
        Ts_r.append(T_r)
        Ss_r.append(S_r)
        Ts_t.append(T_t)
        Ss_t.append(S_t)
        q = np.zeros((3, 3))
        nz = (S_r != 0) & (S_t != 0)
        q[nz] = S_r[nz] / S_t[nz]
        hmd.append(q)
    A = np.concatenate(rows, axis=0)
    _, sv, Vt = np.linalg.svd(A, full_matrices=False)
    H_t = Vt[-1].reshape(3, 3)
    H_t = H_t / H_t[2, 2] if abs(H_t[2, 2]) > 1e-12 else H_t / np.linalg.norm(H_t)
    pair_H = []
    for T_r, S_r, T_t, S_t in zip(Ts_r, Ss_r, Ts_t, Ss_t, strict=True):
        Hi = np.linalg.inv(T_t) @ np.linalg.inv(S_t) @ H_t @ S_r @ T_r
        pair_H.append(Hi / Hi[2, 2])
    T_G_t, S_G_t = hartley_normalization(_image_corners(thermal_size))
    T_G_r, _ = hartley_normalization(_image_corners(rgb_size))
    S_G_hmd = np.mean(hmd, axis=0)
    S_G_r = S_G_hmd * S_G_t
    H_G = np.linalg.inv(T_G_t) @ np.linalg.inv(S_G_t) @ H_t @ S_G_r @ T_G_r
    return PaperHomography(
        H_G=H_G / H_G[2, 2], H_tilde=H_t, names=[p.name for p in used], n_points=int(sum(len(p) for p in used)),
        pair_H=pair_H, T_rgb=Ts_r, S_rgb=Ss_r, T_thermal=Ts_t, S_thermal=Ss_t, S_HMD=hmd, S_G_HMD=S_G_hmd,
        T_G_rgb=T_G_r, S_G_rgb=S_G_r, T_G_thermal=T_G_t, S_G_thermal=S_G_t, singular_values=sv)


# =============================================================================================
# 4. Rig extrinsics
# =============================================================================================
def _rodrigues(r: np.ndarray) -> np.ndarray:
    return cv2.Rodrigues(np.asarray(r, dtype=np.float64).reshape(3, 1))[0]


def _rvec(R: np.ndarray) -> np.ndarray:
    return cv2.Rodrigues(np.asarray(R, dtype=np.float64))[0].reshape(3)


def _reproject(camera: CameraModel, R: np.ndarray, t: np.ndarray, X: np.ndarray) -> np.ndarray:
    return camera.project(X @ R.T + t)


def board_pose(camera: CameraModel, keys: np.ndarray, px: np.ndarray, board: Board
               ) -> tuple[np.ndarray, np.ndarray, float]:
    """Board→camera pose ``(R, t, rms_px)`` from one view's keypoints, intrinsics fixed.

    Planar PnP (IPPE) on points undistorted to normalized coordinates (works for every lens model),
    then Levenberg–Marquardt on the distorted pixel residuals through ``camera.project``.

    Raises:
        ValueError: fewer than 4 points.
    """
    keys = np.asarray(keys, dtype=np.int64).reshape(-1)
    px = np.asarray(px, dtype=np.float64).reshape(-1, 2)
    if len(keys) < 4:
        raise ValueError(f"a board pose needs 4 or more points, got {len(keys)}")
    X = board.keypoint_positions(keys)
    xn = camera.undistort_points(px, to_normalized=True)
    ok, r0, t0 = cv2.solvePnP(X, xn.reshape(-1, 1, 2), np.eye(3), None, flags=cv2.SOLVEPNP_IPPE)
    if not ok:
        ok, r0, t0 = cv2.solvePnP(X, xn.reshape(-1, 1, 2), np.eye(3), None, flags=cv2.SOLVEPNP_ITERATIVE)
    if not ok:
        raise ValueError("PnP failed")

    def res(p: np.ndarray) -> np.ndarray:
        return (_reproject(camera, _rodrigues(p[:3]), p[3:], X) - px).ravel()

    def jac(p: np.ndarray) -> np.ndarray:
        f0 = res(p)
        J = np.empty((len(f0), 6))
        for k in range(6):
            h = 1e-7 * max(1.0, abs(p[k]))
            q = p.copy()
            q[k] += h
            J[:, k] = (res(q) - f0) / h
        return J

    x, r, _ = _huber_lm(res, jac, np.concatenate([r0.ravel(), t0.ravel()]), None)
    return _rodrigues(x[:3]), x[3:].copy(), _rms(r)


def _rms(d: np.ndarray) -> float:
    """Root mean square of 2D residual vectors (N, 2): sqrt(mean(dx² + dy²))."""
    d = np.asarray(d).reshape(-1, 2)
    return float(np.sqrt(np.mean(np.sum(d**2, axis=1)))) if len(d) else float("nan")


@dataclass
class _PairPose:
    name: str
    X_rgb: np.ndarray  # board points seen in RGB (K1, 3)
    px_rgb: np.ndarray
    X_th: np.ndarray
    px_th: np.ndarray
    X_common: np.ndarray  # common points (M, 3), for stereoCalibrate
    common_rgb: np.ndarray
    common_th: np.ndarray
    R_rgb: np.ndarray
    t_rgb: np.ndarray
    R_th: np.ndarray
    t_th: np.ndarray
    rms_rgb: float
    rms_th: float


def _pair_pose(p: PairPoints, rgb: CameraModel, thermal: CameraModel, board: Board) -> _PairPose:
    kr, ur = p.rgb_all if p.rgb_all is not None else (p.keys, p.rgb_px)
    kt, ut = p.thermal_all if p.thermal_all is not None else (p.keys, p.thermal_px)
    R_r, t_r, e_r = board_pose(rgb, kr, ur, board)
    R_t, t_t, e_t = board_pose(thermal, kt, ut, board)
    return _PairPose(p.name, board.keypoint_positions(kr), np.asarray(ur, float), board.keypoint_positions(kt),
                     np.asarray(ut, float), board.keypoint_positions(p.keys), p.rgb_px, p.thermal_px,
                     R_r, t_r, R_t, t_t, e_r, e_t)


def _predict_rms(pp: _PairPose, thermal: CameraModel, R: np.ndarray, t: np.ndarray) -> float:
    """Thermal RMS (px) of this pair's thermal points predicted from its RGB-only board pose and (R, t)."""
    return _rms(_reproject(thermal, R @ pp.R_rgb, R @ pp.t_rgb + t, pp.X_th) - pp.px_th)


@dataclass
class ExtrinsicsResult:
    """Rig pose ``X_thermal = R X_rgb + t`` and the evidence behind it.

    ``candidates[method]`` holds each solver's R, t, its fitted residuals and ``check_rms_px``: thermal RMS
    of the check pairs' points predicted from their RGB-only board pose through (R, t) (the measure the
    ``auto`` choice uses). ``pair_rms_px``: the same prediction error for every pair under the chosen pose;
    ``rejected``: pairs left out as outliers (name -> that error).
    """

    R: np.ndarray
    t: np.ndarray
    method: str
    inliers: list[str]
    rejected: dict[str, float]
    pair_rms_px: dict[str, float]
    candidates: dict[str, dict[str, Any]]
    board_distance_m: dict[str, float]
    skipped: dict[str, str] = field(default_factory=dict)

    def extrinsics(self) -> Extrinsics:
        extra = {"method": self.method, "pairs_used": len(self.inliers), "pairs_rejected": sorted(self.rejected)}
        return Extrinsics(self.R, self.t, extra=extra)


def _stereo_calibrate(poses: Sequence[_PairPose], rgb: CameraModel, thermal: CameraModel,
                      R0: np.ndarray, t0: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
    """``cv2.stereoCalibrate`` with both cameras' intrinsics fixed (None when the models cannot mix)."""
    obj = [pp.X_common.reshape(-1, 1, 3).astype(np.float64) for pp in poses if len(pp.X_common) >= 4]
    p1 = [pp.common_rgb.reshape(-1, 1, 2).astype(np.float64) for pp in poses if len(pp.X_common) >= 4]
    p2 = [pp.common_th.reshape(-1, 1, 2).astype(np.float64) for pp in poses if len(pp.X_common) >= 4]
    if not obj:
        return None
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 200, 1e-12)
    if rgb.model == "fisheye" and thermal.model == "fisheye":
        flags = cv2.fisheye.CALIB_FIX_INTRINSIC
        out = cv2.fisheye.stereoCalibrate(obj, p1, p2, rgb.K.copy(), rgb.dist_coeffs.copy(), thermal.K.copy(),
                                          thermal.dist_coeffs.copy(), rgb.image_size,
                                          R0.copy(), t0.reshape(3, 1).copy(),
                                          flags=flags | cv2.fisheye.CALIB_USE_INTRINSIC_GUESS, criteria=crit)
        R, T = out[5], out[6]
    elif rgb.model != "fisheye" and thermal.model != "fisheye":
        # OpenCV 5 refuses CALIB_USE_EXTRINSIC_GUESS here; it initializes from per-view PnP itself.
        flags = cv2.CALIB_FIX_INTRINSIC
        if len(rgb.dist_coeffs) > 5 or len(thermal.dist_coeffs) > 5:
            flags |= cv2.CALIB_RATIONAL_MODEL
        n = 8 if flags & cv2.CALIB_RATIONAL_MODEL else 5
        d1 = np.zeros(n)
        d1[: min(n, len(rgb.dist_coeffs))] = rgb.dist_coeffs[:n]
        d2 = np.zeros(n)
        d2[: min(n, len(thermal.dist_coeffs))] = thermal.dist_coeffs[:n]
        out = cv2.stereoCalibrate(obj, p1, p2, rgb.K.copy(), d1, thermal.K.copy(), d2, rgb.image_size,
                                  flags=flags, criteria=crit)
        R, T = out[5], out[6]
    else:
        return None
    return np.asarray(R, float), np.asarray(T, float).reshape(3)


def _joint_refine(poses: Sequence[_PairPose], rgb: CameraModel, thermal: CameraModel, R0: np.ndarray,
                  t0: np.ndarray, loss_scale_px: float = 1.0) -> tuple[np.ndarray, np.ndarray, dict[str, Any]]:
    """Joint least squares over R, t and every pair's board→RGB pose, intrinsics fixed.

    Residuals are the distorted-pixel reprojection errors of *all* points each camera saw in each pair
    (not only the common ones), through each camera's own lens model; a Huber loss (scale
    ``loss_scale_px``) keeps single bad points from pulling the pose.
    """
    n = len(poses)
    x0 = [_rvec(R0), t0]
    for pp in poses:
        x0 += [_rvec(pp.R_rgb), pp.t_rgb]
    x0 = np.concatenate(x0)
    sizes = [2 * (len(pp.X_rgb) + len(pp.X_th)) for pp in poses]
    offs = np.concatenate([[0], np.cumsum(sizes)]).astype(int)

    def res(x: np.ndarray) -> np.ndarray:
        R, t = _rodrigues(x[:3]), x[3:6]
        out = []
        for i, pp in enumerate(poses):
            Rb, tb = _rodrigues(x[6 + 6 * i: 9 + 6 * i]), x[9 + 6 * i: 12 + 6 * i]
            out.append((_reproject(rgb, Rb, tb, pp.X_rgb) - pp.px_rgb).ravel())
            out.append((_reproject(thermal, R @ Rb, R @ tb + t, pp.X_th) - pp.px_th).ravel())
        return np.concatenate(out)

    def jac(x: np.ndarray) -> np.ndarray:
        # Forward differences in 12 evaluations: each pair's residuals depend only on its own pose, so
        # parameter k of every pose is perturbed at once; the 6 rig parameters one by one.
        f0 = res(x)
        J = np.zeros((len(f0), len(x)))
        for k in range(6):
            h = 1e-7 * max(1.0, abs(x[k]))
            xk = x.copy()
            xk[k] += h
            J[:, k] = (res(xk) - f0) / h
        for k in range(6):
            cols = 6 + 6 * np.arange(n) + k
            h = 1e-7 * np.maximum(1.0, np.abs(x[cols]))
            xk = x.copy()
            xk[cols] += h
            df = res(xk) - f0
            for i in range(n):
                J[offs[i]: offs[i + 1], cols[i]] = df[offs[i]: offs[i + 1]] / h[i]
        return J

    x, r, nit = _huber_lm(res, jac, x0, loss_scale_px)
    rgb_parts, th_parts = [], []
    for i, pp in enumerate(poses):
        a = int(offs[i])
        rgb_parts.append(r[a: a + 2 * len(pp.X_rgb)])
        th_parts.append(r[a + 2 * len(pp.X_rgb): int(offs[i + 1])])
    info = {"fit_rms_rgb_px": _rms(np.concatenate(rgb_parts)), "fit_rms_thermal_px": _rms(np.concatenate(th_parts)),
            "iterations": nit}
    return _rodrigues(x[:3]), x[3:6].copy(), info


def _huber_lm(res: Callable[[np.ndarray], np.ndarray], jac: Callable[[np.ndarray], np.ndarray], x0: np.ndarray,
              scale: float | None, max_iter: int = 50, tol: float = 1e-10) -> tuple[np.ndarray, np.ndarray, int]:
    """Levenberg–Marquardt on iteratively reweighted (Huber, per 2D point) normal equations.

    ``scale``: Huber threshold in residual units (pixels); ``None`` = plain least squares.

    The problems here are small in parameters (6 + 6 per pair) and tall in residuals, so the normal
    equations (JᵀWJ, a few hundred square) are far cheaper than factorizing the tall Jacobian itself.
    """

    def weights(r: np.ndarray) -> np.ndarray:
        if scale is None:
            return np.ones(len(r))
        e = np.sqrt(np.sum(r.reshape(-1, 2) ** 2, axis=1))
        w = np.where(e <= scale, 1.0, scale / np.maximum(e, 1e-300))
        return np.repeat(w, 2)

    def cost(r: np.ndarray) -> float:
        e2 = np.sum(r.reshape(-1, 2) ** 2, axis=1)
        if scale is None:
            return float(0.5 * np.sum(e2))
        e = np.sqrt(e2)
        return float(np.sum(np.where(e <= scale, 0.5 * e2, scale * (e - 0.5 * scale))))

    x = np.asarray(x0, dtype=np.float64).copy()
    r = res(x)
    c = cost(r)
    lam = 1e-3
    it = 0
    for it in range(1, max_iter + 1):  # noqa: B007 - the count is reported
        J = jac(x)
        w = weights(r)
        A = J.T @ (J * w[:, None])
        g = J.T @ (w * r)
        improved = False
        for _ in range(12):
            step = np.linalg.solve(A + lam * np.diag(np.maximum(np.diag(A), 1e-12)), -g)
            r_new = res(x + step)
            c_new = cost(r_new)
            if c_new < c:
                improved = True
                break
            lam *= 10
        if not improved:
            break
        x = x + step
        done = (c - c_new) <= tol * max(c, 1e-300) or np.linalg.norm(step) <= tol * (np.linalg.norm(x) + tol)
        r, c = r_new, c_new
        lam = max(lam / 10, 1e-12)
        if done:
            break
    return x, r, it


def solve_extrinsics(pairs: Sequence[PairPoints], rgb: CameraModel, thermal: CameraModel, board: Board, *,
                     method: str = "auto", check: Sequence[PairPoints] = (), outlier_px: float = 1.0,
                     progress: bool = False) -> ExtrinsicsResult:
    """Rig pose ``X_thermal = R X_rgb + t`` from board views seen by both cameras, intrinsics fixed.

    1. Every pair's board pose in each camera (:func:`board_pose`) gives one rig pose
       ``R_i = R_th R_rgbᵀ``, ``t_i = t_th - R_i t_rgb``.
    2. Outlier pairs (moved between the two exposures, wrongly paired, a bad detection) are rejected by
       RANSAC over pairs with every pair as a hypothesis: each (R_i, t_i) predicts every pair's thermal
       points from that pair's RGB-only pose; the hypothesis with the least median error wins (LMedS,
       so no threshold has to be guessed up front). After refinement a pair is an inlier when its
       prediction error is at most ``max(outlier_px, 3 × median)``; repeated until the set is stable.
    3. Candidates on the inliers: ``"stereo"`` = ``cv2.stereoCalibrate`` with ``CALIB_FIX_INTRINSIC``
       (common points only; both cameras must be pinhole or both fisheye) and ``"joint"`` = a joint
       Huber least squares over R, t and every board pose using all points of each camera
       (:func:`_joint_refine`). ``method="auto"`` keeps the candidate that predicts unseen pairs better:
       the ``check`` pairs when given, else a k-fold cross-validation over the inlier pairs. The measure
       is the thermal RMS of a pair's points predicted from its RGB-only board pose through (R, t).

    Args:
        pairs: the fit's pairs; ``check``: other pairs used only to choose between candidates.
        outlier_px: floor of the inlier threshold, thermal pixels.

    Raises:
        ValueError: no pair has enough points in both cameras.
    """
    from tqdm import tqdm

    if method not in ("auto", "stereo", "joint"):
        raise ValueError(f"unknown extrinsics method {method!r}; expected auto, stereo or joint")
    poses: list[_PairPose] = []
    skipped: dict[str, str] = {}
    for p in tqdm(pairs, desc="board poses", unit="pair", disable=not progress, leave=False):
        try:
            poses.append(_pair_pose(p, rgb, thermal, board))
        except ValueError as e:
            skipped[p.name] = str(e)
    if not poses:
        raise ValueError("no image pair has 4 or more keypoints in both cameras, so the rig pose cannot be "
                         "solved" + (f" (skipped: {', '.join(sorted(skipped))})" if skipped else ""))
    hyps = [(pp.R_th @ pp.R_rgb.T, pp.t_th - pp.R_th @ pp.R_rgb.T @ pp.t_rgb) for pp in poses]
    E = np.array([[_predict_rms(pp, thermal, R, t) for pp in poses] for R, t in hyps])
    best = int(np.argmin(np.median(E, axis=1)))
    R, t = hyps[best]
    e = E[best]
    inl = e <= max(2 * outlier_px, 3 * float(np.median(e)))
    refined_on = None
    for _ in range(4):
        R, t, info = _joint_refine([pp for pp, k in zip(poses, inl, strict=True) if k], rgb, thermal, R, t)
        refined_on = inl.copy()
        e = np.array([_predict_rms(pp, thermal, R, t) for pp in poses])
        new = e <= max(outlier_px, 3 * float(np.median(e[inl])))
        if np.array_equal(new, inl) or new.sum() < 1:
            break
        inl = new
    used = [pp for pp, k in zip(poses, inl, strict=True) if k]

    def fit(m: str, subset: Sequence[_PairPose]) -> tuple[np.ndarray, np.ndarray, dict[str, Any]] | None:
        if m == "joint":
            return _joint_refine(subset, rgb, thermal, R, t)
        st = _stereo_calibrate(subset, rgb, thermal, R, t)
        return None if st is None else (st[0], st[1], {})

    def predict(Rc: np.ndarray, tc: np.ndarray, judge: Sequence[_PairPose]) -> np.ndarray:
        return np.concatenate([(_reproject(thermal, Rc @ pp.R_rgb, Rc @ pp.t_rgb + tc, pp.X_th) - pp.px_th)
                               for pp in judge])

    check_poses = []
    for p in check:
        try:
            check_poses.append(_pair_pose(p, rgb, thermal, board))
        except ValueError:
            continue
    # Without explicit check pairs, "auto" compares the solvers by k-fold cross-validation over the inlier
    # pairs (each fold predicted by a fit on the others), so no pair scores a fit it took part in.
    folds = [] if check_poses or len(used) < 6 else np.array_split(
        np.random.default_rng(0).permutation(len(used)), min(4, len(used) // 2))
    candidates: dict[str, dict[str, Any]] = {}
    todo = ["stereo", "joint"] if method == "auto" else [method]
    for m in tqdm(todo, desc="rig pose", unit="solver", disable=not progress, leave=False):
        if m == "joint" and refined_on is not None and np.array_equal(refined_on, inl):
            out = (R, t, info)
        else:
            out = fit(m, used)
        if out is None:
            candidates[m] = {"available": False,
                             "why": f"cv2.stereoCalibrate cannot mix {rgb.model} and {thermal.model} models"}
            continue
        Rm, tm, minfo = out
        c: dict[str, Any] = {"available": True, "R": Rm, "t_m": tm, **minfo}
        if check_poses:
            c["check_rms_px"], c["check_on"] = _rms(predict(Rm, tm, check_poses)), "check pairs"
        elif folds and method == "auto":
            res = []
            for f in folds:
                held = set(int(i) for i in f)
                o = fit(m, [pp for i, pp in enumerate(used) if i not in held])
                res.append(predict(o[0], o[1], [used[i] for i in sorted(held)]))  # type: ignore[index]
            c["check_rms_px"], c["check_on"] = _rms(np.concatenate(res)), f"{len(folds)}-fold cross-validation"
        else:
            c["check_rms_px"], c["check_on"] = _rms(predict(Rm, tm, used)), "fitted pairs"
        candidates[m] = c
    avail = {m: c for m, c in candidates.items() if c.get("available")}
    if not avail:
        raise ValueError(f"no extrinsics solver could run: {candidates}")
    chosen = min(avail, key=lambda m: avail[m]["check_rms_px"])
    Rf, tf = avail[chosen]["R"], avail[chosen]["t_m"]
    pair_rms = {pp.name: _predict_rms(pp, thermal, Rf, tf) for pp in poses}
    centre = np.array([*np.asarray(board.size_m) / 2, 0.0])
    dist = {pp.name: float(np.linalg.norm(pp.R_rgb @ centre + pp.t_rgb)) for pp in poses}
    return ExtrinsicsResult(
        R=Rf, t=tf, method=chosen, inliers=[pp.name for pp in used],
        rejected={pp.name: float(ei) for pp, ei, k in zip(poses, e, inl, strict=True) if not k},
        pair_rms_px=pair_rms, candidates=candidates, board_distance_m=dist, skipped=skipped)


# =============================================================================================
# 5. Evaluation
# =============================================================================================
def registration_errors(H: np.ndarray, rgb: CameraModel, thermal: CameraModel, rgb_px: np.ndarray,
                        thermal_px: np.ndarray) -> np.ndarray:
    """End-to-end registration residuals in thermal pixels, (N, 2) = predicted − observed (dx, dy).

    Detected RGB pixel → undistort (RGB model) → H → distort (thermal model) → compare with the detected
    (or true) thermal pixel: what a user sees when the warped RGB is laid over the raw thermal image.
    """
    rgb_px = np.asarray(rgb_px, dtype=np.float64).reshape(-1, 2)
    if len(rgb_px) == 0:
        return np.zeros((0, 2))
    pred = thermal.distort_points(_apply(np.asarray(H, float), rgb.undistort_points(rgb_px)))
    return pred - np.asarray(thermal_px, dtype=np.float64).reshape(-1, 2)


def error_stats(d: np.ndarray) -> dict[str, float]:
    """x, y and total error of residuals (N, 2): RMS, mean (bias), median and max of the length."""
    d = np.asarray(d, dtype=np.float64).reshape(-1, 2)
    if len(d) == 0:
        return {"n_points": 0}
    n = np.linalg.norm(d, axis=1)
    return {"n_points": int(len(d)), "rms_x": float(np.sqrt(np.mean(d[:, 0] ** 2))),
            "rms_y": float(np.sqrt(np.mean(d[:, 1] ** 2))), "rms": _rms(d),
            "mean_x": float(d[:, 0].mean()), "mean_y": float(d[:, 1].mean()),
            "median": float(np.median(n)), "max": float(n.max())}


def evaluate_homography(H: np.ndarray | Callable[[PairPoints], np.ndarray], pairs: Sequence[PairPoints],
                        rgb: CameraModel, thermal: CameraModel, keep_points: bool = True) -> dict[str, Any]:
    """Registration error of one homography (or one per pair, a callable) on pairs: overall and per pair.

    Returns ``{"overall": error_stats, "per_pair": [{"pair", **error_stats}], "dx", "dy", "pair_index"}``
    (the point arrays only with ``keep_points``; rounded to 1e-4 px for the calibration file).
    """
    per, ds, idx = [], [], []
    for i, p in enumerate(pairs):
        Hp = H(p) if callable(H) else H
        d = registration_errors(Hp, rgb, thermal, p.rgb_px, p.thermal_px)
        per.append({"pair": p.name, **error_stats(d)})
        ds.append(d)
        idx.append(np.full(len(d), i))
    d = np.concatenate(ds) if ds else np.zeros((0, 2))
    out: dict[str, Any] = {"overall": error_stats(d), "per_pair": per}
    if keep_points:
        out["dx"] = np.round(d[:, 0], 4).tolist()
        out["dy"] = np.round(d[:, 1], 4).tolist()
        out["pair_index"] = np.concatenate(idx).astype(int).tolist() if idx else []
    return out


def holdout_split(names: Sequence[str], fraction: float, seed: int = 0,
                  min_fit: int = 3) -> tuple[list[int], list[int]]:
    """Indices (fit, held-out): a seeded random ``fraction`` of the pairs is held out, keeping ``min_fit``.

    ``fraction=0`` (or too few pairs) holds nothing out: the evaluation then runs on the fitted pairs.
    """
    n = len(names)
    if not 0 <= fraction < 1:
        raise ValueError(f"holdout fraction must be in [0, 1), got {fraction}")
    k = int(round(fraction * n))
    k = max(0, min(k, n - min_fit))
    if fraction > 0 and k == 0 and n > min_fit:
        k = 1
    order = np.random.default_rng(seed).permutation(n)
    held = sorted(int(i) for i in order[:k])
    fit = sorted(int(i) for i in order[k:])
    return fit, held


def view_rms(camera: CameraModel, keys: np.ndarray, px: np.ndarray, board: Board) -> float:
    """One view's reprojection RMS (px) with the camera's intrinsics fixed and its board pose refitted."""
    return board_pose(camera, keys, px, board)[2]


def coverage(points: np.ndarray, image_size: tuple[int, int], grid: tuple[int, int] = (8, 6)) -> dict[str, Any]:
    """How much of the image the detected points cover: the fraction of ``grid`` cells (cols, rows) hit.

    Also returns the per-cell counts (rows × cols), for the report's coverage plot.
    """
    p = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    w, h = image_size
    gx, gy = grid
    counts = np.zeros((gy, gx), dtype=int)
    if len(p):
        cx = np.clip(((p[:, 0] + 0.5) / w * gx).astype(int), 0, gx - 1)
        cy = np.clip(((p[:, 1] + 0.5) / h * gy).astype(int), 0, gy - 1)
        np.add.at(counts, (cy, cx), 1)
    return {"grid": [gx, gy], "fraction": float((counts > 0).mean()), "counts": counts.tolist()}


# =============================================================================================
# 6. Everything together
# =============================================================================================
@dataclass
class RigResult:
    """What :func:`calibrate_rig` found: the calibration plus the intermediate results."""

    calibration: RigCalibration
    extrinsics: ExtrinsicsResult
    paper: PaperHomography
    fit_pairs: list[str]
    heldout_pairs: list[str]

    def summary(self) -> str:
        return format_summary(self.calibration)


def _thin(points: np.ndarray, max_points: int, seed: int = 0) -> np.ndarray:
    if len(points) <= max_points:
        return points
    idx = np.sort(np.random.default_rng(seed).choice(len(points), max_points, replace=False))
    return points[idx]


def camera_evidence(camera: CameraModel, views: Sequence[tuple[str, np.ndarray, np.ndarray]], board: Board,
                    max_points: int = 6000) -> dict[str, Any]:
    """Per-view RMS and image coverage of one camera's views ``(name, keys, px)`` for the report."""
    per_view, pts = [], []
    for name, keys, px in views:
        if len(keys) < 4:
            per_view.append({"view": name, "n_points": int(len(keys)), "rms_px": None})
            continue
        try:
            r = view_rms(camera, keys, px, board)
        except ValueError:
            r = None
        per_view.append({"view": name, "n_points": int(len(keys)), "rms_px": r})
        pts.append(np.asarray(px, float).reshape(-1, 2))
    allp = np.concatenate(pts) if pts else np.zeros((0, 2))
    cov = coverage(allp, camera.image_size)
    cov["points"] = np.round(_thin(allp, max_points), 1).tolist()
    return {"per_view": per_view, "coverage": cov}


def calibrate_rig(pairs: Sequence[PairPoints], rgb: CameraModel, thermal: CameraModel, board: Board, *,
                  distance_m: float | None = None, holdout: float = 0.25, seed: int = 0, method: str = "auto",
                  outlier_px: float = 1.0, rgb_views: Sequence[tuple[str, np.ndarray, np.ndarray]] = (),
                  thermal_views: Sequence[tuple[str, np.ndarray, np.ndarray]] = (),
                  checks: Sequence[PairPoints] = (), progress: bool = False) -> RigResult:
    """Solve the rig from matched pairs and measure it on held-out pairs.

    Args:
        pairs: every usable image pair (:func:`pair_points`); a seeded ``holdout`` fraction is kept out
            of all fitting and used only for evaluation (and to choose the extrinsics solver).
        rgb, thermal: the cameras (intrinsics are not changed).
        distance_m: working distance of the default homography ``H(d)`` (None = infinity).
        rgb_views, thermal_views: every view of each camera ``(name, keys, px)`` (paired or not) for the
            per-view RMS and coverage evidence in the report.
        checks: optional far-scene pairs (e.g. facades) to evaluate every homography on.

    Returns:
        RigResult; ``.calibration.errors`` holds everything the report plots.
    """
    pairs = [p for p in pairs if len(p) >= 4]
    if not pairs:
        raise ValueError("no image pair has 4 or more keypoints seen by both cameras")
    fit_i, held_i = holdout_split([p.name for p in pairs], holdout, seed)
    fit = [pairs[i] for i in fit_i]
    held = [pairs[i] for i in held_i]
    # The held-out pairs stay out of every choice too: "auto" picks its solver by cross-validation.
    ext = solve_extrinsics(fit, rgb, thermal, board, method=method, outlier_px=outlier_px, progress=progress)
    inl = set(ext.inliers)
    paper = homography_paper([p for p in fit if p.name in inl], rgb.image_size, thermal.image_size)
    H = homography_from_extrinsics(rgb.K, thermal.K, ext.R, ext.t, distance_m)
    evaluated = held or fit
    on = "held-out pairs" if held else "fitted pairs (no pairs held out)"

    # Each evaluated pair's board pose from its RGB view alone: the board's own plane and distance.
    centre = np.array([*np.asarray(board.size_m) / 2, 0.0])
    rgb_pose: dict[str, tuple[np.ndarray, np.ndarray]] = {}
    pair_distance: dict[str, float] = {}
    for p in [*fit, *held]:
        kr, ur = p.rgb_all if p.rgb_all is not None else (p.keys, p.rgb_px)
        try:
            R_b, t_b, _ = board_pose(rgb, kr, ur, board)
        except ValueError:
            continue
        rgb_pose[p.name] = (R_b, t_b)
        pair_distance[p.name] = float(np.linalg.norm(R_b @ centre + t_b))

    def board_plane_H(p: PairPoints) -> np.ndarray:
        R_b, t_b = rgb_pose[p.name]
        n = R_b[:, 2]
        d = float(n @ t_b)
        M = ext.R + np.outer(ext.t, n) / d
        Hb = thermal.K @ M @ np.linalg.inv(rgb.K)
        return Hb / Hb[2, 2]

    pair_H = dict(zip(paper.names, paper.pair_H, strict=True))
    registration = {
        "homography": {"distance_m": distance_m, **evaluate_homography(H, evaluated, rgb, thermal)},
        "homography_paper": evaluate_homography(paper.H_G, evaluated, rgb, thermal),
        "board_plane": evaluate_homography(board_plane_H, [p for p in evaluated if p.name in rgb_pose], rgb,
                                           thermal),
    }
    # The paper's own "baseline" error (eq. 11): each fitted pair through its own normalization.
    baseline = evaluate_homography(lambda p: pair_H[p.name], [p for p in fit if p.name in pair_H], rgb, thermal,
                                   keep_points=False)
    dists = np.array([pair_distance[n] for n in ext.inliers if n in pair_distance])
    errors: dict[str, Any] = {
        "evaluated_on": on,
        "holdout": {"fraction": holdout, "seed": seed, "fit_pairs": [p.name for p in fit],
                    "heldout_pairs": [p.name for p in held]},
        "registration": registration,
        "paper_baseline_fitted_pairs": baseline["overall"],
        "extrinsics": {
            "method": ext.method, "inlier_pairs": ext.inliers, "rejected_pairs": ext.rejected,
            "skipped_pairs": ext.skipped, "pair_rms_px": ext.pair_rms_px,
            "candidates": {m: {k: v for k, v in c.items()} for m, c in ext.candidates.items()},
        },
        "board_distance_m": {"median": float(np.median(dists)), "min": float(dists.min()),
                             "max": float(dists.max())} if len(dists) else {},
        "pair_distance_m": pair_distance,
    }
    if checks:
        errors["checks"] = {
            "pairs": [p.name for p in checks],
            "homography": evaluate_homography(H, checks, rgb, thermal),
            "homography_paper": evaluate_homography(paper.H_G, checks, rgb, thermal),
        }
    if rgb_views:
        errors["rgb"] = camera_evidence(rgb, rgb_views, board)
    if thermal_views:
        errors["thermal"] = camera_evidence(thermal, thermal_views, board)
    calib = RigCalibration(
        rgb=rgb, thermal=thermal, extrinsics=ext.extrinsics(),
        homography=Homography(H, distance_m, extra={"method": "extrinsics: K_t (R + t n^T / d) K_rgb^-1"}),
        homography_paper=paper.homography(), errors=errors, board=board.to_dict())
    # The report's overlay: a far check scene through the default homography when there is one, else a
    # held-out board through its own plane (a near board through H(working distance) shows parallax).
    if checks:
        c = checks[0]
        calib.extra["sample_pair"] = {"name": c.name, "rgb": c.rgb_path, "thermal": c.thermal_path, "kind": "check"}
    else:
        sample = held[0] if held else fit[0]
        calib.extra["sample_pair"] = {"name": sample.name, "rgb": sample.rgb_path, "thermal": sample.thermal_path,
                                      "kind": "board"}
        if sample.name in rgb_pose:
            R_b, t_b = rgb_pose[sample.name]
            calib.extra["sample_pair"].update(plane_normal=R_b[:, 2].tolist(),
                                              plane_distance_m=float(R_b[:, 2] @ t_b))
    return RigResult(calib, ext, paper, [p.name for p in fit], [p.name for p in held])


def resize_sweep(pairs: Sequence[ImagePair], rgb: CameraModel, thermal: CameraModel,
                 thermal_points: dict[str, tuple[np.ndarray, np.ndarray]],
                 detect_rgb: Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]], *,
                 scales: Sequence[float] = PAPER_SWEEP_SCALES, heldout: Sequence[str] = (),
                 progress: bool = False) -> list[dict[str, Any]]:
    """The paper's RGB resize sweep (Figure 7): detect the RGB images at each scale, fit the paper's method.

    For every scale each RGB image is shrunk (``cv2.INTER_AREA``), ``detect_rgb(image) -> (keys, px)``
    runs on it, and the pixels are mapped back to the full-resolution frame
    (``u_full = (u + 0.5) / scale - 0.5``) so the homography keeps the calibration file's coordinates.
    The thermal side (``thermal_points[pair.name] = (keys, px)``) is fixed.

    Returns one row per scale: ``scale``, ``rgb_size``, ``pairs`` (with ≥ 4 common points), ``points``
    (common points found, the paper's count), ``baseline`` (eq. 11: each fitted pair through its own
    normalization) and ``general`` (H_G, eq. 18, on the ``heldout`` pairs, or on the fitted ones when
    none are held out). A detector error on one image at one scale is recorded in
    ``detection_failed`` instead of ending the sweep.
    """
    from tqdm import tqdm

    from rgbt.io import read_image

    W, H = rgb.image_size
    found: dict[float, list[tuple[ImagePair, np.ndarray, np.ndarray]]] = {s: [] for s in scales}
    failed: dict[float, list[str]] = {s: [] for s in scales}
    for pr in tqdm(pairs, desc="resize sweep", unit="pair", disable=not progress):
        if pr.name not in thermal_points:
            continue
        img = read_image(pr.rgb, color=True)
        if (img.shape[1], img.shape[0]) != (W, H):
            raise ValueError(f"{pr.rgb}: image is {img.shape[1]}x{img.shape[0]}, the RGB camera is {W}x{H}")
        for s in scales:
            size = (max(1, round(W * s)), max(1, round(H * s)))
            small = cv2.resize(img, size, interpolation=cv2.INTER_AREA)
            try:
                keys, px = detect_rgb(small)
            except (cv2.error, ValueError) as e:  # one bad scale must not end a long sweep
                failed[s].append(f"{pr.rgb.name}: {str(e).strip().splitlines()[-1]}")
                continue
            px = np.asarray(px, dtype=np.float64).reshape(-1, 2)
            full = (px + 0.5) * np.array([W / size[0], H / size[1]]) - 0.5
            found[s].append((pr, np.asarray(keys, dtype=np.int64), full))
    held = set(heldout)
    rows = []
    for s in scales:
        pts = []
        for pr, keys, px in found[s]:
            kt, ut = thermal_points[pr.name]
            pts.append(match_keypoints(keys, px, kt, ut, rgb, thermal, pr.name, str(pr.rgb), str(pr.thermal)))
        fit = [p for p in pts if p.name not in held and len(p) >= 4]
        test = [p for p in pts if p.name in held and len(p) >= 4] or fit
        row: dict[str, Any] = {"scale": s, "rgb_size": [max(1, round(W * s)), max(1, round(H * s))],
                               "pairs": len(fit), "points": int(sum(len(p) for p in fit))}
        if failed[s]:
            row["detection_failed"] = failed[s]
        if fit:
            ph = homography_paper(fit, rgb.image_size, thermal.image_size)
            pair_H = dict(zip(ph.names, ph.pair_H, strict=True))
            row["baseline"] = evaluate_homography(lambda p, m=pair_H: m[p.name], fit, rgb, thermal,
                                                  keep_points=False)["overall"]
            row["general"] = evaluate_homography(ph.H_G, test, rgb, thermal, keep_points=False)["overall"]
            row["general_on"] = "held-out pairs" if test is not fit else "fitted pairs"
        rows.append(row)
    return rows


def format_sweep(rows: Sequence[dict[str, Any]]) -> str:
    """The sweep as a table: scale, points found, baseline (eq. 11) and general (eq. 18) RMS."""
    lines = ["paper's RGB resize sweep (thermal px):",
             f"  {'scale':>5} {'RGB size':>11} {'pairs':>5} {'points':>7} {'eq11 x':>7} {'eq11 y':>7} "
             f"{'eq11':>7} {'H_G x':>7} {'H_G y':>7} {'H_G':>7}"]
    for r in rows:
        size = f"{r['rgb_size'][0]}x{r['rgb_size'][1]}"
        b, g = r.get("baseline") or {}, r.get("general") or {}
        if b.get("n_points"):
            lines.append(f"  {r['scale']:>5.2f} {size:>11} {r['pairs']:>5d} {r['points']:>7d} {b['rms_x']:>7.3f} "
                         f"{b['rms_y']:>7.3f} {b['rms']:>7.3f} {g['rms_x']:>7.3f} {g['rms_y']:>7.3f} {g['rms']:>7.3f}")
        else:
            lines.append(f"  {r['scale']:>5.2f} {size:>11} {r['pairs']:>5d} {r['points']:>7d}   (too few points)")
    return "\n".join(lines)


def format_summary(calib: RigCalibration) -> str:
    """The table printed at the end of ``rgbt calibrate``: x, y and total error per homography."""
    err = calib.errors or {}
    lines = []
    if calib.extrinsics is not None:
        e = calib.extrinsics
        ang = math.degrees(math.acos(max(-1.0, min(1.0, (np.trace(e.R) - 1) / 2))))
        lines.append(f"rig: baseline {e.baseline_m * 1000:.1f} mm, rotation {ang:.3f} deg, "
                     f"t = [{', '.join(f'{v * 1000:.1f}' for v in e.t_m)}] mm "
                     f"({(err.get('extrinsics') or {}).get('method', '?')})")
    bd = err.get("board_distance_m") or {}
    if bd:
        lines.append(f"board distance: {bd['min']:.2f}-{bd['max']:.2f} m (median {bd['median']:.2f} m)")

    def table(title: str, rows: list[tuple[str, dict[str, Any]]]) -> None:
        lines.append(title)
        lines.append(f"  {'homography':<34} {'points':>7} {'rms x':>7} {'rms y':>7} {'rms':>7} {'max':>7}")
        for label, r in rows:
            o = r.get("overall", r)
            if not o.get("n_points"):
                continue
            lines.append(f"  {label:<34} {o['n_points']:>7d} {o['rms_x']:>7.3f} {o['rms_y']:>7.3f} "
                         f"{o['rms']:>7.3f} {o['max']:>7.3f}")

    reg = err.get("registration") or {}
    if reg:
        d = calib.homography.distance_m if calib.homography else None
        dtxt = "infinity" if d is None else f"{d:g} m"
        table(f"registration error on {err.get('evaluated_on', 'pairs')} (thermal px, board scenes):", [
            (f"homography (extrinsics, d = {dtxt})", reg.get("homography", {})),
            ("homography_paper (paper eq. 18)", reg.get("homography_paper", {})),
            ("extrinsics, each board's own plane", reg.get("board_plane", {})),
        ])
    chk = err.get("checks")
    if chk:
        table(f"registration error on {len(chk['pairs'])} check scene(s):", [
            ("homography (extrinsics)", chk["homography"]), ("homography_paper (paper eq. 18)",
                                                             chk["homography_paper"])])
    return "\n".join(lines)
