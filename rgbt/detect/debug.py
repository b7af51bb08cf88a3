"""Debug pictures: detections drawn on the image the decoder saw (green tags, red rejected candidates)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import cv2
import numpy as np

from rgbt.detect.geometry import to_det
from rgbt.detect.preprocess import normalize_to_uint8
from rgbt.detect.result import Detections

__all__ = ["draw_detections", "write_debug"]

def draw_detections(image: np.ndarray, det: Detections, *, scale: float | None = None,
                    rejected: Sequence[np.ndarray] = ()) -> np.ndarray:
    """A BGR uint8 picture of ``image`` with the detections drawn (for ``cv2.imwrite``).

    ``image`` may be the full-resolution input or a resized copy (``scale`` = its size / the full size,
    inferred from the shapes when omitted). Detected tags: green outline, red TL corner, id in yellow;
    rejected candidates: thin red; point targets: green dots with their index.
    """
    img = np.asarray(image)
    if img.dtype != np.uint8:
        img = normalize_to_uint8(img)
    canvas = cv2.cvtColor(img, cv2.COLOR_GRAY2BGR) if img.ndim == 2 else cv2.cvtColor(img, cv2.COLOR_RGB2BGR)
    hh, ww = canvas.shape[:2]
    det_size = (ww, hh)
    if scale is not None:
        det_size = (max(1, round(det.image_size[0] * scale)), max(1, round(det.image_size[1] * scale)))
    lw = max(1, round(max(hh, ww) / 900))
    sh = 4  # fixed-point bits for sub-pixel drawing

    def pts(a: np.ndarray) -> np.ndarray:
        q = to_det(np.asarray(a, float), det_size, det.image_size)
        return np.round(q * (1 << sh)).astype(np.int32)

    for q in rejected:
        cv2.polylines(canvas, [pts(q).reshape(-1, 1, 2)], True, (0, 0, 255), 1, cv2.LINE_AA, sh)
    if det.is_points:
        for i, c in zip(det.ids, det.centres, strict=True):
            p = pts(c[None])[0]
            cv2.circle(canvas, tuple(int(v) for v in p), 3 << sh, (0, 255, 0), lw, cv2.LINE_AA, sh)
            cv2.putText(canvas, str(int(i)), tuple(int(v) >> sh for v in p), cv2.FONT_HERSHEY_SIMPLEX,
                        0.3 * lw, (0, 255, 255), 1, cv2.LINE_AA)
    else:
        for i, q, c in zip(det.ids, det.corners, det.centres, strict=True):
            qq = pts(q)
            cv2.polylines(canvas, [qq.reshape(-1, 1, 2)], True, (0, 255, 0), lw, cv2.LINE_AA, sh)
            cv2.circle(canvas, tuple(int(v) for v in qq[0]), 3 << sh, (0, 0, 255), -1, cv2.LINE_AA, sh)
            cc = pts(c[None])[0] >> sh
            cv2.putText(canvas, str(int(i)), (int(cc[0]) - 6 * lw, int(cc[1]) + 4 * lw), cv2.FONT_HERSHEY_SIMPLEX,
                        0.4 * lw, (0, 255, 255), lw, cv2.LINE_AA)
    cv2.putText(canvas, det.summary()[:160], (5, 15 * lw), cv2.FONT_HERSHEY_SIMPLEX, 0.45 * lw, (255, 255, 0),
                lw, cv2.LINE_AA)
    return canvas


def write_debug(debug_dir: str | Path, det: Detections, shown: np.ndarray, rejected: list[np.ndarray]) -> Path:
    """Write ``<name>.detect.png`` into ``debug_dir``: ``shown`` (the image the decoder saw) with ``det`` drawn."""
    out = Path(debug_dir)
    out.mkdir(parents=True, exist_ok=True)
    name = Path(det.path).stem if det.path else "image"
    target = out / f"{name}.detect.png"
    cv2.imwrite(str(target), draw_detections(shown, det, rejected=rejected))
    return target
