"""How well a registered sample lines up: an edge-alignment score and the residual shift, per sample.

The score compares the *directions* of the edges of the warped RGB (its grey level) and of the thermal
channel inside ``valid``, weighted by their strengths, squared so that inverted polarity (a warm object that
looks dark) counts as aligned::

    score(s) = Σ (∇A(x + s) · ∇B(x))² / sqrt(Σ |∇A(x + s)|⁴ · Σ |∇B(x)|⁴)

``A`` is the RGB grey image, ``B`` the thermal one, both smoothed with a Gaussian of ``sigma_px``; the sums run
over ``valid`` shrunk by the search radius. It lies in [0, 1] (Cauchy-Schwarz): 1 when every edge of one image
is an edge of the other, parallel and proportionally strong. It is a normalised cross-correlation of the two
images' structure tensors ``(Ax², √2 AxAy, Ay²)``, so the residual shift is found by evaluating it over integer
shifts within ``max_shift_px`` at once (FFT correlations) and fitting a Gaussian (a quadratic in the logs) to
the 3x3 scores around the best one: on synthetic scenes within 0.1 px of the true shift.

``shift_px = (dx, dy)`` is where the RGB content sits relative to the thermal content, in output pixels: the
RGB is ``dx`` px right and ``dy`` px down of where it should be (moving it by ``(-dx, -dy)`` aligns it). The
score that is reported is the one at zero shift (as warped); ``best_score`` is the highest over integer shifts.

``registration_score(sample["image"], sample["valid"])`` works on any sample dict of ``RGBTDataset`` or of an
export's shards (channels R, G, B, T), on CPU or GPU, float32 or float64.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import cv2
import torch
import torch.nn.functional as F

__all__ = ["RegistrationScore", "registration_score"]


@dataclass(frozen=True)
class RegistrationScore:
    """``score`` at zero shift in [0, 1] (NaN when there are no edges inside ``valid``), the residual shift
    ``(dx, dy)`` in output pixels, the best score over integer shifts, and the number of pixels compared."""

    score: float
    shift_px: tuple[float, float]
    best_score: float
    pixels: int

    def to_meta(self) -> dict[str, Any]:
        """``{"score": s, "shift_px": [dx, dy], "best_score": s_best, "pixels": n}`` for ``meta["registration"]``."""
        return {"score": self.score, "shift_px": list(self.shift_px), "best_score": self.best_score,
                "pixels": self.pixels}


def _gaussian(x: torch.Tensor, sigma: float) -> torch.Tensor:
    """Gaussian smoothing of (1, 1, H, W), replicated borders (OpenCV's on CPU, separable convolutions else)."""
    if sigma <= 0:
        return x
    if x.device.type == "cpu" and x.dtype in (torch.float32, torch.float64):
        a = cv2.GaussianBlur(x[0, 0].numpy(), (0, 0), sigma, borderType=cv2.BORDER_REPLICATE)
        return torch.from_numpy(a)[None, None]
    r = max(1, math.ceil(3 * sigma))
    k = torch.exp(-torch.arange(-r, r + 1, dtype=x.dtype, device=x.device) ** 2 / (2 * sigma * sigma))
    k = k / k.sum()
    x = F.conv2d(F.pad(x, (r, r, 0, 0), mode="replicate"), k.view(1, 1, 1, -1))
    return F.conv2d(F.pad(x, (0, 0, r, r), mode="replicate"), k.view(1, 1, -1, 1))


def _erode(v: torch.Tensor, r: int) -> torch.Tensor:
    """Pixels of ``v`` (H, W) bool whose (2r+1)² window lies inside ``v`` (outside the image counts as not),
    by counting the window's invalid pixels with an integral image."""
    bad = F.pad((~v).to(torch.int32), (r + 1, r, r + 1, r), value=1)
    S = bad.cumsum(0).cumsum(1)
    k = 2 * r + 1
    count = S[k:, k:] - S[:-k, k:] - S[k:, :-k] + S[:-k, :-k]
    return count == 0


def _tensors(img: torch.Tensor, sigma: float) -> torch.Tensor:
    """(H, W) -> (3, H, W) structure-tensor terms (gx², √2 gx gy, gy²) of the smoothed image."""
    g = _gaussian(img[None, None], sigma)[0, 0]
    gx = torch.zeros_like(g)
    gy = torch.zeros_like(g)
    gx[:, 1:-1] = (g[:, 2:] - g[:, :-2]) / 2
    gy[1:-1, :] = (g[2:, :] - g[:-2, :]) / 2
    return torch.stack([gx * gx, math.sqrt(2.0) * gx * gy, gy * gy])


def _fft_size(n: int) -> int:
    """The smallest 2^a 3^b 5^c >= n (fast FFT lengths)."""
    best = 1 << max(n - 1, 0).bit_length()
    p3 = 1
    while p3 < best:
        p35 = p3
        while p35 < best:
            m = p35
            while m < n:
                m *= 2
            best = min(best, m)
            p35 *= 5
        p3 *= 3
    return best


def _box(mask: torch.Tensor) -> tuple[slice, slice]:
    ys, xs = torch.nonzero(mask, as_tuple=True)
    return slice(int(ys.min()), int(ys.max()) + 1), slice(int(xs.min()), int(xs.max()) + 1)


class _Scorer:
    """Scores of one sample at every integer shift within ``R``, all at once (correlations)."""

    def __init__(self, TA: torch.Tensor, TB: torch.Tensor, mask: torch.Tensor, R: int) -> None:
        self.TA, self.R = TA, R
        self.by, self.bx = _box(mask)
        m = mask[self.by, self.bx].to(TA.dtype)
        self.m = m
        self.TBm = TB[:, self.by, self.bx] * m
        gB2 = TB[0, self.by, self.bx] + TB[2, self.by, self.bx]
        self.nB = float((gB2 * gB2 * m).sum())
        self.QA = (TA[0] + TA[2]) ** 2  # |∇A|⁴ per pixel

    def _around(self, X: torch.Tensor, r: int) -> torch.Tensor:
        return X[..., self.by.start - r : self.by.stop + r, self.bx.start - r : self.bx.stop + r]

    def integer_grid(self) -> torch.Tensor:
        """Scores at integer shifts (dx, dy) in [-R, R]², rows dy, columns dx: (2R+1, 2R+1) float64.

        Both sums are correlations over the box, computed with FFTs (in the images' dtype) over the box padded
        by R: a shift within R never wraps around."""
        R = self.R
        TA, QA = self._around(self.TA, R), self._around(self.QA, R)
        size = tuple(_fft_size(n) for n in TA.shape[-2:])

        def corr(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
            bp = F.pad(b, (R, R, R, R))
            c = torch.fft.irfft2(torch.fft.rfft2(a, s=size) * torch.conj(torch.fft.rfft2(bp, s=size)), s=size)
            c = c.sum(dim=0) if c.ndim == 3 else c
            return torch.roll(c, shifts=(R, R), dims=(0, 1))[: 2 * R + 1, : 2 * R + 1].to(torch.float64)

        num, den = corr(TA, self.TBm), corr(QA, self.m)
        out = num / torch.sqrt(den.clamp(min=1e-300) * self.nB)
        return torch.where(den > 1e-12 * float(den.max()), out, torch.full_like(out, math.nan))


def _quadratic_peak(values: torch.Tensor, step: float) -> tuple[float, float]:
    """Peak offset (dx, dy) of a quadratic fitted to a 3x3 grid of values (rows dy, columns dx) spaced ``step``."""
    ys, xs = torch.meshgrid(torch.tensor([-1.0, 0.0, 1.0], dtype=torch.float64),
                            torch.tensor([-1.0, 0.0, 1.0], dtype=torch.float64), indexing="ij")
    x, y, v = xs.reshape(-1), ys.reshape(-1), values.reshape(-1).to(torch.float64)
    A = torch.stack([torch.ones_like(x), x, y, x * x, x * y, y * y], dim=1)
    c = torch.linalg.lstsq(A, v[:, None]).solution[:, 0]
    Hm = torch.tensor([[2 * c[3], c[4]], [c[4], 2 * c[5]]])
    if torch.linalg.det(Hm) <= 0 or Hm[0, 0] >= 0:  # not a maximum: stay on the grid's best
        return 0.0, 0.0
    off = torch.linalg.solve(Hm, -c[1:3])
    return float(off[0].clamp(-1, 1)) * step, float(off[1].clamp(-1, 1)) * step


def registration_score(image: torch.Tensor, valid: torch.Tensor | None = None, *, max_shift_px: float = 3.0,
                       sigma_px: float = 1.0, search: bool = True) -> RegistrationScore:
    """Edge-alignment score of a registered sample and its residual shift (see the module docstring).

    Args:
        image: ``(C, H, W)`` with the RGB channels first and the thermal channel last (a sample's ``"image"``;
            ``(4, H, W)``), or ``(1, C, H, W)``.
        valid: ``(1, H, W)`` / ``(H, W)`` bool, the pixels both cameras see (default: all).
        max_shift_px: search radius of the residual shift.
        sigma_px: Gaussian smoothing of both images before their gradients.
        search: False skips the shift search (``shift_px = (0, 0)``, ``best_score = score``).
    """
    x = image[0] if image.ndim == 4 else image
    if x.ndim != 3 or x.shape[0] < 2:
        raise ValueError(f"image must be (C, H, W) with RGB channels then thermal, got {tuple(image.shape)}")
    x = x.detach()
    x = x if x.is_floating_point() else x.float()
    A = x[:-1].mean(dim=0)
    B = x[-1]
    h, w = B.shape
    v = torch.ones(h, w, dtype=torch.bool, device=x.device) if valid is None else valid.reshape(h, w).to(x.device)
    R = max(0, math.ceil(max_shift_px)) if search else 0
    shrink = R + 2 + math.ceil(3 * sigma_px)
    mask = _erode(v, shrink)
    n = int(mask.sum())
    if n == 0:
        return RegistrationScore(math.nan, (0.0, 0.0), math.nan, 0)
    sc = _Scorer(_tensors(A, sigma_px), _tensors(B, sigma_px), mask, R)
    if sc.nB <= 0:
        return RegistrationScore(math.nan, (0.0, 0.0), math.nan, n)
    grid = sc.integer_grid()
    s0 = float(grid[R, R])
    if R == 0 or not math.isfinite(s0):
        return RegistrationScore(s0, (0.0, 0.0), s0, n)
    iy, ix = divmod(int(torch.nan_to_num(grid, -1.0).argmax()), 2 * R + 1)
    cx, cy = min(max(ix, 1), 2 * R - 1), min(max(iy, 1), 2 * R - 1)
    # a Gaussian peak: the quadratic through the logs of the 3x3 scores around the best integer shift
    ox, oy = _quadratic_peak(torch.log(grid[cy - 1 : cy + 2, cx - 1 : cx + 2].clamp(min=1e-12)), 1.0)
    px, py = (cx - R) + ox, (cy - R) + oy
    best = float(torch.nan_to_num(grid, -1.0).max())
    return RegistrationScore(s0, (round(px, 4), round(py, 4)), best, n)
