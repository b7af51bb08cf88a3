"""``RGBTDataset``: registered RGB + thermal samples (``{"image": 4xHxW, "valid", "mask", "meta"}``).

Per sample: decode the RGB JPEG at the smallest DCT scale that still gives at least one source pixel
per output pixel, read and scale the thermal image, and warp both into the thermal camera's
undistorted frame with one ``grid_sample`` each (``RGBTWarp``). Label masks are warped by nearest
neighbour from the frame they were drawn in.
"""

from __future__ import annotations

import json
import math
import os
import shutil
import socket
import tempfile
import warnings
import weakref
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from rgbt.calibration import RigCalibration, load_calibration
from rgbt.errors import DatasetError, DatasetNotFoundError
from rgbt.intrinsics.quality import check_calibration_quality
from rgbt.io import IMAGE_SUFFIXES, ImageReadError, open_pillow, read_image, read_thermal
from rgbt.pairing import pair_images, read_csv_rows
from rgbt.planes import GeometryError, parse_normal
from rgbt.sample_geometry import SampleGeometry
from rgbt.score import registration_score
from rgbt.utils import list_images
from rgbt.warp import RGBTWarp, input_scale

__all__ = ["RGBTDataset", "RGBTPair", "IMAGE_EXTENSIONS", "read_rgb", "read_thermal_unit", "dct_reduction",
           "DatasetError", "DatasetNotFoundError"]

IMAGE_EXTENSIONS = IMAGE_SUFFIXES  # one list of image endings for the whole package (rgbt.io)
_DCT_FACTORS = (8, 4, 2, 1)
_JPEG_MAGIC = b"\xff\xd8\xff"
_MAX_CACHED_WARPS = 8  # per process; samples with many distinct distances rebuild grids instead of piling up
_ON_ERROR = ("raise", "skip")
# what a bad input file raises: ImageReadError (an OSError), DatasetError (a ValueError), missing files
_SKIPPABLE = (OSError, ValueError)


@dataclass(frozen=True)
class RGBTPair:
    """One sample's files. ``distance_m`` (optional) overrides the dataset's default plane distance;
    ``plane_normal`` (RGB frame) and ``depth`` (a depth image file) are per-sample geometry (rgbt.sample_geometry)."""

    rgb: Path
    thermal: Path
    mask: Path | None = None
    distance_m: float | None = None
    plane_normal: tuple[float, float, float] | None = None
    depth: Path | None = None


# ---------------------------------------------------------------------------------------------- decoding
def dct_reduction(density: float) -> int:
    """Largest JPEG DCT reduction (8, 4, 2 or 1) that keeps ≥ 1 source pixel per output pixel.

    ``density`` is the number of source pixels per output pixel (``RGBTWarp.source_density``, in the
    file's own pixels).
    """
    return next(s for s in _DCT_FACTORS if s <= max(density, 1.0))


def _read_head(path: Path, n: int = 3) -> bytes:
    try:
        with open(path, "rb") as f:
            return f.read(n)
    except FileNotFoundError:
        raise ImageReadError(f"{path}: no such image file") from None
    except OSError as e:
        raise ImageReadError(f"{path}: cannot read image file ({e.strerror or e})") from None


def read_rgb(path: str | Path, reduction: Callable[[tuple[int, int]], int] | int = 1
             ) -> tuple[np.ndarray, tuple[int, int], int]:
    """Read an RGB image, JPEGs decoded at reduced scale through DCT scaling.

    Args:
        path: the image file.
        reduction: the DCT reduction (1, 2, 4 or 8), or a function of the file's full (w, h) size that
            returns it; used for JPEG files only (other formats are decoded at full size).

    Returns:
        ``(image (h, w, 3) uint8 or uint16 RGB, full (w, h) of the file, reduction actually applied)``.

    Raises:
        ImageReadError: missing, unreadable or corrupt file (the message names it).
    """
    p = Path(path)
    if _read_head(p) != _JPEG_MAGIC:
        img = read_image(p, color=True)
        return img, (img.shape[1], img.shape[0]), 1
    try:
        # the header is checked against the pixel budget, then read (only it); closed on leaving the block
        with open_pillow(p) as im:
            full = im.size
            s = reduction(full) if callable(reduction) else int(reduction)
            if s > 1:
                # draft() picks the largest DCT scale whose result is at least the requested size
                im.draft("RGB", (max(1, full[0] // s), max(1, full[1] // s)))
            im.load()
            img = np.asarray(im if im.mode == "RGB" else im.convert("RGB"))
    except ImageReadError:
        raise
    except (OSError, ValueError, SyntaxError) as e:
        raise ImageReadError(f"{p}: cannot decode JPEG (corrupt or truncated: {e})") from None
    h, w = img.shape[:2]
    applied = next((a for a in _DCT_FACTORS if math.ceil(full[0] / a) == w and math.ceil(full[1] / a) == h), 0)
    if applied == 0:
        raise ImageReadError(f"{p}: JPEG decoded to {w}x{h}, not a DCT scale of its {full[0]}x{full[1]}")
    return img, full, applied


def read_thermal_unit(path: str | Path, thermal_range: tuple[float, float] | None = None, *, mode: str = "auto"
                      ) -> tuple[np.ndarray, tuple[float, float], dict[str, Any]]:
    """Read a thermal image (``rgbt.io.read_thermal``) and scale it to float32 by a stated range.

    ``thermal_range = (lo, hi)`` maps ``lo -> 0`` and ``hi -> 1`` (not clipped) for any input. Without it:
    8-bit images are divided by 255, 16-bit ones by 65535 (a PGM by its maxval), palette positions
    (false-colour files) are already in [0, 1]; float radiometric data (°C, K) needs ``thermal_range``.
    The same range for every sample keeps temperatures comparable across a dataset, so the per-image
    observed range is never used.

    Returns:
        ``(image (h, w) float32, (lo, hi) used, info from rgbt.io.read_thermal)``.

    Raises:
        ImageReadError: missing or corrupt file. DatasetError (a ValueError): float data without
        ``thermal_range``, or a range with ``hi <= lo``.
    """
    raw, info = read_thermal(path, mode)
    if thermal_range is not None:
        lo, hi = float(thermal_range[0]), float(thermal_range[1])
    elif raw.dtype == np.uint8:
        lo, hi = 0.0, 255.0
    elif raw.dtype == np.uint16:
        lo, hi = 0.0, float(info.get("maxval") or 65535)
    elif info.get("source") == "palette":
        lo, hi = 0.0, 1.0
    else:
        raise DatasetError(f"{path}: {raw.dtype} thermal data ({info.get('units', 'values')}) needs "
                         "thermal_range=(lo, hi) to be scaled to [0, 1]")
    if not hi > lo:
        raise DatasetError(f"thermal_range must have hi > lo, got ({lo}, {hi})")
    img = raw.astype(np.float32)
    if lo != 0.0:
        img -= np.float32(lo)
    img /= np.float32(hi - lo)
    return img, (lo, hi), info


# ---------------------------------------------------------------------------------------------- pairing
def _masks_by_stem(folder: Path) -> dict[str, Path]:
    """The mask files of ``folder`` (``rgbt.utils.list_images``) by file stem; two masks of one stem are refused."""
    by_stem: dict[str, Path] = {}
    for f in list_images(folder, IMAGE_EXTENSIONS, missing=lambda p: DatasetNotFoundError(f"{p}: no such folder")):
        if f.stem in by_stem:
            raise DatasetError(f"{folder}: two masks share the name {f.stem!r} ({by_stem[f.stem].name}, {f.name}); "
                             "keep one per stem")
        by_stem[f.stem] = f
    return by_stem


def _as_pair(item: Any) -> RGBTPair:
    if isinstance(item, RGBTPair):
        return item
    if isinstance(item, dict):
        d, m, n, z = (item.get(k) for k in ("distance_m", "mask", "plane_normal", "depth"))
        return RGBTPair(Path(item["rgb"]), Path(item["thermal"]), Path(m) if m else None,
                        float(d) if d not in (None, "") else None, parse_normal(n) if n not in (None, "") else None,
                        Path(z) if z else None)
    seq = list(item)
    if not 2 <= len(seq) <= 4:
        raise ValueError(f"a pair is (rgb, thermal[, mask[, distance_m]]), got {item!r}")
    mask = Path(seq[2]) if len(seq) > 2 and seq[2] else None
    dist = float(seq[3]) if len(seq) > 3 and seq[3] not in (None, "") else None
    return RGBTPair(Path(seq[0]), Path(seq[1]), mask, dist)


# ---------------------------------------------------------------------------------------------- skipped files
def _remove_owned(folder: Path, owner_pid: int) -> None:
    if os.getpid() == owner_pid:  # never from a forked worker's copy
        shutil.rmtree(folder, ignore_errors=True)


class _SkipLog:
    """Where a dataset with ``on_error="skip"`` records the files it skipped: one JSON-lines file per process.

    Worker processes append to their own ``skipped-HOST-PID.jsonl``; ``read`` gathers them all. Without a
    folder, a temporary one is made and removed with the dataset (in the process that made it).
    """

    def __init__(self, folder: str | Path | None) -> None:
        self._cleanup: Any = None
        if folder is None:
            self.folder = Path(tempfile.mkdtemp(prefix="rgbt-skipped-"))
            self._cleanup = weakref.finalize(self, _remove_owned, self.folder, os.getpid())
        else:
            self.folder = Path(folder)
            self.folder.mkdir(parents=True, exist_ok=True)

    def __getstate__(self) -> dict[str, Any]:
        return {"folder": self.folder, "_cleanup": None}  # copies (workers) never remove the folder

    def add(self, record: dict[str, Any]) -> None:
        self.folder.mkdir(parents=True, exist_ok=True)
        with open(self.folder / f"skipped-{socket.gethostname()}-{os.getpid()}.jsonl", "a") as f:
            f.write(json.dumps(record) + "\n")

    def read(self) -> list[dict[str, Any]]:
        seen: dict[tuple[Any, ...], dict[str, Any]] = {}
        for f in sorted(self.folder.glob("skipped-*.jsonl")):
            try:
                lines = f.read_text().splitlines()
            except OSError:
                continue
            for line in lines:
                try:
                    rec = json.loads(line)
                except ValueError:  # a line cut short by a killed worker
                    continue
                if isinstance(rec, dict):
                    seen.setdefault((rec.get("index"), rec.get("path"), rec.get("reason")), rec)
        return sorted(seen.values(), key=lambda r: (r.get("index", -1), str(r.get("path"))))


# ---------------------------------------------------------------------------------------------- the dataset
class RGBTDataset(torch.utils.data.Dataset):
    """Registered RGB + thermal samples in the thermal camera's undistorted frame.

    Dataset format
    --------------
    Two folders of images paired by file stem (``from_folders``; DJI ``_T``/``_W`` names pair too),
    optionally a folder of label masks with the same stems, and the calibration file
    ``rgbt calibrate`` wrote::

        rgb/0001.jpg       RGB photos, any size the calibration's RGB camera had (JPEG: decoded at
        rgb/0002.jpg       reduced DCT scale; PNG/TIFF/BMP: full decode), EXIF orientation ignored
        thermal/0001.png   thermal frames at the thermal camera's resolution: 8-bit or 16-bit PNG/TIFF,
        thermal/0002.tiff  float32 TIFF (radiometric, scaled by ``thermal_range``), DJI/FLIR R-JPEG
        masks/0001.png     optional integer labels drawn on the raw (distorted) thermal image, or on
                           the raw RGB image with ``mask_frame="rgb"`` (at any scale of it)
        calibration.json

    Or a CSV manifest (``from_manifest``) with a header row and columns ``rgb``, ``thermal``, optional
    ``mask`` and optional ``distance_m`` (metres; an empty cell uses the dataset default); relative
    paths are relative to the CSV's folder::

        rgb,thermal,mask,distance_m
        rgb/0001.jpg,thermal/0001.png,masks/0001.png,35.0
        rgb/0002.jpg,thermal/0002.png,masks/0002.png,

    Each distinct distance needs its own sampling grids: about 0.1 s to build per process at 640x512,
    and the 8 most recently used are kept, so round per-sample distances (to 0.5 m, say) when many differ.

    Sample (a dict):
        ``"image"``: float32 (4, H, W): R, G, B in [0, 1] and T scaled as ``meta["thermal_range"]`` says.
        ``"valid"``: bool (1, H, W): output pixels both cameras see.
        ``"mask"``: int64 (H, W), only with masks: nearest-neighbour labels, ``ignore_index`` where not valid.
        ``"meta"``: ``rgb_path``, ``thermal_path`` (``mask_path``), ``distance_m`` (plane distance used;
        ``inf`` for infinity), ``calibration_hash`` (``RigCalibration.geometry_hash()``),
        ``thermal_range`` (lo, hi), ``thermal_dtype``, ``thermal_source`` (``rgbt.io.read_thermal``'s
        source: grey, palette, dji_rjpeg, ...), ``rgb_reduction`` (DCT scale 1/n used),
        ``index``; ``plane``, ``geometry``, ``plane_note`` (and ``depth_path``, ``registration``: see
        ``geometry`` / ``score`` below). All values collate with the default ``DataLoader`` collate.

    (H, W) is the thermal calibration's image size. ``transforms`` (a callable on the sample dict) is
    applied last. The dataset holds no open files and builds its sampling grids lazily per process,
    so it pickles small and is safe with ``DataLoader(num_workers>0)`` and ``DistributedSampler``;
    samples are deterministic.

    Args:
        pairs: samples as ``RGBTPair``, ``(rgb, thermal[, mask[, distance_m]])`` tuples or dicts.
        calibration: ``RigCalibration`` or the path of its JSON file.
        distance_m: default plane distance for the homography (None: the calibration's default).
        transforms: callable applied to each sample dict.
        thermal_range: ``(lo, hi)`` mapped to (0, 1) for the thermal channel (needed for float data;
            default 0-255 for 8-bit, 0-65535 for 16-bit).
        mask_frame: ``"thermal"`` or ``"rgb"``: the camera whose raw image the masks were drawn on.
        ignore_index: label of mask pixels outside the valid region.
        reduced_decode: decode JPEGs at reduced DCT scale (False: always full size).
        thermal_mode: how ``rgbt.io.read_thermal`` reads thermal files (``"auto"``: raw counts of a
            radiometric JPEG, grey files as stored, false-colour files through their palette).
        on_error: ``"raise"`` (default): a sample whose files cannot be read raises (``ImageReadError``,
            ``DatasetError``, naming the file). ``"skip"``: see *Skipping bad files* below.
        accept_failed_calibration: use a calibration marked ``quality: failed`` (written with ``--force``)
            anyway; by default it raises ``CalibrationQualityError`` naming the recorded cause.
            ``self.calibration_quality`` is "good", "poor", "failed" or "unknown" (no record).
        skip_log_dir: with ``on_error="skip"``, the folder where every process (each DataLoader worker)
            records the files it skipped, one ``skipped-HOST-PID.jsonl`` each (default: a temporary
            folder removed with the dataset). ``skipped_files()`` reads them.
        geometry: ``"fixed"`` (default, as before), ``"metadata"`` (each pair's plane from its DJI XMP) or
            ``"manifest"`` (the ``distance_m`` / ``plane_normal`` columns); ``depth_dir``: depth images by stem
            (uint16 mm or float m, registered to the RGB camera; ``depth_scale`` m per count). See
            :mod:`rgbt.sample_geometry` for fallbacks and the meta keys (``plane``, ``geometry``, ...).
        score: add ``meta["registration"]`` (``rgbt.score.registration_score``: edge alignment, residual shift).

    Skipping bad files (``on_error="skip"``)
    ----------------------------------------
    A sample ``i`` whose files cannot be read is replaced by the next readable sample in index order,
    cyclically (``i + 1``, ``i + 2``, ..., wrapping to 0): the replacement depends only on ``i`` and on
    which files are bad, never on workers or timing, and ``len()`` does not change. The replacement
    keeps the *requested* index in ``meta["index"]`` (so ``RGBTAugment(seed=...)``, which seeds from
    it, draws the same parameters as for a readable sample ``i``) and names the sample actually read in
    ``meta["source_index"]`` (present in every sample in this mode; ``meta["rgb_path"]`` etc. are the
    replacement's). Each bad file is logged once per process with a warning naming the file and the
    reason, and recorded in ``skip_log_dir``; ``skipped_files()`` lists them all after an epoch, also
    with ``num_workers > 0``. Errors raised by ``transforms`` are not skipped. When no sample can be
    read, ``DatasetError`` is raised.

    Example:
        >>> ds = RGBTDataset.from_folders("rgb", "thermal", calibration="calibration.json",
        ...                               distance_m=30.0)  # doctest: +SKIP
        >>> ds[0]["image"].shape  # doctest: +SKIP
        torch.Size([4, 512, 640])
    """

    def __init__(self, pairs: Iterable[Any], calibration: str | Path | RigCalibration, *,
                 distance_m: float | None = None, transforms: Callable[[dict[str, Any]], dict[str, Any]] | None = None,
                 thermal_range: tuple[float, float] | None = None, mask_frame: str = "thermal",
                 ignore_index: int = 255, reduced_decode: bool = True, thermal_mode: str = "auto",
                 on_error: str = "raise", skip_log_dir: str | Path | None = None, geometry: str = "fixed",
                 depth_dir: str | Path | None = None, depth_scale: float | None = None, score: bool = False,
                 accept_failed_calibration: bool = False) -> None:
        if on_error not in _ON_ERROR:
            raise ValueError(f"on_error must be 'raise' or 'skip', got {on_error!r}")
        self.calibration = load_calibration(calibration)
        # a calibration written with --force although it failed its quality check is refused unless accepted
        self.calibration_quality = check_calibration_quality(
            self.calibration, accept=accept_failed_calibration,
            what=None if isinstance(calibration, RigCalibration) else str(calibration))
        self.samples: list[RGBTPair] = [_as_pair(p) for p in pairs]
        with_mask = {s.mask is not None for s in self.samples}
        if len(with_mask) > 1:
            missing = next(s for s in self.samples if s.mask is None)
            raise DatasetError(f"some samples have masks and some do not (e.g. {missing.rgb}); give all or none")
        if mask_frame not in ("thermal", "rgb"):
            raise ValueError(f"mask_frame must be 'thermal' or 'rgb', got {mask_frame!r}")
        if thermal_range is not None and not float(thermal_range[1]) > float(thermal_range[0]):
            raise DatasetError(f"thermal_range must be (lo, hi) with hi > lo, got {thermal_range}")
        self.distance_m = distance_m
        self.transforms = transforms
        self.thermal_range = None if thermal_range is None else (float(thermal_range[0]), float(thermal_range[1]))
        self.mask_frame = mask_frame
        self.ignore_index = int(ignore_index)
        self.reduced_decode = reduced_decode
        self.thermal_mode = thermal_mode
        self.calibration_hash = self.calibration.geometry_hash()
        self.unpaired_rgb: list[Path] = []
        self.unpaired_thermal: list[Path] = []
        self.missing_masks: list[Path] = []
        self._warps: dict[float | None, tuple[RGBTWarp, float]] = {}
        self.on_error = on_error
        self._skips = _SkipLog(skip_log_dir) if on_error == "skip" else None
        self._bad: dict[int, str] = {}  # indices this process found unreadable (on_error="skip"), with the reason
        self.geometry, self.score, self.depth_dir, self.depth_scale = geometry, score, depth_dir, depth_scale
        self._geometry = SampleGeometry(geometry, n=len(self.samples), depth_dir=depth_dir, depth_scale=depth_scale,
                                        any_depth=any(s.depth is not None for s in self.samples))

    # --- constructors -----------------------------------------------------------------------------------
    @classmethod
    def from_folders(cls, rgb_dir: str | Path, thermal_dir: str | Path, calibration: str | Path | RigCalibration,
                     distance_m: float | None = None, masks_dir: str | Path | None = None,
                     transforms: Callable[[dict[str, Any]], dict[str, Any]] | None = None,
                     **kwargs: Any) -> RGBTDataset:
        """Pair ``rgb_dir`` and ``thermal_dir`` images (``rgbt.pairing.pair_images``: by file stem, or by
        DJI capture name) and find each pair's mask in ``masks_dir`` by the RGB or thermal stem.

        Files without a twin are listed in ``unpaired_rgb`` / ``unpaired_thermal`` (and pairs without a
        mask in ``missing_masks``; they are left out) and reported with a warning. ``kwargs`` (``on_error``,
        ``skip_log_dir``, ``thermal_range``, ...) go to the constructor.
        """
        rgb_dir, thermal_dir = Path(rgb_dir), Path(thermal_dir)
        found = pair_images(rgb_dir, thermal_dir)
        lone_rgb, lone_th = list(found.unpaired_rgb), [*found.unpaired_thermal, *found.unknown]
        items: list[RGBTPair] = []
        no_mask: list[Path] = []
        masks = _masks_by_stem(Path(masks_dir)) if masks_dir is not None else None
        for pair in found.pairs:
            if masks is None:
                items.append(RGBTPair(pair.rgb, pair.thermal))
                continue
            mask = next((masks[k] for k in (pair.rgb.stem, pair.name, pair.thermal.stem) if k in masks), None)
            if mask is None:
                no_mask.append(pair.rgb)
            else:
                items.append(RGBTPair(pair.rgb, pair.thermal, mask))
        ds = cls(items, calibration, distance_m=distance_m, transforms=transforms, **kwargs)
        ds.unpaired_rgb, ds.unpaired_thermal, ds.missing_masks = lone_rgb, lone_th, no_mask
        for files, what in ((lone_rgb, f"RGB images in {rgb_dir} have no thermal twin in {thermal_dir}"),
                            (lone_th, f"thermal images in {thermal_dir} have no RGB twin in {rgb_dir}"),
                            (no_mask, f"pairs have no mask in {masks_dir} and are left out")):
            if files:
                shown = ", ".join(f.name for f in files[:5]) + (", ..." if len(files) > 5 else "")
                warnings.warn(f"{len(files)} {what}: {shown}", stacklevel=2)
        return ds

    @classmethod
    def from_manifest(cls, manifest: str | Path, calibration: str | Path | RigCalibration,
                      distance_m: float | None = None,
                      transforms: Callable[[dict[str, Any]], dict[str, Any]] | None = None,
                      **kwargs: Any) -> RGBTDataset:
        """Samples from a CSV with columns ``rgb``, ``thermal``, optional ``mask``, ``distance_m``, ``plane_normal``
        (RGB frame, ``"0 0 1"`` or ``"0;0;1"``) and ``depth`` (a depth image).

        ``kwargs`` (``on_error``, ``skip_log_dir``, ...) go to the constructor; a listed file that does not
        exist raises when its sample is read (or is skipped with ``on_error="skip"``).
        """
        path = Path(manifest)
        rows = read_csv_rows(path, header=True, error=DatasetError, unreadable=DatasetNotFoundError)
        base = path.parent
        items = []
        for line, row in rows:
            if not row.get("rgb") or not row.get("thermal"):
                raise DatasetError(f"{path}:{line}: empty rgb or thermal path")
            dist = row.get("distance_m", "")
            try:
                d = float(dist) if dist else None
            except ValueError:
                raise DatasetError(f"{path}:{line}: distance_m {dist!r} is not a number") from None
            if d is not None and not d > 0:
                raise DatasetError(f"{path}:{line}: distance_m must be positive, got {d}")
            mask = base / row["mask"] if row.get("mask") else None
            try:
                normal = parse_normal(row["plane_normal"]) if row.get("plane_normal") else None
            except GeometryError as e:
                raise DatasetError(f"{path}:{line}: {e}") from None
            depth = base / row["depth"] if row.get("depth") else None
            items.append(RGBTPair(base / row["rgb"], base / row["thermal"], mask, d, normal, depth))
        return cls(items, calibration, distance_m=distance_m, transforms=transforms, **kwargs)

    # --- per-process state -------------------------------------------------------------------------------
    def warp_for(self, distance_m: float | None = None) -> RGBTWarp:
        """The (cached) ``RGBTWarp`` for a plane distance (None: the dataset default)."""
        return self._warp(distance_m)[0]

    def _warp(self, distance_m: float | None) -> tuple[RGBTWarp, float]:
        d = distance_m if distance_m is not None else self.distance_m
        hit = self._warps.pop(d, None)
        if hit is None:
            # A new distance costs one grid build (~0.1 s at 640x512 on one thread); keep the recent ones.
            warp = RGBTWarp(self.calibration, distance_m=d)
            hit = (warp, warp.source_density("rgb"))
            while len(self._warps) >= _MAX_CACHED_WARPS:
                self._warps.pop(next(iter(self._warps)))
        self._warps[d] = hit  # most recently used last
        return hit

    def __getstate__(self) -> dict[str, Any]:
        state = self.__dict__.copy()
        state["_warps"] = {}
        return state

    # --- samples -------------------------------------------------------------------------------------------
    def __len__(self) -> int:
        return len(self.samples)

    def __getitem__(self, index: int) -> dict[str, Any]:
        n = len(self.samples)
        if not -n <= index < n:
            raise IndexError(f"index {index} out of range for {n} samples")
        i = index if index >= 0 else index + n
        sample = self._load(i) if self.on_error == "raise" else self._load_or_replace(i)
        if self.transforms is not None:
            sample = self.transforms(sample)
        return sample

    def geometry_fallbacks(self) -> dict[int, str]:
        """Samples this process warped with a simpler geometry than asked for (no usable metadata, plane or
        depth), with the reason; see :mod:`rgbt.sample_geometry`."""
        return dict(self._geometry.log.all)

    def skipped_files(self) -> list[dict[str, Any]]:
        """Every file skipped so far by this dataset and its copies in worker processes (``on_error="skip"``).

        One record per bad sample: ``index``, ``path`` (the file the reason names, or None), ``rgb``,
        ``thermal`` (``mask``), ``reason``; sorted by index. Empty with ``on_error="raise"``.
        """
        return self._skips.read() if self._skips is not None else []

    @property
    def skip_log_dir(self) -> Path | None:
        """The folder of the skip records (``on_error="skip"``), else None."""
        return self._skips.folder if self._skips is not None else None

    def _load_or_replace(self, index: int) -> dict[str, Any]:
        """Sample ``index``, or the next readable one after it (cyclically) in its place."""
        n = len(self.samples)
        for step in range(n):
            j = (index + step) % n
            if j in self._bad:
                continue
            try:
                sample = self._load(j)
            except _SKIPPABLE as e:
                self._skip(j, e)
                continue
            sample["meta"]["index"] = index  # the requested index: augmentation seeds stay as they were
            sample["meta"]["source_index"] = j
            return sample
        raise DatasetError(f"none of the {n} samples can be read (on_error='skip'); sample {index}: "
                           f"{self._bad.get(index, '?')}")

    def _skip(self, j: int, error: Exception) -> None:
        """Record that sample ``j`` cannot be read: a warning, and a line in the skip log."""
        reason = str(error) or type(error).__name__
        s = self.samples[j]
        files = {"rgb": str(s.rgb), "thermal": str(s.thermal), **({"mask": str(s.mask)} if s.mask else {})}
        path = next((f for f in sorted(files.values(), key=len, reverse=True) if f in reason), None)
        self._bad[j] = reason
        assert self._skips is not None
        self._skips.add({"index": j, "path": path, **files, "reason": reason})
        shown = reason if path else f"{files['rgb']}, {files['thermal']}: {reason}"
        warnings.warn(f"skipping sample {j} (on_error='skip'): {shown}", stacklevel=4)

    def _load(self, index: int) -> dict[str, Any]:
        """Read and warp sample ``index`` (0 <= index < len), transforms not applied."""
        s = self.samples[index]
        warp, density = self._warp(s.distance_m if self.geometry == "fixed" else None)
        cal_rgb = self.calibration.rgb.image_size

        def reduction(full: tuple[int, int]) -> int:
            if not self.reduced_decode:
                return 1
            return dct_reduction(density * full[0] / cal_rgb[0])

        rgb_np, rgb_full, red = read_rgb(s.rgb, reduction)
        try:
            sx, sy = input_scale(rgb_full, cal_rgb)
        except ValueError as e:
            raise ImageReadError(f"{s.rgb}: {e}") from None
        th_np, th_range, th_info = read_thermal_unit(s.thermal, self.thermal_range, mode=self.thermal_mode)
        try:
            input_scale((th_np.shape[1], th_np.shape[0]), self.calibration.thermal.image_size, reduced_only=True)
        except ValueError as e:
            raise ImageReadError(f"{s.thermal}: {e}") from None

        rgb_max = 65535.0 if rgb_np.dtype == np.uint16 else 255.0
        # HWC float32 viewed as (1, 3, h, w): grid_sample reads the channels-last strides directly
        rgb_t = torch.from_numpy(rgb_np.astype(np.float32)).permute(2, 0, 1)[None]
        th_t = torch.from_numpy(th_np)[None, None]
        geo = self._geometry.resolve(index, s, warp.plane_distance_m)
        image, valid = warp(rgb_t, th_t, rgb_scale=(sx / red, sy / red), return_valid=True, plane=geo.plane,
                            depth=geo.depth)
        image = image[0]
        image[:3] /= rgb_max
        image[:3].clamp_(0.0, 1.0)  # bilinear weights can overshoot 1 by an ulp
        valid = valid[0]
        meta: dict[str, Any] = {
            "index": index,
            "rgb_path": str(s.rgb), "thermal_path": str(s.thermal),
            "distance_m": warp.plane_distance_m, "calibration_hash": self.calibration_hash,
            "thermal_range": th_range, "thermal_dtype": str(th_info.get("dtype", "")),
            "thermal_source": str(th_info.get("source", "")), "rgb_reduction": red, **geo.meta,
        }
        if geo.plane is not None:
            meta["distance_m"] = geo.plane.distance_m
        if self.score:
            meta["registration"] = registration_score(image, valid).to_meta()
        sample: dict[str, Any] = {"image": image, "valid": valid}
        if s.mask is not None:
            sample["mask"] = self._read_mask(s.mask, warp, valid[0], geo)
            meta["mask_path"] = str(s.mask)
        sample["meta"] = meta
        return sample

    def _read_mask(self, path: Path, warp: RGBTWarp, valid: torch.Tensor, geo: Any) -> torch.Tensor:
        raw = read_image(path, color=False)
        if raw.dtype.kind not in "ui":
            raise ImageReadError(f"{path}: a label mask must hold integers, got {raw.dtype}")
        cam = warp.camera(self.mask_frame)
        try:
            input_scale((raw.shape[1], raw.shape[0]), cam.image_size)
        except ValueError as e:
            raise ImageReadError(f"{path}: {e}") from None
        labels = warp.warp_labels(raw, self.mask_frame, fill=self.ignore_index, plane=geo.plane, depth=geo.depth)
        return labels.masked_fill_(~valid, self.ignore_index)

    def __repr__(self) -> str:
        return (f"RGBTDataset({len(self)} samples, calibration={self.calibration_hash}, "
                f"distance_m={self.distance_m}, masks={bool(self.samples and self.samples[0].mask)})")
