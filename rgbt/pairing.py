"""Which RGB file goes with which thermal file: by file stem, by DJI naming, or from a CSV pair manifest.

Pairs are the RGB and thermal images taken at the same moment: by file stem, by DJI naming
(``DJI_<timestamp>_<index>_T.JPG`` beside ``_W``/``_V``/``_Z.JPG``) or from a CSV manifest
(:func:`read_pair_manifest`). Files without a partner are listed, never dropped silently.
"""

from __future__ import annotations

import csv
import re
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

from rgbt.errors import PairingError, RgbtError
from rgbt.utils import list_images

__all__ = [
    "ImagePair",
    "PairingError",
    "PairingResult",
    "pair_images",
    "read_csv_rows",
    "read_pair_manifest",
]

_DJI = re.compile(r"^(DJI_\d+_\d+)_([TWVZ])$", re.IGNORECASE)
# Trailing camera tokens people add to otherwise equal names: "0001_rgb.jpg" / "0001_ir.png".
_RGB_TOKENS = ("rgb", "vis", "visible", "color", "colour", "wide", "w", "v")
_THERMAL_TOKENS = ("thermal", "ir", "lwir", "tir", "t")
_TOKEN = re.compile(r"^(?P<key>.+?)[_\-.](?P<token>[a-z]+)$", re.IGNORECASE)


@dataclass(frozen=True)
class ImagePair:
    """One RGB image and the thermal image taken at the same moment."""

    name: str  # the capture's name: shared stem, DJI capture id, or the manifest's name column
    rgb: Path
    thermal: Path


@dataclass
class PairingResult:
    """Pairs found, and every file that found no partner (with the reason in ``notes``)."""

    pairs: list[ImagePair]
    unpaired_rgb: list[Path] = field(default_factory=list)
    unpaired_thermal: list[Path] = field(default_factory=list)
    method: str = "stem"  # "stem", "dji", "manifest" or "stem+dji"
    notes: dict[Path, str] = field(default_factory=dict)
    unknown: list[Path] = field(default_factory=list)  # one shared folder: the camera is not in the name

    def __len__(self) -> int:
        return len(self.pairs)

    @property
    def unpaired(self) -> list[Path]:
        return [*self.unpaired_rgb, *self.unpaired_thermal, *self.unknown]

    def describe_unpaired(self, limit: int = 10) -> str:
        """Plain-words list of the files that were not paired (empty string when all were)."""
        lines = []
        for label, files in (("RGB", self.unpaired_rgb), ("thermal", self.unpaired_thermal),
                             ("unknown-camera", self.unknown)):
            if not files:
                continue
            lines.append(f"{len(files)} {label} file(s) without a partner:")
            for p in files[:limit]:
                why = self.notes.get(p)
                lines.append(f"  {p}" + (f" ({why})" if why else ""))
            if len(files) > limit:
                lines.append(f"  ... and {len(files) - limit} more")
        return "\n".join(lines)


def _list_images(folder: Path) -> list[Path]:
    """The folder's image files (``rgbt.utils.list_images``); a missing folder is a ``PairingError``."""
    return list_images(folder, missing=lambda p: PairingError(f"{p}: no such folder"))


def _capture_key(path: Path) -> tuple[str, str | None, str | None]:
    """(capture key, camera hint "rgb"/"thermal"/None, DJI camera letter or None) from a file name."""
    stem = path.stem
    m = _DJI.match(stem)
    if m:
        letter = m.group(2).upper()
        return m.group(1).upper(), ("thermal" if letter == "T" else "rgb"), letter
    m = _TOKEN.match(stem)
    if m:
        tok = m.group("token").lower()
        if tok in _THERMAL_TOKENS:
            return m.group("key").casefold(), "thermal", None
        if tok in _RGB_TOKENS:
            return m.group("key").casefold(), "rgb", None
    return stem.casefold(), None, None


def _group(files: list[Path], camera: str, rgb_suffixes: Sequence[str], notes: dict[Path, str],
           unpaired: list[Path], names: dict[str, str]) -> dict[str, Path]:
    """Capture key -> file for one camera; duplicates resolved by DJI preference or listed as unpaired."""
    other = "thermal" if camera == "rgb" else "rgb"
    by_key: dict[str, list[tuple[Path, str | None]]] = {}
    for p in files:
        key, hint, letter = _capture_key(p)
        if hint == other and letter is not None:
            unpaired.append(p)
            notes[p] = f"a {other} image by its DJI name (_{letter}) in the {camera} folder"
            continue
        by_key.setdefault(key, []).append((p, letter))
        names.setdefault(key, p.stem if letter is None else _DJI.match(p.stem).group(1))  # type: ignore[union-attr]
    out: dict[str, Path] = {}
    prefer = [s.upper() for s in rgb_suffixes]
    for key, items in by_key.items():
        if len(items) == 1:
            out[key] = items[0][0]
            continue
        letters = [it[1] for it in items]
        if camera == "rgb" and all(lt is not None for lt in letters):
            ranked = sorted(items, key=lambda it: prefer.index(it[1]) if it[1] in prefer else len(prefer))
            if ranked[0][1] in prefer:
                out[key] = ranked[0][0]
                for p, lt in ranked[1:]:
                    unpaired.append(p)
                    notes[p] = f"another camera (_{lt}) of capture {names[key]}; using _{ranked[0][1]}"
                continue
        for p, _ in items:
            unpaired.append(p)
            notes[p] = f"{len(items)} {camera} files share the capture name {names[key]!r}: " + ", ".join(
                q.name for q, _ in items)
    return out


def _resolve_manifest_cell(mpath: Path, cell: str, base: str | Path | None, line: int, what: str) -> Path:
    """A manifest cell as an existing file: absolute, or looked up in ``base`` and then next to the manifest."""
    p = Path(cell.strip()).expanduser()
    candidates = [p] if p.is_absolute() else [*([Path(base) / p] if base is not None else []), mpath.parent / p]
    for c in candidates:
        if c.is_file():
            return c
    raise PairingError(f"{mpath}:{line}: {what} image {cell.strip()!r} not found "
                       f"(looked in {', '.join(str(c.parent) for c in candidates)})")


def read_csv_rows(path: str | Path, *, header: bool | None = None, required: Sequence[str] = ("rgb", "thermal"),
                  default_columns: Sequence[str] = ("rgb", "thermal", "name"), error: type[RgbtError] = PairingError,
                  unreadable: type[RgbtError] | None = None) -> list[tuple[int, dict[str, str]]]:
    """The rows of a CSV pair manifest as ``(line number, {column: stripped cell})``: the one CSV reader.

    Blank lines and lines starting with ``#`` are skipped; a UTF-8 byte-order mark is ignored; column names are
    stripped and lower-cased.

    Args:
        path: the CSV file.
        header: True: the first row must name the columns; None: it does when it names all ``required``
            columns, else the columns are ``default_columns`` in order; False: never a header.
        required: columns every manifest needs.
        default_columns: the column order of a manifest without a header.
        error, unreadable: the named errors raised for bad content and for an unreadable file (default ``error``).

    Raises:
        error: naming the file (and line) for missing columns or a row shorter than the required columns.
    """
    mpath = Path(path)
    try:
        text = mpath.read_text(encoding="utf-8-sig")
    except OSError as e:
        raise (unreadable or error)(f"{mpath}: cannot read manifest ({e.strerror or e})") from None
    rows = [(i + 1, r) for i, r in enumerate(csv.reader(text.splitlines()))
            if r and any(c.strip() for c in r) and not r[0].lstrip().startswith("#")]
    head = [c.strip().lower() for c in rows[0][1]] if rows else []
    if header is True or (header is None and rows and all(c in head for c in required)):
        missing = [c for c in required if c not in head]
        if missing:
            raise error(f"{mpath}: manifest needs columns {', '.join(required)} (missing {', '.join(missing)}; "
                        f"found {', '.join(head) or 'no header'})")
        columns, rows = head, rows[1:]
    else:
        columns = list(default_columns)
    n_required = max(columns.index(c) for c in required) + 1
    out = []
    for line, r in rows:
        if len(r) < n_required:
            raise error(f"{mpath}:{line}: expected columns {','.join(columns)}, got {r}")
        out.append((line, {c: (r[i].strip() if i < len(r) else "") for i, c in enumerate(columns)}))
    return out


def read_pair_manifest(path: str | Path, rgb_dir: str | Path | None = None,
                       thermal_dir: str | Path | None = None) -> list[ImagePair]:
    """Read a CSV pair manifest: columns ``rgb,thermal[,name]`` (header optional).

    Relative paths are looked up in ``rgb_dir`` / ``thermal_dir`` first, then next to the manifest.
    Blank lines and lines starting with ``#`` are skipped. (``rgbt.rig.read_manifest`` is this function.)

    Raises:
        PairingError: naming the manifest and line for a missing file, a short row or a file used twice.
    """
    mpath = Path(path)
    rows = read_csv_rows(mpath)
    if not rows:
        raise PairingError(f"{mpath}: manifest has no rows")
    pairs: list[ImagePair] = []
    seen: dict[Path, int] = {}
    for line, r in rows:
        rgb = _resolve_manifest_cell(mpath, r["rgb"], rgb_dir, line, "RGB")
        th = _resolve_manifest_cell(mpath, r["thermal"], thermal_dir, line, "thermal")
        for p in (rgb, th):
            rp = p.resolve()
            if rp in seen:
                raise PairingError(f"{mpath}:{line}: {p} is already paired on line {seen[rp]}")
            seen[rp] = line
        pairs.append(ImagePair(r.get("name") or rgb.stem, rgb, th))
    return pairs


def _pair_from_manifest(manifest: str | Path, rgb_dir: Path | None, thermal_dir: Path | None) -> PairingResult:
    """The manifest's pairs; files in the folders that it does not mention are listed as unpaired."""
    notes: dict[Path, str] = {}
    pairs = read_pair_manifest(manifest, rgb_dir, thermal_dir)
    used = {p.resolve() for pr in pairs for p in (pr.rgb, pr.thermal)}
    un_rgb = [p for p in (_list_images(rgb_dir) if rgb_dir else []) if p.resolve() not in used]
    un_th = [] if thermal_dir is None or (rgb_dir and thermal_dir.resolve() == rgb_dir.resolve()) else \
        [p for p in _list_images(thermal_dir) if p.resolve() not in used]
    for p in (*un_rgb, *un_th):
        notes[p] = f"not in the manifest {manifest}"
    return PairingResult(pairs, un_rgb, un_th, "manifest", notes)


def pair_images(rgb_dir: str | Path | None, thermal_dir: str | Path | None = None,
                manifest: str | Path | None = None, *,
                rgb_suffixes: Sequence[str] = ("W", "V", "Z")) -> PairingResult:
    """Pair RGB and thermal images taken at the same moment.

    Args:
        rgb_dir: folder of RGB images (``None`` with a manifest that lists absolute paths).
        thermal_dir: folder of thermal images; ``None`` or the same folder as ``rgb_dir`` when both
            cameras write into one folder (DJI), in which case the camera comes from the name
            (``_T`` = thermal; ``_W``/``_V``/``_Z``, or a ``_rgb``/``_thermal``-style suffix).
        manifest: CSV ``rgb,thermal[,name]``: explicit pairs; files in the folders it does not
            mention are listed as unpaired.
        rgb_suffixes: DJI visible cameras in order of preference when one capture has several
            (``_W`` wide before ``_Z`` zoom); the others are listed as unpaired with the reason.

    Pairing by name: a DJI file pairs by its capture id ``DJI_<timestamp>_<index>``; any other file by
    its stem (case-insensitive), ignoring a trailing camera word such as ``_rgb``/``_thermal``/``_ir``.

    Returns:
        ``PairingResult(pairs, unpaired_rgb, unpaired_thermal)`` with pairs sorted by name.

    Raises:
        PairingError: a missing folder, a bad manifest, or neither folder nor manifest given.

    Example:
        >>> res = pair_images("flight/rgb", "flight/thermal")  # doctest: +SKIP
        >>> print(res.describe_unpaired())  # doctest: +SKIP
    """
    rgb_dir = Path(rgb_dir) if rgb_dir is not None else None
    thermal_dir = Path(thermal_dir) if thermal_dir is not None else None
    if manifest is not None:
        return _pair_from_manifest(manifest, rgb_dir, thermal_dir)
    if rgb_dir is None:
        raise PairingError("pair_images needs rgb_dir (or a manifest)")

    notes: dict[Path, str] = {}
    unknown: list[Path] = []
    if thermal_dir is None or thermal_dir.resolve() == rgb_dir.resolve():
        rgb_files, th_files = [], []
        for p in _list_images(rgb_dir):
            hint = _capture_key(p)[1]
            if hint == "rgb":
                rgb_files.append(p)
            elif hint == "thermal":
                th_files.append(p)
            else:
                unknown.append(p)
                notes[p] = "one folder holds both cameras, and the name does not say which camera took it"
    else:
        rgb_files, th_files = _list_images(rgb_dir), _list_images(thermal_dir)
    un_rgb: list[Path] = []
    un_th: list[Path] = []
    names: dict[str, str] = {}
    by_rgb = _group(rgb_files, "rgb", rgb_suffixes, notes, un_rgb, names)
    by_th = _group(th_files, "thermal", rgb_suffixes, notes, un_th, names)
    pairs = [ImagePair(names[k], by_rgb[k], by_th[k]) for k in sorted(set(by_rgb) & set(by_th))]
    for k in sorted(set(by_rgb) - set(by_th)):
        un_rgb.append(by_rgb[k])
        notes[by_rgb[k]] = "no thermal image with the same capture name"
    for k in sorted(set(by_th) - set(by_rgb)):
        un_th.append(by_th[k])
        notes[by_th[k]] = "no RGB image with the same capture name"
    dji = sum(1 for pr in pairs if _DJI.match(pr.rgb.stem))
    method = "dji" if pairs and dji == len(pairs) else ("stem+dji" if dji else "stem")
    pairs.sort(key=lambda pr: pr.name)
    return PairingResult(pairs, sorted(un_rgb), sorted(un_th), method, notes, unknown)
