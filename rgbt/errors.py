"""One family of named errors: every user-facing failure in rgbt derives from :class:`RgbtError`.

Each keeps the builtin base it had before (``ValueError`` or ``OSError``), so callers' ``except`` clauses
still work; ``rgbt.cli`` prints an ``RgbtError`` as one line (exit 2) and lets anything else raise with its
traceback, because anything else is a bug. Messages name the file (and key) and say what is wrong.
"""

from __future__ import annotations

__all__ = [
    "BoardError",
    "CalibrationError",
    "DatasetError",
    "DetectionError",
    "ExportError",
    "ImageReadError",
    "IntrinsicsError",
    "MissingDependencyError",
    "PairingError",
    "PlotDependencyError",
    "RgbtError",
    "RigError",
    "TooFewViewsError",
    "UserError",
]


class RgbtError(Exception):
    """Base of every error rgbt raises for bad input or settings (not for bugs)."""


class UserError(RgbtError):
    """A command-line input problem with no more specific class: printed as one line, exit code 2."""


class BoardError(RgbtError, ValueError):
    """A board file is missing a key, has a wrong value, or cannot be read."""


class CalibrationError(RgbtError, ValueError):
    """A calibration file is missing, unreadable, of a wrong or future schema, or inconsistent."""


class ImageReadError(RgbtError, OSError):
    """An image file is missing, unreadable or corrupt. The message names the file."""


class DetectionError(RgbtError, ValueError):
    """Detection settings or an input image that detection cannot work with (names the image)."""


class IntrinsicsError(RgbtError, ValueError):
    """The views cannot give a calibration (inconsistent image sizes, unknown model, a failed fit)."""


class TooFewViewsError(IntrinsicsError):
    """Fewer usable views than needed; the message names the camera and says why views were unusable."""


class PairingError(RgbtError, ValueError):
    """The two cameras' images cannot be paired (bad manifest, missing folder). Names the file."""


class RigError(RgbtError, ValueError):
    """The rig cannot be calibrated from these pairs (too few common points, no solver could run)."""


class DatasetError(RgbtError, ValueError):
    """A dataset input (folder, manifest, mask, thermal range) is missing or inconsistent. Names the file."""


class ExportError(RgbtError, ValueError):
    """A user-facing export problem (an existing export in the way, bad settings); names the folder."""


class MissingDependencyError(RgbtError, ImportError):
    """An optional dependency is not installed; the message names the extra that installs it."""


class PlotDependencyError(MissingDependencyError):
    """matplotlib (the ``plots`` extra) is not installed."""


# ---- errors added by the io/calibration/report/warp work (keep this block separate) ----
__all__ += ["PaletteError", "WarpInputError"]


class PaletteError(RgbtError, ValueError):
    """A false-colour image whose palette cannot be inferred (too few colours, no colour curve)."""


class WarpInputError(RgbtError, ValueError):
    """An input image does not fit the calibration (its aspect ratio differs: rotated, cropped, another camera)."""


# ---- errors added by the export/intrinsics/dataset work (keep this block separate) ----
class DatasetNotFoundError(DatasetError, FileNotFoundError):
    """A dataset folder (masks) or CSV manifest that does not exist or cannot be read. Names the path."""


__all__ += ["DatasetNotFoundError"]


# ---- errors added by the rig/pairing/pipeline work (keep this block separate) ----


# ---- errors added by the detection work (keep this block separate) ----


# ---- errors added by the shards/dataset work (keep this block separate) ----
__all__ += ["ExportLockedError", "ShardError", "ShardChecksumError"]


class ExportLockedError(ExportError):
    """Another export job is writing the same shards into this folder (names its pid, host and start time)."""


class ShardError(ExportError):
    """A tar shard cannot be read: not a tar, or a malformed member. Names the shard file (and the member)."""


class ShardChecksumError(ShardError):
    """A tar shard's size or sha256 differs from what the export manifest records (or no manifest lists it)."""


# ---- errors added by the hostile-inputs work (keep this block separate) ----
__all__ += ["ImageBudgetError"]


class ImageBudgetError(ImageReadError):
    """An image file claims more pixels than the limit, or less data than its claimed size needs.

    Refused from the header, before a pixel is decoded; the message names the file, its size and the limit.
    """


# ---- errors added by the verdict work (keep this block separate) ----
__all__ += ["CalibrationQualityError"]


class CalibrationQualityError(RgbtError, ValueError):
    """A calibration failed its quality check (or is marked ``quality: failed`` in its file) and the caller
    asked to refuse it. ``verdict`` holds the verdict (``status``, ``reasons``, ``evidence``) as a dict."""

    def __init__(self, message: str, verdict: dict | None = None) -> None:
        super().__init__(message)
        self.verdict = verdict or {}


# ---- errors added by the ray/layouts work (keep this block separate) ----
# (none: the Ray engine, the layouts and the URL checks raise ExportError / ShardError / MissingDependencyError)


# ---- errors added by the geometry work (keep this block separate) ----
__all__ += ["XmpError", "GeometryError"]


class XmpError(RgbtError, ValueError):
    """An image's XMP packet is refused (a DOCTYPE/ENTITY declaration, over 1 MB) or is not XML. Names the file."""


class GeometryError(RgbtError, ValueError):
    """A per-sample plane or depth image that cannot be used (bad normal, depth image of the wrong size)."""
