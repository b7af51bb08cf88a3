"""The calibration's bulky evidence in a sidecar file beside it: ``calibration.json`` stays small and readable.

``calibration.json`` keeps every number the warp, the summary and the warnings need (cameras, rig pose,
homographies, each homography's overall and per-pair errors, per-view RMS, coverage counts). The per-point
residuals (``dx``, ``dy``, ``pair_index`` of every homography) and the coverage point clouds go into
``calibration.errors.json`` beside it, with what the report's pictures need on top (``evidence``: the
images of each held-out pair and check scene, the check scenes' distances). ``load_calibration`` never
reads the sidecar; ``rgbt report`` does (:func:`with_full_errors`), and only when the sidecar belongs to
that calibration (same geometry hash).

Writing both at save time is one call (what ``rgbt calibrate`` and ``rgbt demo`` do)::

    save_calibration_split(result.calibration, out, evidence=prep_evidence(result))
"""

from __future__ import annotations

import copy
import dataclasses
import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from rgbt.board import Board, load_board
from rgbt.calibration import RigCalibration, load_calibration, save_calibration
from rgbt.errors import BoardError, CalibrationError
from rgbt.rig.poses import board_pose
from rgbt.utils import atomic_write_text, jsonable, read_json_file

__all__ = [
    "SIDECAR_SCHEMA",
    "check_distances",
    "compact_errors",
    "load_sidecar",
    "prep_evidence",
    "save_calibration_split",
    "sidecar_path",
    "split_calibration_file",
    "with_full_errors",
]

SIDECAR_SCHEMA = "rgbt.calibration-errors/1"
# keys of per-point lists: they move to the sidecar (everything else stays in calibration.json, e.g. the resize
# sweep's "points", a count)
_BULKY = ("dx", "dy", "pair_index", "points")


def _bulky(key: str, value: Any) -> bool:
    return key in _BULKY and isinstance(value, list)


def sidecar_path(calibration_path: str | Path) -> Path:
    """``DIR/NAME.json`` → ``DIR/NAME.errors.json``."""
    p = Path(calibration_path)
    return p.with_name(f"{p.stem}.errors.json")


def compact_errors(errors: dict[str, Any], sidecar_name: str | None = None) -> dict[str, Any]:
    """A copy of a calibration's ``errors`` without the per-point lists (``dx``, ``dy``, ``pair_index``,
    coverage ``points``; a number under one of these names stays), with ``"details": sidecar_name`` naming the
    file that holds them."""

    def strip(x: Any) -> Any:
        if isinstance(x, dict):
            return {k: strip(v) for k, v in x.items() if not _bulky(k, v)}
        if isinstance(x, list):
            return [strip(v) for v in x]
        return x

    out = strip(copy.deepcopy(errors or {}))
    if sidecar_name:
        out["details"] = sidecar_name
    return out


def _has_bulk(x: Any) -> bool:
    if isinstance(x, dict):
        return any(_bulky(k, v) for k, v in x.items()) or any(_has_bulk(v) for v in x.values())
    if isinstance(x, list):
        return any(_has_bulk(v) for v in x)
    return False


def save_calibration_split(calib: RigCalibration, path: str | Path, *,
                           evidence: dict[str, Any] | None = None) -> tuple[Path, Path]:
    """Write ``calibration.json`` (compact ``errors``) and its sidecar ``calibration.errors.json`` (full
    ``errors`` and ``evidence``), both atomically, the sidecar first; ``calib`` is not changed.

    Returns:
        (calibration path, sidecar path).
    """
    path = Path(path)
    side = sidecar_path(path)
    doc = {"schema": SIDECAR_SCHEMA, "calibration": path.name, "geometry_hash": calib.geometry_hash(),
           "inputs_hash": calib.inputs_hash, "errors": jsonable(calib.errors or {}),
           "evidence": jsonable(evidence or {})}
    atomic_write_text(side, _dumps(doc))
    small = dataclasses.replace(calib, errors=compact_errors(calib.errors, side.name))
    save_calibration(small, path)
    return path, side


def _dumps(doc: dict[str, Any]) -> str:
    # compact: the sidecar is for programs (the report), calibration.json for people
    return json.dumps(doc, separators=(",", ":")) + "\n"


def split_calibration_file(path: str | Path, *, evidence: dict[str, Any] | None = None) -> Path | None:
    """Move the per-point evidence of an existing ``calibration.json`` into its sidecar (rewriting both).

    A file already split (no per-point lists left) is left alone, except that ``evidence`` is added to its
    sidecar. Returns the sidecar path (None when the file has nothing to move and no sidecar).
    """
    path = Path(path)
    calib = load_calibration(path)
    if _has_bulk(calib.errors):
        return save_calibration_split(calib, path, evidence=evidence)[1]
    side = load_sidecar(calib)
    if side is None:
        return None
    if evidence:
        side["evidence"] = {**(side.get("evidence") or {}), **jsonable(evidence)}
        atomic_write_text(sidecar_path(path), _dumps(side))
    return sidecar_path(path)


def load_sidecar(calib: RigCalibration | str | Path) -> dict[str, Any] | None:
    """The sidecar of a calibration file (None when there is none, or when it belongs to another calibration:
    its geometry hash differs). ``calib`` must carry its file path (``load_calibration`` sets ``source``)."""
    calib = load_calibration(calib)
    if not calib.source or calib.source.startswith("<"):
        return None
    side = sidecar_path(calib.source)
    if not side.is_file():
        return None
    doc = read_json_file(side, "calibration sidecar", error=CalibrationError)
    if not isinstance(doc, dict) or doc.get("schema") != SIDECAR_SCHEMA:
        raise CalibrationError(f"{side}: not an rgbt calibration sidecar (schema {SIDECAR_SCHEMA!r})")
    if doc.get("geometry_hash") != calib.geometry_hash():
        return None
    return doc


def with_full_errors(calib: RigCalibration | str | Path) -> RigCalibration:
    """The calibration with its sidecar's full ``errors`` (and ``extra["evidence"]``) when the sidecar belongs
    to it; otherwise the calibration as loaded. Returns a copy; the file is not changed."""
    calib = load_calibration(calib)
    side = load_sidecar(calib)
    if side is None:
        return calib
    errors = side.get("errors") or calib.errors
    return dataclasses.replace(calib, errors=errors, extra={**calib.extra, "evidence": side.get("evidence") or {}})


def _calibration_board(calib: RigCalibration) -> Board | None:
    try:
        return Board.from_dict(calib.board, source="calibration board") if calib.board else None
    except BoardError:
        return None


def _check_board(check_board: Board | str | Path | None, calib: RigCalibration) -> Board | None:
    """The given check board, else the one the pipeline recorded (``inputs.check_board``), else the calibration's."""
    if isinstance(check_board, Board):
        return check_board
    if check_board is None:
        check_board = (calib.extra.get("inputs") or {}).get("check_board") or None
    return load_board(check_board) if check_board is not None else _calibration_board(calib)


def _plane(pp: Any, calib: RigCalibration, board: Board | None) -> dict[str, Any]:
    """A pair's board plane in the RGB frame from its RGB points alone: ``distance_m`` (RGB camera to the board
    centre), ``plane_normal`` and ``plane_distance_m`` (``n·X = d``); empty when the pose cannot be solved."""
    if board is None:
        return {}
    keys, px = pp.rgb_all if getattr(pp, "rgb_all", None) is not None else (pp.keys, pp.rgb_px)
    try:
        R, t, _ = board_pose(calib.rgb, keys, px, board)
    except (ValueError, KeyError, IndexError, BoardError):
        return {}
    centre = np.array([*np.asarray(board.size_m) / 2, 0.0])
    n = R[:, 2]
    return {"distance_m": float(np.linalg.norm(R @ centre + t)), "plane_normal": n.tolist(),
            "plane_distance_m": float(n @ t)}


def check_distances(checks: Sequence[Any], calib: RigCalibration, board: Board) -> dict[str, float]:
    """Each check scene's distance (metres, RGB camera to the board's centre) from its RGB points alone.

    ``checks``: ``rgbt.rig.PairPoints`` (``name``, ``keys``, ``rgb_px``); scenes whose pose cannot be
    solved (fewer than 4 points, keys not on ``board``) are left out.
    """
    return {pp.name: d for pp in checks if (d := _plane(pp, calib, board).get("distance_m")) is not None}


def prep_evidence(result: Any, check_board: Board | str | Path | None = None) -> dict[str, Any]:
    """What the report's pictures need from a ``rgbt.pipeline.PrepResult``: ``pairs`` (board pair name →
    ``rgb``, ``thermal`` image paths and the board's plane) and ``checks`` (check scene name → the same, with
    ``distance_m``).

    ``check_board``: the check scenes' board (default: the one the pipeline recorded, else the calibration
    board; scenes whose keys it does not have get no plane or distance).
    """
    calib = result.calibration

    def files(pp: Any) -> dict[str, Any]:
        return {"rgb": pp.rgb_path and str(Path(pp.rgb_path).resolve()),
                "thermal": pp.thermal_path and str(Path(pp.thermal_path).resolve())}

    board = _calibration_board(calib)
    cboard = _check_board(check_board, calib) if result.checks else None
    return {"pairs": {pp.name: {**files(pp), **_plane(pp, calib, board)} for pp in result.points},
            "checks": {pp.name: {**files(pp), **_plane(pp, calib, cboard)} for pp in result.checks}}
