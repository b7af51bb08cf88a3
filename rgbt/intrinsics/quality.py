"""The quality verdict as data: :class:`Verdict` (what ``calibrate_camera`` and ``prepare_calibration`` attach,
and what lands in the calibration file under ``quality``), its text, and the check that refuses a file marked
failed (:func:`check_calibration_quality`, for ``RGBTDataset`` and other consumers of calibration files).

File layout: a one-camera file (and each camera of a rig file) holds ``"quality": {"status", "reasons",
"causes", "evidence"}``; a rig file also holds the overall verdict at its top level under ``"quality"``
(``evidence["cameras"]`` names each camera's status). ``--force`` adds ``"forced": true``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from rgbt.errors import CalibrationQualityError
from rgbt.utils import jsonable

__all__ = ["STATUSES", "CalibrationQualityError", "Verdict", "calibration_quality", "check_calibration_quality",
           "format_quality"]

STATUSES = ("good", "poor", "failed")


@dataclass
class Verdict:
    """A calibration's quality from evidence.

    ``status``: ``"good"``, ``"poor"`` (works, but weak: warned about) or ``"failed"`` (refused unless forced).
    ``reasons``: plain words, the most likely cause first. ``causes``: a short code per reason, same order
    (``board_mismatch``, ``orientation``, ``circle_bias``, ``lens_model``, ``similar_views``, ``coverage``,
    ``rms``, ``focal_sigma``, ``focal_length``, ``aspect``, ``principal_point``, ``cross_validation``,
    ``rejected_views``, ``camera``, ``rig_pairs``, ``rig_registration``). ``evidence``: the numbers.
    """

    status: str
    reasons: list[str] = field(default_factory=list)
    evidence: dict[str, Any] = field(default_factory=dict)
    causes: list[str] = field(default_factory=list)

    def __post_init__(self) -> None:
        if self.status not in STATUSES:
            raise ValueError(f"verdict status must be one of {', '.join(STATUSES)}, got {self.status!r}")

    @property
    def failed(self) -> bool:
        return self.status == "failed"

    def to_dict(self) -> dict[str, Any]:
        return {"status": self.status, "reasons": list(self.reasons), "causes": list(self.causes),
                "evidence": jsonable(self.evidence)}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Verdict:
        return cls(str(d.get("status", "good")), list(d.get("reasons") or []), dict(d.get("evidence") or {}),
                   list(d.get("causes") or []))

    def line(self) -> str:
        """One line: ``quality: poor (the views are too similar ...)``."""
        return f"quality: {self.status}" + (f" ({self.reasons[0]})" if self.reasons else "")

    def __str__(self) -> str:
        return "\n".join(format_quality(self.to_dict()))


def _num(v: Any, fmt: str = ".3g") -> str:
    return "-" if v is None else format(v, fmt)


def format_quality(quality: dict[str, Any] | None, name: str = "") -> list[str]:
    """Text lines for a ``quality`` record: the status, its reasons and the headline evidence."""
    if not quality:
        return [f"quality{' of ' + name if name else ''}: not recorded (written before quality checks)"]
    ev = quality.get("evidence") or {}
    head = f"quality{' of ' + name if name else ''}: {quality.get('status', '?')}"
    if quality.get("forced"):
        head += " (written with --force)"
    bits = []
    if "rms_px" in ev:
        bits.append(f"RMS {_num(ev['rms_px'])} px")
    cv = ev.get("cross_validation") or {}
    if cv.get("heldout_rms_px") is not None:
        bits.append(f"held-out views {_num(cv['heldout_rms_px'])} px ({_num(cv.get('ratio'))}x the fit, "
                    f"{cv.get('folds')} folds)")
    if ev.get("focal_rel_sigma") is not None:
        bits.append(f"focal sigma {ev['focal_rel_sigma']:.2%}")
    if ev.get("normal_spread_deg") is not None:
        bits.append(f"board normals spread {ev['normal_spread_deg']:.1f} deg")
    if ev.get("coverage_fraction") is not None:
        bits.append(f"coverage {ev['coverage_fraction']:.0%}")
    if ev.get("board_plane_rms_px") is not None:
        bits.append(f"held-out board-plane registration {_num(ev['board_plane_rms_px'])} px")
    if ev.get("pairs_inlier") is not None:
        bits.append(f"{ev['pairs_inlier']} inlier pairs, {ev.get('pairs_rejected', 0)} rejected")
    cams = ev.get("cameras") or {}
    if cams:
        bits.append("cameras " + ", ".join(f"{k} {v}" for k, v in cams.items()))
    lines = [head + (": " + "; ".join(bits) if bits else "")]
    lines += [f"  - {r}" for r in quality.get("reasons") or []]
    return lines


def calibration_quality(calib: Any) -> dict[str, dict[str, Any]]:
    """The ``quality`` records of a ``RigCalibration`` (``"rig"``, ``"rgb"``, ``"thermal"``) or a
    ``CameraModel`` (``"camera"``), those present only."""
    out: dict[str, dict[str, Any]] = {}
    if hasattr(calib, "rgb") and hasattr(calib, "thermal"):
        if isinstance((calib.extra or {}).get("quality"), dict):
            out["rig"] = calib.extra["quality"]
        for cam in ("rgb", "thermal"):
            q = (getattr(calib, cam).extra or {}).get("quality")
            if isinstance(q, dict):
                out[cam] = q
    elif isinstance(getattr(calib, "extra", None), dict) and isinstance(calib.extra.get("quality"), dict):
        out["camera"] = calib.extra["quality"]
    return out


def check_calibration_quality(calib: Any, accept: bool = False, what: str | None = None,
                              hint: str = "pass accept_failed_calibration=True to use it anyway") -> str:
    """Refuse a calibration marked failed (written with ``--force``) unless ``accept``.

    Args:
        calib: a ``RigCalibration`` or a ``CameraModel`` (as loaded from its file).
        accept: True to use a failed calibration anyway (returns ``"failed"``).
        what: names the calibration in the message (default: its ``source``).
        hint: the message's last words: how the caller accepts a failed calibration.

    Returns:
        the overall status: ``"good"``, ``"poor"``, ``"failed"`` (only with ``accept``) or ``"unknown"``
        (no quality record: a file written before quality checks, or by hand).

    Raises:
        CalibrationQualityError: the rig or one of its cameras is marked ``failed`` and ``accept`` is False;
            the message gives the recorded cause; ``.verdict`` holds the record.
    """
    records = calibration_quality(calib)
    if not records:
        return "unknown"
    rank = {s: i for i, s in enumerate(STATUSES)}
    worst_key = max(records, key=lambda k: rank.get(records[k].get("status"), 0))
    worst = records[worst_key]
    status = worst.get("status", "good")
    if status == "failed" and not accept:
        name = what or getattr(calib, "source", None) or "this calibration"
        part = "" if worst_key in ("rig", "camera") else f" (its {worst_key} camera)"
        reasons = worst.get("reasons") or []
        cause = f": {reasons[0]}" if reasons else ""
        raise CalibrationQualityError(
            f"{name}{part} failed its quality check{cause}. It was written with --force; re-calibrate, or {hint}",
            worst)
    return status if status in rank else "unknown"
