"""The paper's general RGB→thermal homography H_G (section 4.2, eqs 7–18), verbatim.

Hartley normalization per pair (eqs 7–8), one stacked DLT over every pair's normalized points (eqs 9–10),
each pair's own homography for the paper's baseline error (eqs 11–12), and the image-size normalization
that turns the shared H̃ into H_G (eqs 13–18).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from rgbt.calibration import Homography
from rgbt.rig.correspondences import PairPoints

__all__ = ["PaperHomography", "dlt_rows", "hartley_normalization", "homography_paper"]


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
    # the full V only when A is wide (one pair of exactly 4 points: 8 rows), where the reduced SVD would drop the
    # null vector H~ is; for a tall A the reduced one has all 9 right vectors (a full U would be 2N x 2N)
    _, sv, Vt = np.linalg.svd(A, full_matrices=A.shape[0] < A.shape[1])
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

