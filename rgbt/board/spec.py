"""Calibration boards: the board spec, its 3D points, and loading board files (rgbt YAML, Kalibr, Basalt).

Board frame: x right, y down, z into the board, origin at the top-left tag's top-left corner
(the top-left corner of its black border square), tags upright (readable) in the board image.
Each tag contributes 5 points: its corners TL, TR, BR, BL and its centre.
"""

from __future__ import annotations

import difflib
import json
import math
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import yaml

from rgbt.board.base import APRILTAG_DICTIONARIES, BOARD_TYPES
from rgbt.board.layout import check_pattern_board, pattern_keypoint_positions
from rgbt.board.render import board_svg, render_board, tag_cells, write_print_files
from rgbt.errors import BoardError
from rgbt.utils import read_text_file

__all__ = [
    "APRILTAG_DICTIONARIES",
    "BOARD_TYPES",
    "Board",
    "BoardError",
    "load_board",
]

# Keys each board type needs in its YAML; everything else has a default.
_REQUIRED = {
    "apriltag_grid": ("rows", "cols", "tag_size_m", "tag_spacing_m"),
    "chessboard": ("rows", "cols", "square_size_m"),
    "circles": ("rows", "cols", "spacing_m"),
    "charuco": ("rows", "cols", "square_size_m", "marker_size_m"),
}


@dataclass(frozen=True)
class Board:
    """A planar calibration target.

    For ``apriltag_grid`` boards ``rows``/``cols`` count tags; ``tag_size_m`` is the side of a tag's
    black border square and ``tag_spacing_m`` the gap between neighbouring tags. ``id_order`` is
    ``"top_down"`` (ids run left→right, then top→bottom, as in DESIGN.md), ``"bottom_up"`` (tag 0 at
    the bottom-left, ids run left→right, then bottom→top) or ``"right_to_left"`` (tag 0 at the
    top-right, ids run right→left, then top→bottom). Kalibr's AprilGrid is ``"right_to_left"``: Kalibr
    draws tag 0 at the bottom-left, but its tags are drawn rotated 180° from the corner order OpenCV
    decodes, so with the tags upright (as this frame has them) tag 0 is at the top-right. Measured
    on real Kalibr grids (EuRoC, TUM-VI): median homography residual 3 px with this order, 50 px
    with ``"bottom_up"``.

    ``chessboard``: ``rows`` x ``cols`` inner corners of side ``square_size_m``; ``hidden_squares``
    (row, col, n_rows, n_cols) names a block of squares covered by something else (a coded board's
    marker); corners touching it are never detected. ``circles``: ``rows`` x ``cols`` circles,
    centre spacing ``spacing_m``; asymmetric grids (``symmetric: false``) follow OpenCV: circle
    (r, c) at ((2c + r % 2) * spacing, r * spacing). ``charuco``: ``rows`` x ``cols`` squares,
    ``marker_size_m`` markers from ``dictionary`` (e.g. ``DICT_5X5_100``). Keypoint layouts and
    detection: ``rgbt.board.layout`` and ``rgbt.detect.points``.
    """

    rows: int
    cols: int
    type: str = "apriltag_grid"
    family: str = "tag36h11"
    border_bits: int = 1
    tag_size_m: float = 0.0
    tag_spacing_m: float = 0.0
    first_id: int = 0
    excluded_ids: tuple[int, ...] = ()
    id_order: str = "top_down"
    # chessboard / charuco / circles (see the real-boards issue)
    square_size_m: float = 0.0
    marker_size_m: float = 0.0
    spacing_m: float = 0.0
    symmetric: bool = True
    dictionary: str = ""
    hidden_squares: tuple[int, ...] = ()
    name: str = ""
    extra: dict[str, Any] = field(default_factory=dict, compare=False)

    def __post_init__(self) -> None:
        if self.type not in BOARD_TYPES:
            raise BoardError(f"unknown board type {self.type!r}; expected one of {', '.join(BOARD_TYPES)}")
        if self.rows < 1 or self.cols < 1:
            raise BoardError(f"board rows and cols must be positive, got rows={self.rows} cols={self.cols}")
        if self.type == "apriltag_grid":
            if self.family not in APRILTAG_DICTIONARIES:
                raise BoardError(
                    f"unknown AprilTag family {self.family!r}; expected one of {', '.join(APRILTAG_DICTIONARIES)}"
                )
            if self.tag_size_m <= 0 or self.tag_spacing_m < 0:
                raise BoardError("tag_size_m must be > 0 and tag_spacing_m >= 0")
            if self.border_bits not in (1, 2):
                raise BoardError(f"border_bits must be 1 or 2, got {self.border_bits}")
            if self.id_order not in ("top_down", "bottom_up", "right_to_left"):
                raise BoardError(f"id_order must be 'top_down', 'bottom_up' or 'right_to_left', "
                                 f"got {self.id_order!r}")
            n_dict = cv2.aruco.getPredefinedDictionary(APRILTAG_DICTIONARIES[self.family]).bytesList.shape[0]
            if self.first_id < 0 or self.first_id + self.rows * self.cols > n_dict:
                raise BoardError(
                    f"ids {self.first_id}..{self.first_id + self.rows * self.cols - 1} do not fit in "
                    f"{self.family} ({n_dict} codes)"
                )
        else:
            object.__setattr__(self, "hidden_squares", tuple(int(v) for v in self.hidden_squares))
            check_pattern_board(self)

    # ----------------------------------------------------------------------------------------- ids
    @property
    def pitch_m(self) -> float:
        """Distance between the top-left corners of neighbouring tags."""
        return self.tag_size_m + self.tag_spacing_m

    @property
    def size_m(self) -> tuple[float, float]:
        """Width and height of the pattern (tags only, no margin), metres."""
        if self.type == "apriltag_grid":
            return (self.cols * self.tag_size_m + (self.cols - 1) * self.tag_spacing_m,
                    self.rows * self.tag_size_m + (self.rows - 1) * self.tag_spacing_m)
        if self.type == "circles":
            if self.symmetric:
                return ((self.cols - 1) * self.spacing_m, (self.rows - 1) * self.spacing_m)
            w = (2 * (self.cols - 1) + (1 if self.rows > 1 else 0)) * self.spacing_m
            return (w, (self.rows - 1) * self.spacing_m)
        # chessboard / charuco: rows/cols count squares for charuco, inner corners for chessboard
        n_c, n_r = (self.cols, self.rows) if self.type == "charuco" else (self.cols + 1, self.rows + 1)
        return (n_c * self.square_size_m, n_r * self.square_size_m)

    def tag_grid_position(self, tag_id: int) -> tuple[int, int]:
        """(row, col) of a tag in the board image (row 0 at the top)."""
        k = tag_id - self.first_id
        if not 0 <= k < self.rows * self.cols:
            raise KeyError(f"tag id {tag_id} is not on this board")
        r, c = divmod(k, self.cols)
        if self.id_order == "bottom_up":
            r = self.rows - 1 - r
        elif self.id_order == "right_to_left":
            c = self.cols - 1 - c
        return r, c

    @property
    def tag_ids(self) -> np.ndarray:
        """Ids of all usable tags, ascending, shape (N,)."""
        ids = np.arange(self.first_id, self.first_id + self.rows * self.cols)
        return ids[~np.isin(ids, np.asarray(self.excluded_ids, dtype=int))]

    def has_id(self, tag_id: int) -> bool:
        """Whether ``tag_id`` is a usable tag of this board."""
        return bool(np.any(self.tag_ids == tag_id))

    # ------------------------------------------------------------------------------------ geometry
    def tag_points(self, ids: np.ndarray | list[int] | None = None) -> np.ndarray:
        """3D board points for tags, shape (N, 5, 3): corners TL, TR, BR, BL, then the centre (z = 0)."""
        if self.type != "apriltag_grid":
            raise BoardError(f"tag_points() needs an apriltag_grid board, this one is {self.type!r}")
        ids = self.tag_ids if ids is None else np.asarray(ids, dtype=int).reshape(-1)
        s = self.tag_size_m
        unit = np.array([[0, 0], [s, 0], [s, s], [0, s], [s / 2, s / 2]], dtype=np.float64)
        out = np.zeros((len(ids), 5, 3), dtype=np.float64)
        for i, tid in enumerate(ids):
            r, c = self.tag_grid_position(int(tid))
            out[i, :, 0] = unit[:, 0] + c * self.pitch_m
            out[i, :, 1] = unit[:, 1] + r * self.pitch_m
        return out

    # Keypoints: one integer key per detectable point, so detections in different images (and
    # different cameras) can be intersected and matched to 3D points without caring about board type.
    # apriltag_grid: key = 5 * tag_id + k, k = 0..3 corners TL, TR, BR, BL, k = 4 centre.
    # chessboard / circles / charuco: key = index of the corner or circle (see rgbt.board.layout).
    def keypoint_positions(self, keys: np.ndarray | list[int]) -> np.ndarray:
        """3D board points (M, 3) for keypoint keys (M,)."""
        keys = np.asarray(keys, dtype=np.int64).reshape(-1)
        if self.type == "apriltag_grid":
            ids, k = np.divmod(keys, 5)
            if len(keys) == 0:
                return np.zeros((0, 3))
            uniq, inv = np.unique(ids, return_inverse=True)
            return self.tag_points(uniq)[inv, k]
        return pattern_keypoint_positions(self, keys)

    @property
    def outline_m(self) -> np.ndarray:
        """Corners of the pattern's bounding rectangle in the board frame, shape (4, 3)."""
        w, h = self.size_m
        return np.array([[0, 0, 0], [w, 0, 0], [w, h, 0], [0, h, 0]], dtype=np.float64)

    # ----------------------------------------------------------------------------------- rendering
    def tag_cells(self, tag_id: int) -> np.ndarray:
        """The tag's cell pattern as a bool array (True = black), shape (n, n), n = code + 2*border."""
        return tag_cells(self.family, self.border_bits, tag_id)

    def render(self, px_per_m: float, margin_m: float | None = None) -> tuple[np.ndarray, float]:
        """Render the board as an 8-bit image (black tags on white).

        Returns the image (H, W) and ``margin_m``: board point (x, y) metres lies at pixel
        ``((x + margin_m) * px_per_m - 0.5, (y + margin_m) * px_per_m - 0.5)`` (OpenCV pixel centres).
        Cells are filled by area coverage, so edges are anti-aliased and unbiased.
        """
        return render_board(self, px_per_m, margin_m)

    def to_svg(self, margin_m: float | None = None) -> str:
        """SVG of the board in millimetres at true scale (black cells as merged rectangles per row)."""
        return board_svg(self, margin_m)

    def write_print_files(self, out_stem: str | Path, dpi: float = 300.0) -> tuple[Path, Path]:
        """Write ``<stem>.svg`` (mm, for a vinyl cutter) and ``<stem>.png`` at ``dpi``; returns both paths."""
        return write_print_files(self, out_stem, dpi)

    # ------------------------------------------------------------------------------------------ io
    def to_dict(self) -> dict[str, Any]:
        """The board's keys as a plain dict (the YAML a board file holds; ``extra`` left out)."""
        d = asdict(self)
        d["excluded_ids"] = list(self.excluded_ids)
        d["hidden_squares"] = list(self.hidden_squares)
        d.pop("extra")
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any], source: str = "<dict>") -> Board:
        """Build a board from the DESIGN.md YAML keys, Kalibr's ``aprilgrid.yaml`` or Basalt's JSON."""
        if not isinstance(d, dict):
            raise BoardError(f"{source}: expected a mapping of board keys, got {type(d).__name__}")
        if "tagCols" in d or d.get("target_type") == "aprilgrid":
            return cls._from_kalibr(d, source)
        if "target_type" in d:
            raise BoardError(f"{source}: Kalibr target_type {d['target_type']!r} is not supported yet")
        btype = d.get("type", "apriltag_grid")
        if btype not in BOARD_TYPES:
            raise BoardError(f"{source}: unknown board type {btype!r}; expected one of {', '.join(BOARD_TYPES)}")
        missing = [k for k in _REQUIRED[btype] if k not in d]
        if missing:
            raise BoardError(f"{source}: board YAML is missing required key(s) {', '.join(missing)} "
                             f"for type {btype!r}")
        kwargs, extra = _parse_keys(d, source)
        try:
            return cls(**kwargs, extra=extra)
        except (TypeError, ValueError) as e:
            raise BoardError(f"{source}: {e}") from None

    @classmethod
    def _from_kalibr(cls, d: dict[str, Any], source: str) -> Board:
        missing = [k for k in ("tagCols", "tagRows", "tagSize", "tagSpacing") if k not in d]
        if missing:
            raise BoardError(f"{source}: Kalibr aprilgrid is missing key(s) {', '.join(missing)}")
        size = _number(d["tagSize"], "tagSize", source)
        return cls(
            type="apriltag_grid",
            family=str(d.get("tagFamily", "tag36h11")).replace("t36h11", "tag36h11").replace("tagtag", "tag"),
            border_bits=2,
            rows=_integer(d["tagRows"], "tagRows", source),
            cols=_integer(d["tagCols"], "tagCols", source),
            tag_size_m=size,
            tag_spacing_m=_number(d["tagSpacing"], "tagSpacing", source) * size,
            first_id=0,
            id_order="right_to_left",
            name="kalibr-aprilgrid",
        )


# ---------------------------------------------------------------------------------------------- strict keys
_INT_KEYS = ("rows", "cols", "border_bits", "first_id")
_FLOAT_KEYS = ("tag_size_m", "tag_spacing_m", "square_size_m", "marker_size_m", "spacing_m")
_STR_KEYS = ("type", "family", "id_order", "dictionary", "name")
# keys a board file may hold beyond the dataclass fields (kept in ``Board.extra``), with their kind
EXTRA_KEYS: dict[str, str] = {"legacy_pattern": "bool", "circle_diameter_m": "float"}


def _integer(v: Any, key: str, source: str) -> int:
    if isinstance(v, bool) or not isinstance(v, int):
        raise BoardError(f"{source}: {key} must be an integer, got {v!r}")
    return int(v)


def _number(v: Any, key: str, source: str) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise BoardError(f"{source}: {key} must be a number, got {v!r}")
    if not math.isfinite(v):
        raise BoardError(f"{source}: {key} must be a finite number, got {v!r}")
    return float(v)


def _flag(v: Any, key: str, source: str) -> bool:
    if not isinstance(v, bool):
        raise BoardError(f"{source}: {key} must be true or false, got {v!r}")
    return v


def _int_list(v: Any, key: str, source: str) -> tuple[int, ...]:
    if v is None:
        return ()
    if not isinstance(v, (list, tuple)):
        raise BoardError(f"{source}: {key} must be a list of integers, got {v!r}")
    return tuple(_integer(i, f"{key} entry", source) for i in v)


def _parse_keys(d: dict[str, Any], source: str) -> tuple[dict[str, Any], dict[str, Any]]:
    """Board-file keys → (Board keyword arguments, extra), each value type-checked with its key named.

    Unknown keys are refused (with a "did you mean" suggestion): a misspelt ``excluded_id`` must not silently
    exclude nothing.
    """
    known = [f for f in Board.__dataclass_fields__ if f != "extra"]
    kwargs: dict[str, Any] = {}
    extra: dict[str, Any] = {}
    for k, v in d.items():
        k = str(k)
        if k in _INT_KEYS:
            kwargs[k] = _integer(v, k, source)
        elif k in _FLOAT_KEYS:
            kwargs[k] = _number(v, k, source)
        elif k in _STR_KEYS:
            if not isinstance(v, str):
                raise BoardError(f"{source}: {k} must be a string, got {v!r}")
            kwargs[k] = v
        elif k == "symmetric":
            kwargs[k] = _flag(v, k, source)
        elif k in ("excluded_ids", "hidden_squares"):
            kwargs[k] = _int_list(v, k, source)
        elif k in EXTRA_KEYS:
            extra[k] = _flag(v, k, source) if EXTRA_KEYS[k] == "bool" else _number(v, k, source)
        else:
            close = difflib.get_close_matches(k, [*known, *EXTRA_KEYS], n=1, cutoff=0.6)
            hint = f"; did you mean {close[0]!r}?" if close else f"; known keys: {', '.join([*known, *EXTRA_KEYS])}"
            raise BoardError(f"{source}: unknown key {k!r}{hint}")
    return kwargs, extra


def load_board(path: str | Path) -> Board:
    """Load a board from YAML (rgbt or Kalibr ``aprilgrid.yaml``) or JSON (Basalt ``aprilgrid_6x6.json``).

    Raises:
        BoardError: naming the file and the missing or wrong key.
    """
    p = Path(path)
    text = read_text_file(p, "board", error=BoardError)
    try:
        d = json.loads(text) if p.suffix.lower() == ".json" else yaml.safe_load(text)
    except (yaml.YAMLError, json.JSONDecodeError) as e:
        raise BoardError(f"{p}: not valid {'JSON' if p.suffix.lower() == '.json' else 'YAML'}: {e}") from None
    board = Board.from_dict(d, source=str(p))
    if not board.name:
        object.__setattr__(board, "name", p.stem)
    return board
