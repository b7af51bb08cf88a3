"""rgbt.io.xmp: DJI drone metadata from XMP packets (JPEG APP1, PNG iTXt, a scan), written and read back."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from helpers import jpeg_bytes, realdata_path
from PIL import Image, PngImagePlugin

from rgbt.errors import XmpError
from rgbt.io.xmp import (
    DJI_NAMESPACE,
    DroneMetadata,
    dji_xmp_packet,
    jpeg_with_xmp,
    parse_xmp,
    png_with_xmp,
    read_drone_metadata,
    read_xmp_packet,
)

M2EA = realdata_path("m2ea_dji_irmapper", "M2EA_IR.JPG")


@pytest.mark.skipif(M2EA is None, reason="shared real data (m2ea_dji_irmapper/M2EA_IR.JPG) not found; "
                    "set RGBT_REALDATA")
def test_the_shared_m2ea_file_reads_as_stated():
    md = read_drone_metadata(M2EA, strict=True)
    assert md.relative_altitude_m == pytest.approx(25.63)
    assert md.gimbal_pitch_deg == pytest.approx(-42.50)
    assert md.absolute_altitude_m == pytest.approx(217.60)
    assert (md.gimbal_roll_deg, md.gimbal_yaw_deg) == (pytest.approx(0.0), pytest.approx(-21.30))
    assert (md.flight_pitch_deg, md.flight_roll_deg, md.flight_yaw_deg) == (
        pytest.approx(-0.40), pytest.approx(1.80), pytest.approx(-22.30))
    assert md.lrf_status is None and md.lrf_target_distance_m is None
    assert md.camera == "DJI MAVIC2-ENTERPRISE-ADVANCED"
    assert md.raw["RelativeAltitude"] == "+25.63" and not md.problems


def _jpeg() -> bytes:
    return jpeg_bytes(np.full((16, 24, 3), 128, np.uint8))


VALUES = {"RelativeAltitude": 12.3, "AbsoluteAltitude": 112.3, "GimbalPitchDegree": -45.0, "GimbalRollDegree": 1.5,
          "GimbalYawDegree": -170.25, "FlightPitchDegree": -1.0, "FlightRollDegree": 2.0, "FlightYawDegree": 10.0,
          "LRFStatus": "Normal", "LRFTargetDistance": 17.4, "CalibratedFocalLength": 3803.9,
          "CalibratedOpticalCenterX": 2000.5, "CalibratedOpticalCenterY": 1500.25}


def test_written_dji_xmp_reads_back_from_jpeg_and_png(tmp_path):
    packet = dji_xmp_packet(VALUES, model="TEST")
    assert b'drone-dji:RelativeAltitude="+12.30"' in packet and b'drone-dji:GimbalPitchDegree="-45.00"' in packet
    j = tmp_path / "a.jpg"
    j.write_bytes(jpeg_with_xmp(_jpeg(), packet))
    assert cv2.imread(str(j)) is not None  # still a JPEG every decoder reads
    ok, png = cv2.imencode(".png", np.zeros((8, 8), np.uint8))
    p = tmp_path / "a.png"
    p.write_bytes(png_with_xmp(png.tobytes(), packet))
    assert cv2.imread(str(p), cv2.IMREAD_UNCHANGED).shape == (8, 8)
    for f in (j, p):
        md = read_drone_metadata(f, strict=True)
        assert md.relative_altitude_m == pytest.approx(12.3) and md.gimbal_pitch_deg == pytest.approx(-45.0)
        assert md.gimbal_roll_deg == pytest.approx(1.5) and md.gimbal_yaw_deg == pytest.approx(-170.25)
        assert md.lrf_status == "Normal" and md.lrf_target_distance_m == pytest.approx(17.4)
        assert md.calibrated_focal_length_px == pytest.approx(3803.9)
        assert md.calibrated_optical_center_y_px == pytest.approx(1500.25)
        assert md.camera == "DJI TEST"
    # a second write replaces the packet instead of adding one
    again = jpeg_with_xmp(j.read_bytes(), dji_xmp_packet({"RelativeAltitude": 3.0}))
    assert again.count(b"http://ns.adobe.com/xap/1.0/\x00") == 1
    (tmp_path / "b.jpg").write_bytes(again)
    assert read_drone_metadata(tmp_path / "b.jpg").relative_altitude_m == pytest.approx(3.0)


ELEMENT_FORM = f"""<?xpacket begin="" id="W5M0MpCehiHzreSzNTczkc9d"?>
<x:xmpmeta xmlns:x="adobe:ns:meta/"><rdf:RDF xmlns:rdf="http://www.w3.org/1999/02/22-rdf-syntax-ns#">
<rdf:Description rdf:about="" xmlns:drone-dji="{DJI_NAMESPACE}" xmlns:tiff="http://ns.adobe.com/tiff/1.0/">
 <tiff:Make>DJI</tiff:Make>
 <drone-dji:RelativeAltitude>+8.10</drone-dji:RelativeAltitude>
 <drone-dji:GimbalPitchDegree>-89.90</drone-dji:GimbalPitchDegree>
 <drone-dji:GimbalRollDegree>not a number</drone-dji:GimbalRollDegree>
</rdf:Description></rdf:RDF></x:xmpmeta>
<?xpacket end="w"?>"""


def test_element_form_and_a_value_that_is_not_a_number(tmp_path):
    f = tmp_path / "e.jpg"
    f.write_bytes(jpeg_with_xmp(_jpeg(), ELEMENT_FORM.encode()))
    md = read_drone_metadata(f)
    assert md.relative_altitude_m == pytest.approx(8.1) and md.gimbal_pitch_deg == pytest.approx(-89.9)
    assert md.gimbal_roll_deg is None and "GimbalRollDegree" in md.problems[0]
    assert md.make == "DJI"


@pytest.mark.parametrize("bad", [
    b'<!DOCTYPE x [<!ENTITY a "aaaaaaaaaa"><!ENTITY b "&a;&a;&a;&a;">]><x:xmpmeta xmlns:x="adobe:ns:meta/">&b;'
    b"</x:xmpmeta>",
    b'<!ENTITY xxe SYSTEM "file:///etc/passwd"><x/>',
    b"<x:xmpmeta xmlns:x='adobe:ns:meta/'><unclosed></x:xmpmeta>",
    b"x" * (2 << 20),
])
def test_hostile_or_broken_packets_are_refused_before_or_by_parsing(tmp_path, bad):
    with pytest.raises(XmpError):
        parse_xmp(bad, "evil.jpg")
    f = tmp_path / "evil.jpg"
    f.write_bytes(jpeg_with_xmp(_jpeg(), bad[:60000]))
    md = read_drone_metadata(f)  # not strict: the reason is kept, nothing is read
    assert md.relative_altitude_m is None and md.problems
    with pytest.raises(XmpError):
        read_drone_metadata(f, strict=True)


def test_no_xmp_and_a_scanned_packet(tmp_path):
    f = tmp_path / "plain.jpg"
    f.write_bytes(_jpeg())
    md = read_drone_metadata(f)
    assert not md.has_dji and "no XMP packet" in md.problems[0]
    t = tmp_path / "x.tif"
    t.write_bytes(b"II*\x00" + b"\x00" * 64 + dji_xmp_packet({"RelativeAltitude": 5.0}) + b"\x00" * 16)
    assert read_xmp_packet(t) is not None and read_drone_metadata(t).relative_altitude_m == pytest.approx(5.0)


def test_merged_takes_missing_values_from_the_other_file():
    a = DroneMetadata(relative_altitude_m=10.0, sources=["rgb"], raw={"RelativeAltitude": "+10"})
    b = DroneMetadata(relative_altitude_m=99.0, gimbal_pitch_deg=-60.0, model="T", sources=["thermal"])
    m = a.merged(b)
    assert (m.relative_altitude_m, m.gimbal_pitch_deg, m.model) == (10.0, -60.0, "T")
    assert m.sources == ["rgb", "thermal"]


def test_png_text_chunks_written_by_pillow(tmp_path):
    packet = dji_xmp_packet({"RelativeAltitude": 14.0, "GimbalPitchDegree": -70.0}).decode()
    for zip_ in (False, True):
        info = PngImagePlugin.PngInfo()
        info.add_text("XML:com.adobe.xmp", packet, zip=zip_)  # tEXt, zTXt
        f = tmp_path / f"p{int(zip_)}.png"
        Image.fromarray(np.zeros((8, 8), np.uint8)).save(f, pnginfo=info)
        md = read_drone_metadata(f, strict=True)
        assert md.relative_altitude_m == pytest.approx(14.0) and md.gimbal_pitch_deg == pytest.approx(-70.0)
    info = PngImagePlugin.PngInfo()
    info.add_itxt("XML:com.adobe.xmp", packet, zip=True)  # compressed iTXt
    Image.fromarray(np.zeros((8, 8), np.uint8)).save(tmp_path / "i.png", pnginfo=info)
    assert read_drone_metadata(tmp_path / "i.png").relative_altitude_m == pytest.approx(14.0)
