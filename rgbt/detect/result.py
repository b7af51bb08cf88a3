"""What detection returns for one image: :class:`Detections` (tags or point-target keypoints, with reasons)."""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from rgbt.utils import jsonable

__all__ = ["Detections", "quad_centres"]

@dataclass
class Detections:
    """What was found in one image.

    Attributes:
        ids: (N,) tag ids (for point targets: corner or circle indices), ascending.
        corners: (N, 4, 2) float64 corners TL, TR, BR, BL of each tag in its own orientation; (N, 0, 2)
            for point targets (chessboard corners, circle centres).
        centres: (N, 2) tag centres (the tag model's centre where the template fit ran, which follows lens
            distortion; otherwise the intersection of the diagonals) or, for point targets, the points.
        image_size: (width, height) of the full-resolution input.
        path: file the image came from, if any.
        camera: ``"rgb"`` or ``"thermal"``: which preprocessing was used.
        reason: plain-words explanation when nothing or little was found; ``""`` when fine.
        info: scale used, polarity, preprocessing, counts per variant, estimated blur, timing.
    """

    ids: np.ndarray
    corners: np.ndarray
    centres: np.ndarray
    image_size: tuple[int, int]
    path: str | None = None
    camera: str = "rgb"
    reason: str = ""
    info: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.ids = np.asarray(self.ids, dtype=np.int64).reshape(-1)
        n = len(self.ids)
        c = np.asarray(self.corners, dtype=np.float64)
        self.corners = c.reshape(n, -1, 2) if c.size else np.zeros((n, c.shape[1] if c.ndim == 3 else 4, 2))
        self.centres = np.asarray(self.centres, dtype=np.float64).reshape(n, 2)
        self.image_size = (int(self.image_size[0]), int(self.image_size[1]))
        if self.path is not None:
            self.path = str(self.path)

    @classmethod
    def empty(cls, image_size: tuple[int, int], *, points: bool = False, **kw: Any) -> Detections:
        """No detections (``points=True``: the point-target layout, corners (0, 0, 2))."""
        return cls(np.zeros(0, np.int64), np.zeros((0, 0 if points else 4, 2)), np.zeros((0, 2)), image_size, **kw)

    def __len__(self) -> int:
        return len(self.ids)

    @property
    def is_points(self) -> bool:
        """True for point targets (chessboard / circles / charuco), whose ``corners`` are empty."""
        return self.corners.shape[1] == 0

    def keypoints(self, include_centres: bool = True) -> tuple[np.ndarray, np.ndarray]:
        """Flatten to keypoint keys and pixels: ``(keys (M,), uv (M, 2))``.

        AprilTag grids: key = 5 * id + k, k = 0..3 the corners TL, TR, BR, BL and k = 4 the centre.
        Point targets: key = id, uv = the point. Order: by detection (ids ascending for :func:`detect`).
        """
        if self.is_points:
            return self.ids.copy(), self.centres.copy()
        k = np.arange(5 if include_centres else 4)
        keys = (5 * self.ids[:, None] + k[None, :]).reshape(-1)
        pts = np.concatenate([self.corners, self.centres[:, None, :]], axis=1) if include_centres else self.corners
        return keys, pts.reshape(-1, 2).copy()

    def select(self, keep: np.ndarray) -> Detections:
        """A copy with only the detections where the boolean mask ``keep`` (N,) is true."""
        keep = np.asarray(keep, dtype=bool)
        return replace(self, ids=self.ids[keep], corners=self.corners[keep], centres=self.centres[keep],
                       info=dict(self.info))

    def summary(self, full_path: bool = False) -> str:
        """One line: what was found, and why not when nothing / little was."""
        name = (self.path if full_path else Path(self.path).name) if self.path else "image"
        what = "points" if self.is_points else "tags"
        bits = []
        if "polarity" in self.info:
            bits.append(f"{self.info['polarity']} polarity")
        if self.info.get("scale", 1.0) != 1.0:
            bits.append(f"detected at scale {self.info['scale']:.3g}")
        extra = f" ({', '.join(bits)})" if bits and len(self) else ""
        line = f"{name}: {len(self)} {what}{extra}"
        return f"{line}: {self.reason}" if self.reason else line

    def to_json(self) -> dict[str, Any]:
        """A JSON-serialisable dict: path, ids, corners (per feature: 4 tag corners, or the one point for
        point targets), centres, image_size, camera, reason, info."""
        corners = self.centres[:, None, :] if self.is_points else self.corners
        return {
            "path": self.path,
            "ids": self.ids.tolist(),
            "corners": np.round(corners, 4).tolist(),
            "centres": np.round(self.centres, 4).tolist(),
            "image_size": list(self.image_size),
            "camera": self.camera,
            "reason": self.reason,
            "info": jsonable(self.info),
        }

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> Detections:
        """Inverse of :meth:`to_json` (point targets come back with corners (N, 0, 2))."""
        ids = np.asarray(d["ids"], dtype=np.int64)
        corners = np.asarray(d["corners"], dtype=np.float64).reshape(len(ids), -1, 2)
        centres = d.get("centres")
        if corners.shape[1] == 1:  # point target: each feature's one point
            centres = corners[:, 0] if centres is None else centres
            corners = np.zeros((len(ids), 0, 2))
        elif centres is None:
            centres = quad_centres(corners)
        return cls(ids, corners, np.asarray(centres, float).reshape(-1, 2), tuple(d["image_size"]),
                   path=d.get("path"), camera=d.get("camera", "rgb"), reason=d.get("reason", ""),
                   info=dict(d.get("info", {})))


def quad_centres(corners: np.ndarray) -> np.ndarray:
    """Intersection of the diagonals TL-BR and TR-BL, (N, 2)."""
    if corners.shape[1] != 4:
        return np.zeros((len(corners), 2))
    p0, p1, p2, p3 = (corners[:, k] for k in range(4))
    d1, d2 = p2 - p0, p3 - p1
    den = d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0]
    r = p1 - p0
    with np.errstate(divide="ignore", invalid="ignore"):
        s = (r[:, 0] * d2[:, 1] - r[:, 1] * d2[:, 0]) / den
    out = p0 + s[:, None] * d1
    bad = ~np.isfinite(out).all(axis=1)
    out[bad] = corners[bad].mean(axis=1)
    return out
