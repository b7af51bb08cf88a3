"""The calibration file: camera models, rig extrinsics, homographies; JSON load/save (``rgbt.calibration/1``).

Coordinates: pixels follow OpenCV's convention (centre of the top-left pixel is (0, 0)). ``homography.H``
maps *undistorted full-resolution RGB pixels* to *undistorted thermal pixels*; both undistorted frames
keep their camera's own camera matrix. Extrinsics: ``X_thermal = R @ X_rgb + t``.

Loading is strict (every failure a ``CalibrationError`` naming the file and the key path, e.g.
``calibration.json: thermal.image_size must be two positive integers <= 100000 ([width, height]), got [0, 0]``):

- ``image_size``: two integers in 1..100000 (``640.0`` is read as 640; ``640.5``, ``true``, ``1e7`` are not);
- ``camera_matrix``: 3x3 finite numbers with last row (0, 0, 1), fx and fy within 0.05..100 times the image
  width (``FOCAL_RANGE``; see there why), principal point finite;
- ``dist_coeffs``: a flat list of finite numbers, of a length OpenCV reads for the model (``DIST_LENGTHS``);
- ``extrinsics.R`` 3x3 (a rotation), ``extrinsics.t_m`` 3 numbers, ``homography.H`` 3x3, all finite;
  ``distance_m`` null (infinity) or a positive number.
"""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from rgbt.errors import CalibrationError
from rgbt.utils import as_int, atomic_write_text, describe, is_real, jsonable, read_json_file, real_array

__all__ = [
    "SCHEMA",
    "CAMERA_MODELS",
    "DIST_LENGTHS",
    "FOCAL_RANGE",
    "MAX_IMAGE_SIDE",
    "CalibrationError",
    "CameraModel",
    "Extrinsics",
    "Homography",
    "RigCalibration",
    "homography_from_extrinsics",
    "load_calibration",
    "save_calibration",
    "atomic_write_text",
    "jsonable",
]

SCHEMA = "rgbt.calibration/1"
CAMERA_MODELS = {"pinhole-radtan": 5, "pinhole-rational": 8, "fisheye": 4}
_UNDISTORT_CRITERIA = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-12)
#: Distortion-coefficient counts a calibration file may hold per model (OpenCV's lengths; shorter pinhole
#: lists are padded with zeros to the model's count).
DIST_LENGTHS = {"pinhole-radtan": (4, 5, 8, 12, 14), "pinhole-rational": (4, 5, 8, 12, 14), "fisheye": (4,)}
#: Largest image side (pixels) a calibration file may claim: far above any camera, far below what would
#: make the warp allocate terabytes.
MAX_IMAGE_SIDE = 100_000
#: Plausible focal lengths fx, fy as multiples of the image width. 0.05 admits every fisheye with room to
#: spare (an equidistant lens seeing 360 degrees across the width has f = W / (2 pi) = 0.16 W) while a focal
#: length in millimetres (4-50 for a 640-4000 px image) or a placeholder identity matrix is refused; 100 admits
#: every long lens (0.57 degrees across the width: a 3500 mm lens on a full-frame sensor, a 600 mm one on a
#: 1/2.3" superzoom).
FOCAL_RANGE = (0.05, 100.0)


def _mat(x: Any, shape: tuple[int, ...], name: str) -> np.ndarray:
    a = np.asarray(x, dtype=np.float64)
    if a.shape != shape:
        raise CalibrationError(f"{name} must have shape {shape}, got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise CalibrationError(f"{name} contains non-finite values")
    return a


@dataclass
class CameraModel:
    """One camera: intrinsics, distortion and (optionally) how well they were estimated.

    ``dist_coeffs`` follow OpenCV's order: (k1, k2, p1, p2, k3) for ``pinhole-radtan``,
    (k1, k2, p1, p2, k3, k4, k5, k6) for ``pinhole-rational`` and (k1, k2, k3, k4) for ``fisheye``.
    """

    image_size: tuple[int, int]  # (width, height)
    camera_matrix: np.ndarray  # (3, 3)
    dist_coeffs: np.ndarray  # (n,)
    model: str = "pinhole-radtan"
    rms_px: float | None = None
    views_used: int | None = None
    extra: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.image_size = (int(self.image_size[0]), int(self.image_size[1]))
        self.camera_matrix = _mat(self.camera_matrix, (3, 3), "camera_matrix")
        if self.model not in CAMERA_MODELS:
            raise CalibrationError(f"unknown camera model {self.model!r}; expected one of {', '.join(CAMERA_MODELS)}")
        d = np.asarray(self.dist_coeffs, dtype=np.float64).reshape(-1)
        n = CAMERA_MODELS[self.model]
        if self.model != "fisheye" and d.size in (4, 5, 8, 12, 14) and d.size != n:
            d = np.concatenate([d, np.zeros(max(0, n - d.size))])[: max(n, d.size)]
        if d.size < n:
            raise CalibrationError(f"{self.model} needs {n} distortion coefficients, got {d.size}")
        self.dist_coeffs = d

    @property
    def K(self) -> np.ndarray:  # noqa: N802 - the usual name
        return self.camera_matrix

    @property
    def width(self) -> int:
        return self.image_size[0]

    @property
    def height(self) -> int:
        return self.image_size[1]

    # --- geometry (numpy/OpenCV; the per-sample torch path lives in warp.py) ---------------------
    def project(self, points_cam: np.ndarray) -> np.ndarray:
        """Project 3D points in the camera frame to distorted pixels: (N, 3) -> (N, 2)."""
        X = np.asarray(points_cam, dtype=np.float64).reshape(-1, 1, 3)
        z = np.zeros(3)
        if self.model == "fisheye":
            uv, _ = cv2.fisheye.projectPoints(X, z, z, self.K, self.dist_coeffs)
        else:
            uv, _ = cv2.projectPoints(X, z, z, self.K, self.dist_coeffs)
        return uv.reshape(-1, 2)

    def undistort_points(self, uv: np.ndarray, to_normalized: bool = False) -> np.ndarray:
        """Distorted pixels (N, 2) -> undistorted pixels with the same camera matrix (or normalized)."""
        p = np.asarray(uv, dtype=np.float64).reshape(-1, 1, 2)
        if p.shape[0] == 0:
            return np.zeros((0, 2))
        P = None if to_normalized else self.K
        if self.model == "fisheye":
            out = cv2.fisheye.undistortPoints(p, self.K, self.dist_coeffs, R=None, P=P,
                                              criteria=_UNDISTORT_CRITERIA)
        else:
            # OpenCV runs 5 fixed iterations by default: far too few for strong thermal distortion.
            out = cv2.undistortPoints(p, self.K, self.dist_coeffs, R=None, P=P, criteria=_UNDISTORT_CRITERIA)
        return out.reshape(-1, 2)

    def distort_points(self, uv_undist: np.ndarray) -> np.ndarray:
        """Undistorted pixels (N, 2) (same camera matrix) -> distorted pixels (N, 2)."""
        p = np.asarray(uv_undist, dtype=np.float64).reshape(-1, 2)
        xy = (p - self.K[:2, 2]) @ np.linalg.inv(self.K[:2, :2]).T
        return self.project(np.concatenate([xy, np.ones((len(xy), 1))], axis=1))

    def to_dict(self) -> dict[str, Any]:
        d: dict[str, Any] = {
            "image_size": list(self.image_size),
            "model": self.model,
            "camera_matrix": self.camera_matrix.tolist(),
            "dist_coeffs": self.dist_coeffs.tolist(),
            "rms_px": self.rms_px,
            "views_used": self.views_used,
        }
        d.update(jsonable(self.extra))
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any], name: str = "camera") -> CameraModel:
        """A camera from its JSON object, every value checked (see the module doc).

        Raises:
            CalibrationError: ``"{name}: <key> ..."`` for a missing key or a wrong value.
        """
        try:
            return _camera_from_dict(d, "")
        except CalibrationError as e:
            raise CalibrationError(f"{name}: {e}") from None


def _image_size(v: Any, at: str) -> tuple[int, int]:
    size = [as_int(x) for x in v] if isinstance(v, (list, tuple)) and len(v) == 2 else [None]
    if any(s is None or not 1 <= s <= MAX_IMAGE_SIDE for s in size):
        raise CalibrationError(f"{at} must be two positive integers <= {MAX_IMAGE_SIDE} ([width, height]), "
                               f"got {describe(v)}")
    return size[0], size[1]  # type: ignore[return-value]


def _matrix(v: Any, shape: tuple[int, ...], at: str) -> np.ndarray:
    """``v`` as a finite float64 array of exactly ``shape`` (a CalibrationError naming ``at`` otherwise)."""
    a = real_array(v, shape)
    if a is None:
        what = f"list of {shape[0]} numbers" if len(shape) == 1 else "x".join(map(str, shape)) + " matrix of numbers"
        try:
            got_shape: tuple[int, ...] | None = np.shape(v)
        except ValueError:  # ragged lists
            got_shape = None
        if got_shape == shape:
            got = f"something that is not a number in {describe(v)}"
        else:
            got = f"shape {got_shape}: {describe(v)}" if got_shape is not None else describe(v)
        raise CalibrationError(f"{at} must be a {what} (shape {shape}), got {got}")
    if not np.all(np.isfinite(a)):
        raise CalibrationError(f"{at} must hold finite numbers, got {describe(v)}")
    return a


def _camera_matrix(v: Any, width: int, at: str) -> np.ndarray:
    K = _matrix(v, (3, 3), at)
    if not np.allclose(K[2], [0.0, 0.0, 1.0], rtol=0.0, atol=1e-9):
        raise CalibrationError(f"{at} must end with the row [0, 0, 1], got {describe(K[2].tolist())}")
    lo, hi = FOCAL_RANGE
    for name, f in (("fx", K[0, 0]), ("fy", K[1, 1])):
        if not lo * width <= f <= hi * width:
            raise CalibrationError(
                f"{at}: {name} = {f:g} px is not a plausible focal length for an image {width} px wide "
                f"(expected {lo * width:g} to {hi * width:g} px, {lo:g} to {hi:g} times the width)")
    return K


def _dist_coeffs(v: Any, model: str, at: str) -> np.ndarray:
    if not isinstance(v, (list, tuple, np.ndarray)) or np.ndim(v) != 1:
        raise CalibrationError(f"{at} must be a flat list of numbers, got {describe(v)}")
    allowed = DIST_LENGTHS[model]
    if len(v) not in allowed:
        lengths = ", ".join(map(str, allowed))
        raise CalibrationError(f"{at}: {model} needs {CAMERA_MODELS[model]} distortion coefficients (OpenCV's "
                               f"order; lists of {lengths} are read), got {len(v)}")
    return _matrix(v, (len(v),), at)


def _camera_from_dict(d: Any, key: str) -> CameraModel:
    """A camera from its JSON object at ``key`` ("rgb", "thermal"; "" for a one-camera file), strictly checked."""
    where = f"{key}: " if key else ""

    def at(name: str) -> str:
        return f"{key}.{name}" if key else name

    if not isinstance(d, dict):
        raise CalibrationError(f"{where}expected an object")
    missing = [k for k in ("image_size", "camera_matrix", "dist_coeffs") if k not in d]
    if missing:
        raise CalibrationError(f"{where}missing {', '.join(missing)}")
    size = _image_size(d["image_size"], at("image_size"))
    model = d.get("model", "pinhole-radtan")
    if not isinstance(model, str) or model not in CAMERA_MODELS:
        raise CalibrationError(f"{at('model')} must be one of {', '.join(CAMERA_MODELS)}, got {describe(model)}")
    known = ("image_size", "camera_matrix", "dist_coeffs", "model", "rms_px", "views_used")
    try:
        return CameraModel(
            image_size=size,
            camera_matrix=_camera_matrix(d["camera_matrix"], size[0], at("camera_matrix")),
            dist_coeffs=_dist_coeffs(d["dist_coeffs"], model, at("dist_coeffs")),
            model=model,
            rms_px=d.get("rms_px"),
            views_used=d.get("views_used"),
            extra={k: v for k, v in d.items() if k not in known},
        )
    except CalibrationError:
        raise
    except (TypeError, ValueError) as e:
        raise CalibrationError(f"{where}{e}") from None


@dataclass
class Extrinsics:
    """Rig pose: ``X_thermal = R @ X_rgb + t_m`` (metres)."""

    R: np.ndarray  # (3, 3)
    t_m: np.ndarray  # (3,)
    extra: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.R = _mat(self.R, (3, 3), "extrinsics.R")
        self.t_m = _mat(np.asarray(self.t_m, dtype=np.float64).reshape(-1), (3,), "extrinsics.t_m")
        if abs(np.linalg.det(self.R) - 1) > 1e-3 or not np.allclose(self.R @ self.R.T, np.eye(3), atol=1e-3):
            raise CalibrationError("extrinsics.R is not a rotation matrix")

    @property
    def baseline_m(self) -> float:
        return float(np.linalg.norm(self.t_m))

    def to_dict(self) -> dict[str, Any]:
        return {"R": self.R.tolist(), "t_m": self.t_m.tolist(), **jsonable(self.extra)}


@dataclass
class Homography:
    """RGB (undistorted, full resolution) -> thermal (undistorted) pixels for a plane at ``distance_m``."""

    H: np.ndarray  # (3, 3)
    distance_m: float | None = None  # None = infinity
    extra: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.H = _mat(self.H, (3, 3), "homography.H")
        if abs(np.linalg.det(self.H)) < 1e-300:
            raise CalibrationError("homography.H is singular")
        self.H = self.H / self.H[2, 2] if abs(self.H[2, 2]) > 1e-12 else self.H

    def to_dict(self) -> dict[str, Any]:
        return {"H": self.H.tolist(), "distance_m": self.distance_m, **jsonable(self.extra)}


def homography_from_extrinsics(
    K_rgb: np.ndarray, K_thermal: np.ndarray, R: np.ndarray, t: np.ndarray, distance_m: float | None, *,
    normal: np.ndarray | None = None,
) -> np.ndarray:
    """The RGB→thermal homography of the plane ``n·X_rgb = d``: ``H = K_t (R + t nᵀ / d) K_rgb⁻¹``.

    The one plane homography of rgbt (the calibration's working distance, the report's and the rig's board
    planes all come from here).

    Args:
        K_rgb, K_thermal: (3, 3) camera matrices.
        R, t: the rig pose, ``X_thermal = R @ X_rgb + t`` ((3, 3) and (3,), metres).
        distance_m: ``d``; None (or inf) gives the plane at infinity, ``K_t R K_rgb⁻¹``.
        normal: ``n`` (3,), the plane's unit normal in the RGB frame; default the optical axis (0, 0, 1),
            a fronto-parallel plane, for which ``distance_m`` must be positive. With a normal given,
            ``(n, d)`` and ``(-n, -d)`` are the same plane and ``d`` is not checked.

    Returns:
        (3, 3) with ``H[2, 2] = 1``.
    """
    M = np.asarray(R, dtype=np.float64).copy()
    if distance_m is not None and math.isfinite(distance_m):
        if normal is None:
            if distance_m <= 0:
                raise ValueError(f"distance_m must be positive, got {distance_m}")
            n = [0.0, 0.0, 1.0]
        else:
            n = np.asarray(normal, dtype=np.float64).reshape(3)
        M = M + np.outer(np.asarray(t, dtype=np.float64).reshape(3), n) / distance_m
    H = np.asarray(K_thermal) @ M @ np.linalg.inv(np.asarray(K_rgb))
    return H / H[2, 2]


@dataclass
class RigCalibration:
    """Everything ``rgbt calibrate`` produces; what ``RGBTWarp`` and ``RGBTDataset`` consume."""

    rgb: CameraModel
    thermal: CameraModel
    extrinsics: Extrinsics | None = None
    homography: Homography | None = None
    homography_paper: Homography | None = None
    errors: dict[str, Any] = field(default_factory=dict)
    board: dict[str, Any] | None = None
    versions: dict[str, Any] = field(default_factory=dict)
    inputs_hash: str | None = None
    extra: dict[str, Any] = field(default_factory=dict)
    source: str | None = field(default=None, compare=False)

    def __post_init__(self) -> None:
        if self.extrinsics is None and self.homography is None:
            raise CalibrationError("a calibration needs extrinsics or homography.H (found neither)")

    def homography_for(self, distance_m: float | None = None, *, use_default: bool = True) -> np.ndarray:
        """RGB→thermal homography (3, 3) for a plane at ``distance_m`` (None = the file's default).

        With extrinsics the homography is built for the requested distance; without them only the
        stored ``homography.H`` exists and asking for another distance raises.
        """
        if distance_m is None and use_default and self.homography is not None:
            return self.homography.H.copy()
        if self.extrinsics is not None:
            return homography_from_extrinsics(self.rgb.K, self.thermal.K, self.extrinsics.R,
                                              self.extrinsics.t_m, distance_m)
        assert self.homography is not None
        if distance_m is not None and distance_m != self.homography.distance_m:
            raise CalibrationError(
                f"{self.source or 'calibration'} has no extrinsics, so a homography for {distance_m} m "
                f"cannot be built (it only holds one for {self.homography.distance_m or 'infinity'} m)")
        return self.homography.H.copy()

    def to_dict(self) -> dict[str, Any]:
        d: dict[str, Any] = {"schema": SCHEMA, "rgb": self.rgb.to_dict(), "thermal": self.thermal.to_dict()}
        if self.extrinsics is not None:
            d["extrinsics"] = self.extrinsics.to_dict()
        if self.homography is not None:
            d["homography"] = self.homography.to_dict()
        if self.homography_paper is not None:
            d["homography_paper"] = self.homography_paper.to_dict()
        d["errors"] = jsonable(self.errors)
        if self.board is not None:
            d["board"] = jsonable(self.board)
        d["versions"] = jsonable(self.versions)
        d["inputs_hash"] = self.inputs_hash
        d.update(jsonable(self.extra))
        return d

    def geometry_hash(self) -> str:
        """Short hash of what the warp depends on (cameras, extrinsics, homography): names a cache."""
        g = {k: self.to_dict().get(k) for k in ("extrinsics", "homography")}
        g["rgb"] = {k: self.rgb.to_dict()[k] for k in ("image_size", "model", "camera_matrix", "dist_coeffs")}
        g["thermal"] = {k: self.thermal.to_dict()[k] for k in ("image_size", "model", "camera_matrix", "dist_coeffs")}
        return hashlib.sha256(json.dumps(g, sort_keys=True).encode()).hexdigest()[:16]

    @classmethod
    def from_dict(cls, d: dict[str, Any], source: str = "<dict>") -> RigCalibration:
        if not isinstance(d, dict):
            raise CalibrationError(f"{source}: expected a JSON object")
        schema = d.get("schema")
        if schema is None:
            raise CalibrationError(f"{source}: no 'schema' key; expected \"{SCHEMA}\"")
        if schema != SCHEMA:
            if isinstance(schema, str) and schema.startswith("rgbt.calibration/"):
                raise CalibrationError(
                    f"{source}: calibration schema {schema!r} is not supported by this rgbt "
                    f"(it reads {SCHEMA!r}); upgrade rgbt or re-run 'rgbt calibrate'")
            raise CalibrationError(f"{source}: not an rgbt calibration file (schema {schema!r}, expected {SCHEMA!r})")
        try:
            for cam in ("rgb", "thermal"):
                if cam not in d:
                    raise CalibrationError(f"missing the {cam!r} camera")
            rgb = _camera_from_dict(d["rgb"], "rgb")
            thermal = _camera_from_dict(d["thermal"], "thermal")
            ext = _extrinsics(d.get("extrinsics"))
            hom = _homography(d.get("homography"), "homography")
            paper = _homography(d.get("homography_paper"), "homography_paper")
            known = {"schema", "rgb", "thermal", "extrinsics", "homography", "homography_paper", "errors",
                     "board", "versions", "inputs_hash"}
            return cls(rgb=rgb, thermal=thermal, extrinsics=ext, homography=hom, homography_paper=paper,
                       errors=d.get("errors") or {}, board=d.get("board"), versions=d.get("versions") or {},
                       inputs_hash=d.get("inputs_hash"),
                       extra={k: v for k, v in d.items() if k not in known}, source=source)
        except CalibrationError as e:
            raise CalibrationError(f"{source}: {e}") from None
        except (KeyError, TypeError, ValueError) as e:
            raise CalibrationError(f"{source}: malformed calibration ({type(e).__name__}: {e})") from None


def _extrinsics(e: Any) -> Extrinsics | None:
    if e is None:
        return None
    if not isinstance(e, dict):
        raise CalibrationError(f"extrinsics must be an object with keys 'R' and 't_m', got {describe(e)}")
    missing = [k for k in ("R", "t_m") if k not in e]
    if missing:
        raise CalibrationError(f"extrinsics: missing {', '.join(missing)}")
    return Extrinsics(R=_matrix(e["R"], (3, 3), "extrinsics.R"), t_m=_matrix(e["t_m"], (3,), "extrinsics.t_m"),
                      extra={k: v for k, v in e.items() if k not in ("R", "t_m")})


def _homography(d: Any, name: str) -> Homography | None:
    if d is None:
        return None
    if not isinstance(d, dict) or "H" not in d:
        raise CalibrationError(f"{name} must be an object with key 'H'")
    dist = d.get("distance_m")
    if dist is not None and not (is_real(dist) and dist > 0):  # NaN fails "> 0" too
        raise CalibrationError(f"{name}.distance_m must be a positive number of metres or null (infinity), "
                               f"got {describe(dist)}")
    return Homography(H=_matrix(d["H"], (3, 3), f"{name}.H"), distance_m=dist,
                      extra={k: v for k, v in d.items() if k not in ("H", "distance_m")})


def load_calibration(path: str | Path | RigCalibration) -> RigCalibration:
    """Read a ``rgbt.calibration/1`` JSON file (a ``RigCalibration`` passes through).

    Raises:
        CalibrationError: naming the file, for a missing/unreadable file, bad JSON, a wrong or future
            schema, or missing keys.
    """
    if isinstance(path, RigCalibration):
        return path
    return RigCalibration.from_dict(read_json_file(path, "calibration"), source=str(path))


def save_calibration(calib: RigCalibration, path: str | Path) -> Path:
    """Write the calibration as JSON atomically (an existing file is replaced only on success)."""
    return atomic_write_text(path, json.dumps(calib.to_dict(), indent=2) + "\n")
