"""The scene plane of one sample, in the RGB camera's frame: ``n · X_rgb = d`` (unit ``n``, metres ``d``).

``RGBTWarp`` turns a plane into ``H(n, d) = K_t (R + t nᵀ / d) K_rgb⁻¹``
(:func:`rgbt.calibration.homography_from_extrinsics`). This module makes planes from what a sample knows:
a fixed distance (the plane ``z = d``, normal ``(0, 0, 1)``), manifest columns, or drone metadata
(:class:`rgbt.io.xmp.DroneMetadata`).

Conventions (DJI's, as written in the ``drone-dji`` XMP of every DJI photo)
---------------------------------------------------------------------------
- World frame: North-East-Down (NED), origin at the camera; the ground is flat at the take-off height, so it
  is the plane ``z_NED = RelativeAltitude`` (``RelativeAltitude`` is the height above the take-off point).
- Gimbal angles are *absolute*: ``GimbalYawDegree`` from true north (clockwise, east positive),
  ``GimbalPitchDegree`` from the horizon (0 = horizon, -90 = straight down / nadir, positive = up) and
  ``GimbalRollDegree`` about the optical axis (positive = the image's right side down, clockwise as seen
  from behind the camera). They are Tait-Bryan angles in aerospace order: ``R_world<-gimbal =
  Rz(yaw) Ry(pitch) Rx(roll)`` with the gimbal's x forward (the optical axis), y right, z down.
  The gimbal is stabilised, so these are the camera's attitude and the aircraft's own attitude
  (``FlightPitch/Roll/YawDegree``) does not enter.
- Camera frame (OpenCV, as everywhere in rgbt): x right, y down, z forward, so ``x_cam = y_gimbal``,
  ``y_cam = z_gimbal``, ``z_cam = x_gimbal``. The angles are taken as the RGB camera's (a gimbal's visible
  and thermal cameras share it; the rig's small rotation between them is in the calibration).
- Ground plane: ``n = R_cam<-world · (0, 0, 1)`` (the down direction seen from the camera) and
  ``d = RelativeAltitude``. Nadir gives ``n = (0, 0, 1)``, ``d = h``: the fixed plane at the height. Yaw
  drops out (the ground is level).
- Laser range finder (``LRFStatus="Normal"``, ``LRFTargetDistance`` r metres along the optical axis): the
  plane through the ranged point ``r · (0, 0, 1)`` with the same normal, ``d = r · n_z``; preferred over the
  ground plane when valid, since it measured the scene itself (a roof, a facade ledge).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from rgbt.errors import GeometryError
from rgbt.io.xmp import DroneMetadata

__all__ = [
    "Plane",
    "GeometryError",
    "as_plane",
    "camera_rotation",
    "fixed_plane",
    "ground_plane",
    "lrf_plane",
    "parse_normal",
    "plane_from_metadata",
]

# x_cam = y_gimbal, y_cam = z_gimbal, z_cam = x_gimbal: columns are the camera axes in gimbal coordinates
_GIMBAL_FROM_CAMERA = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
_MAX_LRF_M = 10_000.0
_MIN_NZ = 1e-3  # the optical axis must meet the plane in front of the camera


@dataclass(frozen=True)
class Plane:
    """``n · X_rgb = d`` in the RGB camera frame: unit normal ``n`` (pointing away from the camera) and
    ``d > 0`` metres (the plane's perpendicular distance from the RGB camera centre); ``source`` says
    where it came from (``fixed``, ``manifest``, ``metadata:ground``, ``metadata:lrf``, ...)."""

    normal: tuple[float, float, float]
    distance_m: float
    source: str = "fixed"
    note: str = ""

    def __post_init__(self) -> None:
        n = np.asarray(self.normal, dtype=np.float64).reshape(-1)
        if n.size != 3 or not np.all(np.isfinite(n)) or np.linalg.norm(n) < 1e-9:
            raise GeometryError(f"a plane normal needs three finite numbers, not all zero; got {self.normal}")
        d = float(self.distance_m)
        if not (d > 0 or d == math.inf):
            raise GeometryError(f"a plane's distance must be positive (metres), got {self.distance_m}")
        n = n / np.linalg.norm(n)
        object.__setattr__(self, "normal", (float(n[0]), float(n[1]), float(n[2])))
        object.__setattr__(self, "distance_m", d)

    @property
    def axis_distance_m(self) -> float:
        """Distance along the RGB optical axis to the plane (``d / n_z``; inf when the axis misses it)."""
        nz = self.normal[2]
        return self.distance_m / nz if nz > _MIN_NZ else math.inf

    @property
    def is_fronto_parallel(self) -> bool:
        return self.normal == (0.0, 0.0, 1.0)

    def key(self) -> tuple[float, ...]:
        """A hashable identity (rounded to 1e-9) for caching grids."""
        return (*(round(v, 9) for v in self.normal), round(self.distance_m, 9))

    def to_meta(self) -> dict[str, Any]:
        """``{"normal": [nx, ny, nz], "distance_m": d, "source": ...}`` as a sample's ``meta["plane"]``."""
        return {"normal": list(self.normal), "distance_m": self.distance_m, "source": self.source}


def as_plane(plane: Any) -> Plane:
    """A ``Plane`` from a ``Plane`` or a ``(normal (3,), distance_m)`` pair.

    Raises:
        GeometryError: anything else, or a bad normal or distance.
    """
    if isinstance(plane, Plane):
        return plane
    try:
        normal, d = plane
        return Plane(tuple(float(v) for v in np.asarray(normal, dtype=np.float64).reshape(3)), float(d), "given")
    except (TypeError, ValueError):
        raise GeometryError(f"a plane is a Plane or (normal (3,), distance_m), got {plane!r}") from None


def fixed_plane(distance_m: float, source: str = "fixed", note: str = "") -> Plane:
    """The fronto-parallel plane ``z = distance_m`` (``inf``: the plane at infinity)."""
    return Plane((0.0, 0.0, 1.0), distance_m, source, note)


def parse_normal(text: str | Sequence[float]) -> tuple[float, float, float]:
    """A normal from ``"0 0 1"``, ``"0;0;1"``, ``"0,0,1"`` or three numbers; normalised to unit length.

    Raises:
        GeometryError: not three finite numbers, or all zero.
    """
    if isinstance(text, str):
        parts = [p for p in text.replace(";", " ").replace(",", " ").split() if p]
    else:
        parts = list(text)
    try:
        v = [float(p) for p in parts]
    except (TypeError, ValueError):
        raise GeometryError(f"plane_normal {text!r} is not three numbers") from None
    if len(v) != 3 or not all(math.isfinite(x) for x in v) or math.hypot(*v) < 1e-9:
        raise GeometryError(f"plane_normal {text!r} must be three finite numbers, not all zero (e.g. '0 0 1')")
    n = math.hypot(*v)
    return (v[0] / n, v[1] / n, v[2] / n)


def camera_rotation(yaw_deg: float, pitch_deg: float, roll_deg: float) -> np.ndarray:
    """``R_world<-camera`` (3, 3) for DJI's absolute gimbal angles (NED world, OpenCV camera axes)."""
    y, p, r = (math.radians(a) for a in (yaw_deg, pitch_deg, roll_deg))
    cy, sy, cp, sp, cr, sr = math.cos(y), math.sin(y), math.cos(p), math.sin(p), math.cos(r), math.sin(r)
    Rz = np.array([[cy, -sy, 0.0], [sy, cy, 0.0], [0.0, 0.0, 1.0]])
    Ry = np.array([[cp, 0.0, sp], [0.0, 1.0, 0.0], [-sp, 0.0, cp]])
    Rx = np.array([[1.0, 0.0, 0.0], [0.0, cr, -sr], [0.0, sr, cr]])
    return Rz @ Ry @ Rx @ _GIMBAL_FROM_CAMERA


def _down_in_camera(pitch_deg: float, roll_deg: float) -> np.ndarray:
    return camera_rotation(0.0, pitch_deg, roll_deg).T @ np.array([0.0, 0.0, 1.0])


def ground_plane(relative_altitude_m: float, pitch_deg: float, roll_deg: float = 0.0) -> Plane:
    """The flat ground at the take-off height, seen from ``relative_altitude_m`` above it.

    Raises:
        GeometryError: the height is not positive, or the optical axis does not point below the horizon.
    """
    if not (relative_altitude_m > 0 and math.isfinite(relative_altitude_m)):
        raise GeometryError(f"RelativeAltitude {relative_altitude_m} m: the camera is not above the take-off "
                            "height, no ground plane")
    n = _down_in_camera(pitch_deg, roll_deg)
    if n[2] <= _MIN_NZ:
        raise GeometryError(f"GimbalPitchDegree {pitch_deg:+.2f}: the camera looks at or above the horizon, "
                            "its optical axis does not meet the ground")
    return Plane(tuple(n), float(relative_altitude_m), "metadata:ground",
                 f"RelativeAltitude {relative_altitude_m:.2f} m, gimbal pitch {pitch_deg:+.2f}, roll {roll_deg:+.2f}")


def lrf_plane(range_m: float, pitch_deg: float, roll_deg: float = 0.0) -> Plane:
    """The plane through the laser-ranged point ``range_m`` along the optical axis, parallel to the ground.

    Raises:
        GeometryError: the range is not in (0, 10 km), or the camera looks at or above the horizon.
    """
    if not (0 < range_m < _MAX_LRF_M):
        raise GeometryError(f"LRFTargetDistance {range_m} m is not a usable range")
    n = _down_in_camera(pitch_deg, roll_deg)
    if n[2] <= _MIN_NZ:
        raise GeometryError(f"GimbalPitchDegree {pitch_deg:+.2f}: the camera looks at or above the horizon")
    return Plane(tuple(n), float(range_m * n[2]), "metadata:lrf",
                 f"LRFTargetDistance {range_m:.2f} m, gimbal pitch {pitch_deg:+.2f}, roll {roll_deg:+.2f}")


def plane_from_metadata(md: DroneMetadata) -> tuple[Plane | None, str]:
    """The plane a sample's drone metadata gives, and why not when it gives none (``(None, reason)``).

    A valid laser range wins (``metadata:lrf``); otherwise the ground plane from ``RelativeAltitude`` and the
    gimbal pitch and roll (``metadata:ground``; a missing roll counts as 0).
    """
    where = ", ".join(md.sources) or "metadata"
    if md.gimbal_pitch_deg is None:
        why = "; ".join(md.problems) if md.problems else f"{where}: no drone-dji:GimbalPitchDegree"
        return None, why
    roll = md.gimbal_roll_deg or 0.0
    lrf_ok = (md.lrf_status or "").strip().lower() == "normal" and md.lrf_target_distance_m is not None
    reasons = []
    if lrf_ok:
        try:
            return lrf_plane(float(md.lrf_target_distance_m), md.gimbal_pitch_deg, roll), ""  # type: ignore[arg-type]
        except GeometryError as e:
            reasons.append(str(e))
    if md.relative_altitude_m is None:
        reasons.append(f"{where}: no drone-dji:RelativeAltitude")
        return None, "; ".join(reasons)
    try:
        return ground_plane(md.relative_altitude_m, md.gimbal_pitch_deg, roll), ""
    except GeometryError as e:
        reasons.append(f"{where}: {e}")
        return None, "; ".join(reasons)
