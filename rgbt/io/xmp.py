"""Per-image drone metadata from the XMP packet: DJI's ``drone-dji`` namespace, read without exiftool.

Where the packet is found: a JPEG's APP1 segment that starts with ``http://ns.adobe.com/xap/1.0/`` (the
segments are walked from the file without reading its scan data), a PNG's ``iTXt`` (or ``tEXt`` / ``zTXt``)
chunk with the keyword ``XML:com.adobe.xmp``; failing those, and for any other file (TIFF, WebP), the first
``<x:xmpmeta`` ... ``</x:xmpmeta>`` in its first 4 MB.

Safety: the packet is parsed with the standard library (``xml.etree.ElementTree``) only after every
``<!DOCTYPE`` and ``<!ENTITY`` declaration has been refused and its size checked (at most 1 MB). The XML
attacks a file could carry (entity expansion "billion laughs", external entities reading local files or the
network) all need a document type declaration, and XMP never has one (ISO 16684-1 forbids it), so refusing
them loses no real file and needs no extra dependency (``defusedxml`` would do the same job as a package).

DJI writes its values as attributes of ``rdf:Description`` (``drone-dji:RelativeAltitude="+25.63"``);
the element form (``<drone-dji:RelativeAltitude>+25.63</drone-dji:RelativeAltitude>``) is read too.
The writers (:func:`dji_xmp_packet`, :func:`jpeg_with_xmp`, :func:`png_with_xmp`) produce DJI's layout.
"""

from __future__ import annotations

import math
import re
import struct
import zlib
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Any
from xml.etree import ElementTree

from rgbt.errors import ImageReadError, XmpError
from rgbt.io.jpeg import jpeg_markers

__all__ = [
    "DJI_NAMESPACE",
    "DJI_FIELDS",
    "DroneMetadata",
    "XmpError",
    "dji_xmp_packet",
    "jpeg_with_xmp",
    "parse_xmp",
    "png_with_xmp",
    "read_drone_metadata",
    "read_xmp_packet",
]

DJI_NAMESPACE = "http://www.dji.com/drone-dji/1.0/"
_XMP_APP1 = b"http://ns.adobe.com/xap/1.0/\x00"
_RDF = "http://www.w3.org/1999/02/22-rdf-syntax-ns#"
_TIFF = "http://ns.adobe.com/tiff/1.0/"
_MAX_PACKET = 1 << 20
_SCAN_BYTES = 4 << 20
_DECLARATION = re.compile(rb"<!\s*(DOCTYPE|ENTITY)", re.IGNORECASE)

#: DJI attribute name -> ``DroneMetadata`` field (all numbers but ``LRFStatus``).
DJI_FIELDS = {
    "RelativeAltitude": "relative_altitude_m",
    "AbsoluteAltitude": "absolute_altitude_m",
    "GimbalPitchDegree": "gimbal_pitch_deg",
    "GimbalRollDegree": "gimbal_roll_deg",
    "GimbalYawDegree": "gimbal_yaw_deg",
    "FlightPitchDegree": "flight_pitch_deg",
    "FlightRollDegree": "flight_roll_deg",
    "FlightYawDegree": "flight_yaw_deg",
    "LRFStatus": "lrf_status",
    "LRFTargetDistance": "lrf_target_distance_m",
    "CalibratedFocalLength": "calibrated_focal_length_px",
    "CalibratedOpticalCenterX": "calibrated_optical_center_x_px",
    "CalibratedOpticalCenterY": "calibrated_optical_center_y_px",
}


@dataclass
class DroneMetadata:
    """What one image (or a pair, :meth:`merged`) says about where its camera was and where it looked.

    Angles in degrees as DJI writes them (absolute: pitch from the horizon, -90 = nadir; yaw from north;
    see :mod:`rgbt.planes` for the conventions), heights in metres (``relative_altitude_m`` above the
    take-off point). Every field is None when the file does not carry it. ``raw`` holds every
    ``drone-dji`` value as written; ``problems`` says why a value or the packet could not be read.
    """

    relative_altitude_m: float | None = None
    absolute_altitude_m: float | None = None
    gimbal_pitch_deg: float | None = None
    gimbal_roll_deg: float | None = None
    gimbal_yaw_deg: float | None = None
    flight_pitch_deg: float | None = None
    flight_roll_deg: float | None = None
    flight_yaw_deg: float | None = None
    lrf_status: str | None = None
    lrf_target_distance_m: float | None = None
    calibrated_focal_length_px: float | None = None
    calibrated_optical_center_x_px: float | None = None
    calibrated_optical_center_y_px: float | None = None
    make: str = ""
    model: str = ""
    sources: list[str] = field(default_factory=list)
    raw: dict[str, str] = field(default_factory=dict)
    problems: list[str] = field(default_factory=list)

    @property
    def camera(self) -> str:
        """"Make Model" (empty when unknown)."""
        return " ".join(s for s in (self.make, self.model) if s)

    @property
    def has_dji(self) -> bool:
        """True when any ``drone-dji`` value was read."""
        return bool(self.raw)

    def merged(self, other: DroneMetadata) -> DroneMetadata:
        """This file's values, with the ones it lacks taken from ``other`` (the pair's other image)."""
        out = DroneMetadata()
        for f in fields(self):
            mine, theirs = getattr(self, f.name), getattr(other, f.name)
            if f.name in ("sources", "problems"):
                setattr(out, f.name, [*mine, *theirs])
            elif f.name == "raw":
                setattr(out, f.name, {**theirs, **mine})
            else:
                setattr(out, f.name, mine if mine not in (None, "") else theirs)
        return out

    def to_dict(self) -> dict[str, Any]:
        """The values as a plain dict (JSON-safe)."""
        return asdict(self)


# ---------------------------------------------------------------------------------------------- finding it
def _jpeg_packet(f: Any, n: int) -> bytes | None:
    def read(offset: int, count: int) -> bytes:
        f.seek(offset)
        return f.read(count)

    for marker, off, length in jpeg_markers(read, n, resync=True):
        if marker == 0xE1 and length > len(_XMP_APP1):
            head = read(off, len(_XMP_APP1))
            if head == _XMP_APP1:
                return read(off + len(_XMP_APP1), length - len(_XMP_APP1))
    return None


def _png_text(kind: bytes, rest: bytes) -> bytes | None:
    """The text of a PNG text chunk after its keyword (iTXt: flags, language, translated keyword first)."""
    try:
        if kind == b"tEXt":
            return rest
        if kind == b"zTXt":
            return zlib.decompressobj().decompress(rest[1:], _MAX_PACKET)
        if len(rest) < 2:
            return None
        parts = rest[2:].split(b"\x00", 2)  # language tag and translated keyword, NUL-terminated
        if len(parts) < 3:
            return None
        return zlib.decompressobj().decompress(parts[2], _MAX_PACKET) if rest[0] == 1 else parts[2]
    except zlib.error:
        return None


def _png_packet(f: Any, n: int) -> bytes | None:
    i = 8
    while i + 12 <= n:
        f.seek(i)
        head = f.read(8)
        if len(head) < 8:
            return None
        length, kind = struct.unpack(">I4s", head)
        if kind in (b"iTXt", b"tEXt", b"zTXt") and length <= _MAX_PACKET + 64:
            body = f.read(length)
            key, _, rest = body.partition(b"\x00")
            if key == b"XML:com.adobe.xmp":
                text = _png_text(kind, rest)
                if text is not None:
                    return text
        if kind == b"IEND":
            return None
        i += 12 + length
    return None


def read_xmp_packet(path: str | Path) -> bytes | None:
    """The raw XMP packet of an image file (JPEG APP1, PNG iTXt, else a scan of the first 4 MB), or None.

    Raises:
        ImageReadError: the file is missing or unreadable (names it).
    """
    from_file = Path(path)
    try:
        with open(from_file, "rb") as f:
            n = f.seek(0, 2)
            f.seek(0)
            magic = f.read(8)
            found = None
            if magic[:3] == b"\xff\xd8\xff":
                found = _jpeg_packet(f, n)
            elif magic == b"\x89PNG\r\n\x1a\n":
                found = _png_packet(f, n)
            if found is not None:
                return found
            f.seek(0)
            data = f.read(_SCAN_BYTES)
    except OSError as e:
        raise ImageReadError(f"{from_file}: cannot read ({e.strerror or e})") from None
    i = data.find(b"<x:xmpmeta")
    j = data.find(b"</x:xmpmeta>", i) if i >= 0 else -1
    return data[i : j + len(b"</x:xmpmeta>")] if i >= 0 and j > i else None


# ---------------------------------------------------------------------------------------------- parsing it
def _number(text: str) -> float | None:
    try:
        v = float(text.strip())
    except ValueError:
        return None
    return v if math.isfinite(v) else None


def parse_xmp(packet: bytes | str, name: str = "XMP packet") -> dict[str, dict[str, str]]:
    """``{namespace URI: {local name: value}}`` of every ``rdf:Description`` attribute and simple element.

    Raises:
        XmpError: the packet is larger than 1 MB, declares a DOCTYPE or an ENTITY, or is not XML (names it).
    """
    data = packet.encode("utf-8") if isinstance(packet, str) else bytes(packet)
    if len(data) > _MAX_PACKET:
        raise XmpError(f"{name}: XMP packet of {len(data)} bytes (more than {_MAX_PACKET}); not read")
    if _DECLARATION.search(data):
        raise XmpError(f"{name}: XMP packet declares a DOCTYPE or ENTITY (XMP never does); refused, not parsed")
    data = data.rstrip(b"\x00 \t\r\n")
    try:
        root = ElementTree.fromstring(data)
    except ElementTree.ParseError:
        i, j = data.find(b"<x:xmpmeta"), data.rfind(b"</x:xmpmeta>")
        try:
            root = ElementTree.fromstring(data[i : j + 12]) if 0 <= i < j else None
        except ElementTree.ParseError as e:
            raise XmpError(f"{name}: XMP packet is not well-formed XML ({e})") from None
        if root is None:
            raise XmpError(f"{name}: XMP packet is not well-formed XML") from None
    out: dict[str, dict[str, str]] = {}

    def put(tag: str, value: str) -> None:
        if tag.startswith("{"):
            ns, _, local = tag[1:].partition("}")
            out.setdefault(ns, {}).setdefault(local, value.strip())

    for desc in root.iter(f"{{{_RDF}}}Description"):
        for key, value in desc.attrib.items():
            put(key, value)
        for child in desc:
            if len(child) == 0 and child.text and child.text.strip():
                put(child.tag, child.text)
    return out


def _metadata_from(values: dict[str, dict[str, str]], source: str) -> DroneMetadata:
    md = DroneMetadata(sources=[source])
    dji = next((v for ns, v in values.items() if ns.rstrip("/") == DJI_NAMESPACE.rstrip("/")), {})
    md.raw = dict(dji)
    for key, attr in DJI_FIELDS.items():
        if key not in dji:
            continue
        if attr == "lrf_status":
            md.lrf_status = dji[key]
            continue
        v = _number(dji[key])
        if v is None:
            md.problems.append(f"{source}: drone-dji:{key}={dji[key]!r} is not a finite number")
        setattr(md, attr, v)
    tiff = values.get(_TIFF, {})
    md.make, md.model = tiff.get("Make", ""), tiff.get("Model", "")
    return md


def read_drone_metadata(path: str | Path, *, strict: bool = False) -> DroneMetadata:
    """The drone metadata of one image file (all None when it has no XMP or no ``drone-dji`` values).

    Args:
        path: a JPEG, PNG, TIFF, ... file.
        strict: raise on an unreadable file or a refused / malformed packet; by default the reason goes into
            ``problems`` and the fields stay None (the dataset then falls back to its fixed distance).

    Raises:
        ImageReadError, XmpError: only with ``strict=True``.
    """
    p = Path(path)
    try:
        packet = read_xmp_packet(p)
        if packet is None:
            return DroneMetadata(sources=[str(p)], problems=[f"{p}: no XMP packet"])
        return _metadata_from(parse_xmp(packet, str(p)), str(p))
    except (OSError, XmpError) as e:
        if strict:
            raise
        return DroneMetadata(sources=[str(p)], problems=[str(e)])


# ---------------------------------------------------------------------------------------------- writing it
def _dji_value(key: str, value: Any) -> str:
    if isinstance(value, str):
        return value
    if key in ("LRFTargetDistance", "CalibratedFocalLength", "CalibratedOpticalCenterX", "CalibratedOpticalCenterY"):
        return f"{float(value):.3f}"
    return f"{float(value):+.2f}"  # DJI's style: an explicit sign, two decimals ("+25.63", "-42.50")


def dji_xmp_packet(values: dict[str, Any], *, make: str = "DJI", model: str = "") -> bytes:
    """An XMP packet in DJI's layout: ``drone-dji:KEY="VALUE"`` attributes on one ``rdf:Description``.

    ``values`` maps DJI attribute names (``RelativeAltitude``, ``GimbalPitchDegree``, ...) to numbers (written
    with DJI's sign and two decimals) or strings (written as given).
    """
    attrs = [f'   tiff:Make="{make}"', *([f'   tiff:Model="{model}"'] if model else [])]
    for key, value in values.items():
        if not re.fullmatch(r"[A-Za-z][A-Za-z0-9]*", key):
            raise ValueError(f"not an XMP attribute name: {key!r}")
        text = _dji_value(key, value).replace("&", "&amp;").replace('"', "&quot;").replace("<", "&lt;")
        attrs.append(f'   drone-dji:{key}="{text}"')
    body = "\n".join(attrs)
    xml = ('<?xpacket begin="\ufeff" id="W5M0MpCehiHzreSzNTczkc9d"?>\n'
           '<x:xmpmeta xmlns:x="adobe:ns:meta/">\n'
           ' <rdf:RDF xmlns:rdf="http://www.w3.org/1999/02/22-rdf-syntax-ns#">\n'
           '  <rdf:Description rdf:about="DJI Meta Data"\n'
           '    xmlns:tiff="http://ns.adobe.com/tiff/1.0/"\n'
           f'    xmlns:drone-dji="{DJI_NAMESPACE}"\n'
           f"{body}>\n"
           "  </rdf:Description>\n"
           " </rdf:RDF>\n"
           "</x:xmpmeta>\n"
           '<?xpacket end="w"?>')
    return xml.encode("utf-8")


def jpeg_with_xmp(jpeg: bytes, packet: bytes) -> bytes:
    """The JPEG bytes with ``packet`` as an XMP APP1 segment after SOI (and APP0/APP1-Exif); any old XMP removed."""
    if jpeg[:2] != b"\xff\xd8":
        raise ValueError("not a JPEG")
    payload = _XMP_APP1 + packet
    if len(payload) + 2 > 0xFFFF:
        raise ValueError(f"XMP packet of {len(packet)} bytes does not fit one APP1 segment")
    keep_before, rest = [], []
    for marker, off, length in jpeg_markers(lambda o, k: jpeg[o : o + k], len(jpeg)):
        seg = jpeg[off - 4 : off + length]
        if marker == 0xE1 and jpeg[off : off + len(_XMP_APP1)] == _XMP_APP1:
            continue  # the old XMP packet
        if marker == 0xDA:
            rest.append(jpeg[off - 4 :])
            break
        (keep_before if marker in (0xE0, 0xE1) and not rest else rest).append(seg)
    segment = b"\xff\xe1" + struct.pack(">H", len(payload) + 2) + payload
    return b"\xff\xd8" + b"".join(keep_before) + segment + b"".join(rest)


def _png_chunk(kind: bytes, body: bytes) -> bytes:
    return struct.pack(">I", len(body)) + kind + body + struct.pack(">I", zlib.crc32(kind + body) & 0xFFFFFFFF)


def png_with_xmp(png: bytes, packet: bytes) -> bytes:
    """The PNG bytes with ``packet`` in an uncompressed ``iTXt`` chunk (``XML:com.adobe.xmp``) after IHDR."""
    if png[:8] != b"\x89PNG\r\n\x1a\n":
        raise ValueError("not a PNG")
    (ihdr_len,) = struct.unpack(">I", png[8:12])
    cut = 8 + 12 + ihdr_len
    chunk = _png_chunk(b"iTXt", b"XML:com.adobe.xmp\x00\x00\x00\x00\x00" + packet)
    return png[:cut] + chunk + png[cut:]
