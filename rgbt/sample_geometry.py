"""Which geometry each ``RGBTDataset`` sample is warped with: ``geometry="fixed" | "metadata" | "manifest"``,
optionally a depth image per sample (``depth_dir=`` or a manifest ``depth`` column).

- ``"fixed"`` (default): the dataset's ``distance_m`` (or a row's ``distance_m``), fronto-parallel, exactly as
  before; ``meta["plane"]`` records it.
- ``"metadata"``: the plane from the pair's DJI XMP (:func:`rgbt.planes.plane_from_metadata`: a valid laser
  range, else the ground plane from ``RelativeAltitude`` and the gimbal pitch / roll), read from the RGB file
  and completed from the thermal file. A row's ``distance_m`` / ``plane_normal`` override it.
- ``"manifest"``: the row's ``distance_m`` and ``plane_normal`` (RGB frame, ``"0 0 1"`` or ``"0;0;1"``; without
  a normal the plane is fronto-parallel).

A sample without a usable plane (no XMP, no altitude, a camera looking above the horizon, an empty manifest
cell) falls back to the fixed distance: ``meta["plane"]["source"] == "fixed-fallback"`` and
``meta["plane_note"]`` says why. Fallbacks are warned about once per epoch and process (the first one at once,
then a count when an epoch ends: all indices seen, or an index read again); ``RGBTDataset.geometry_fallbacks()``
lists this process's. With depth, pixels without depth are not valid and the plane is not used; a sample whose
depth file is missing falls back to its plane, the same way.

Meta keys (every sample, so batches collate): ``geometry`` (``"fixed"``, ``"plane"`` or ``"depth"``), ``plane``
(``{"normal": [3], "distance_m": d, "source": s}``, RGB frame, ``n · X = d``), ``plane_note``; ``depth_path`` when
depth is in use. With a plane, ``meta["distance_m"]`` is its ``d`` (the perpendicular distance from the RGB camera).
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from rgbt.errors import DatasetError, GeometryError, ImageReadError
from rgbt.io.budget import image_size
from rgbt.io.depth import DEPTH_SUFFIXES, read_depth
from rgbt.io.xmp import DroneMetadata, read_drone_metadata
from rgbt.planes import Plane, fixed_plane, plane_from_metadata
from rgbt.utils import list_images

__all__ = ["GEOMETRIES", "SampleGeometry", "ResolvedGeometry", "depth_files_by_stem", "inspect_files"]

GEOMETRIES = ("fixed", "metadata", "manifest")
_MAX_CACHED = 100_000


@dataclass
class ResolvedGeometry:
    """One sample's geometry: ``plane`` (None: the fixed warp), ``depth`` (metres, or None) and its meta."""

    plane: Plane | None
    depth: np.ndarray | None
    meta: dict[str, Any] = field(default_factory=dict)


def depth_files_by_stem(folder: str | Path) -> dict[str, Path]:
    """Depth files (``.png``, ``.tif(f)``, ``.npy``, ``.pgm``) of ``folder`` by lower-cased stem.

    Raises:
        DatasetError: a missing folder, or two depth files of one stem.
    """
    out: dict[str, Path] = {}
    for f in list_images(Path(folder), DEPTH_SUFFIXES, missing=lambda p: DatasetError(f"{p}: no such depth folder")):
        key = f.stem.casefold()
        if key in out:
            raise DatasetError(f"{folder}: two depth files share the name {f.stem!r} ({out[key].name}, {f.name})")
        out[key] = f
    return out


class _FallbackLog:
    """Counts the samples of an epoch that fell back to the fixed distance; warns once per epoch."""

    def __init__(self, n: int) -> None:
        self.n = n
        self.seen: set[int] = set()
        self.fallbacks: dict[int, str] = {}
        self.all: dict[int, str] = {}
        self.warned = False

    def record(self, index: int, reason: str | None) -> None:
        if index in self.seen:  # an index read again: a new epoch began
            self.flush()
        self.seen.add(index)
        if reason:
            self.fallbacks[index] = self.all[index] = reason
            if not self.warned:
                self.warned = True
                warnings.warn(f"sample {index}: {reason} (further fallbacks are counted and reported once per "
                              "epoch)", stacklevel=5)
        if len(self.seen) >= self.n:
            self.flush()

    def flush(self) -> None:
        if self.fallbacks:
            i, why = next(iter(self.fallbacks.items()))
            warnings.warn(f"{len(self.fallbacks)} of {len(self.seen)} samples read this epoch fell back to a "
                          f"simpler geometry (e.g. sample {i}: {why})", stacklevel=5)
        self.seen, self.fallbacks = set(), {}


class SampleGeometry:
    """Resolves each sample's plane or depth image (see the module docstring)."""

    def __init__(self, mode: str = "fixed", *, n: int = 0, depth_dir: str | Path | None = None,
                 depth_scale: float | None = None, any_depth: bool = False) -> None:
        if mode not in GEOMETRIES:
            raise ValueError(f"geometry must be one of {', '.join(GEOMETRIES)}, got {mode!r}")
        self.mode = mode
        self.depth_scale = depth_scale
        self.depth_dir = Path(depth_dir) if depth_dir is not None else None
        self._depth_files = depth_files_by_stem(self.depth_dir) if self.depth_dir is not None else None
        self.any_depth = any_depth or self._depth_files is not None  # every sample then has "depth_path"
        self._metadata: dict[Path, DroneMetadata] = {}
        self.log = _FallbackLog(n)

    @property
    def uses_depth(self) -> bool:
        return self._depth_files is not None

    def depth_file(self, pair: Any) -> Path | None:
        """The pair's depth file: its own (manifest ``depth``), else ``depth_dir``'s by RGB or thermal stem."""
        own = getattr(pair, "depth", None)
        if own is not None or self._depth_files is None:
            return own
        for p in (pair.rgb, pair.thermal):
            hit = self._depth_files.get(p.stem.casefold())
            if hit is not None:
                return hit
        return None

    def metadata(self, pair: Any) -> DroneMetadata:
        """The pair's drone metadata: the RGB file's, completed from the thermal file's (cached per process)."""
        out = None
        for p in (pair.rgb, pair.thermal):
            md = self._metadata.get(p)
            if md is None:
                md = read_drone_metadata(p)
                if len(self._metadata) < _MAX_CACHED:
                    self._metadata[p] = md
            out = md if out is None else out.merged(md)
            if out.gimbal_pitch_deg is not None and out.relative_altitude_m is not None:
                break
        assert out is not None
        return out

    def plane(self, pair: Any, fixed_distance_m: float) -> tuple[Plane | None, str]:
        """(the sample's plane, or None for the fixed warp; why it fell back, or "")."""
        if self.mode == "fixed":
            return None, ""
        d, n = getattr(pair, "distance_m", None), getattr(pair, "plane_normal", None)
        if self.mode == "manifest" or d is not None or n is not None:
            if d is None and n is None:
                return None, f"{pair.rgb}: no distance_m or plane_normal in the manifest"
            try:
                return Plane(n or (0.0, 0.0, 1.0), d if d is not None else fixed_distance_m, "manifest"), ""
            except GeometryError as e:
                return None, f"{pair.rgb}: {e}"
        plane, why = plane_from_metadata(self.metadata(pair))
        return plane, why

    def resolve(self, index: int, pair: Any, fixed_distance_m: float) -> ResolvedGeometry:
        """The geometry of sample ``index`` (``fixed_distance_m``: the fixed warp's plane distance).

        Raises:
            ImageReadError: the sample's depth file cannot be read.
        """
        plane, why = self.plane(pair, fixed_distance_m)
        depth_path = self.depth_file(pair)
        meta: dict[str, Any] = {}
        if self.any_depth:
            meta["depth_path"] = str(depth_path) if depth_path is not None else ""
        if depth_path is not None:
            self.log.record(index, None)
            shown = plane or fixed_plane(fixed_distance_m, "depth")
            meta.update(geometry="depth", plane={**shown.to_meta(), "source": "depth"}, plane_note="")
            return ResolvedGeometry(None, read_depth(depth_path, self.depth_scale), meta)
        reasons = [f"{pair.rgb}: no depth file in {self.depth_dir}"] if self.uses_depth else []
        if plane is None and self.mode != "fixed":
            reasons.append(why)
        if reasons:
            reasons.append(f"using its {plane.source} plane" if plane is not None
                           else f"using the fixed distance ({fixed_distance_m:g} m)")
        note = "; ".join(reasons)
        self.log.record(index, note or None)
        if plane is None:
            src = "fixed-fallback" if note else "fixed"
            meta.update(geometry="fixed", plane=fixed_plane(fixed_distance_m, src).to_meta(), plane_note=note)
            return ResolvedGeometry(None, None, meta)
        meta.update(geometry="plane", plane=plane.to_meta(), plane_note=note)
        return ResolvedGeometry(plane, None, meta)


def inspect_files(*paths: str | Path) -> dict[str, Any]:
    """What rgbt reads from one image file or a pair (RGB first): camera, size, drone metadata, plane.

    Returns:
        ``{"files": [{"path", "camera", "size"}...], "metadata": DroneMetadata.to_dict() (merged),
        "plane": Plane.to_meta() + {"note", "axis_distance_m"} or None, "plane_note": why not}``.

    Raises:
        ImageReadError: a file is missing or unreadable.
    """
    files, md = [], None
    for p in map(Path, paths):
        one = read_drone_metadata(p)
        try:
            w, h = image_size(p)
            size: list[int] | None = [w, h]
        except ImageReadError:
            if not p.is_file():
                raise
            size = None
        files.append({"path": str(p), "camera": one.camera, "size": size, "problems": one.problems})
        md = one if md is None else md.merged(one)
    assert md is not None
    plane, why = plane_from_metadata(md)
    shown = None if plane is None else {**plane.to_meta(), "note": plane.note,
                                         "axis_distance_m": plane.axis_distance_m}
    return {"files": files, "metadata": md.to_dict(), "plane": shown, "plane_note": why}
